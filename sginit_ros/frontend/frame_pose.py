"""A tracked frame's pose against its keyframe, from the motion filter's flow, with its covariance."""
from __future__ import annotations

import numpy as np
import torch

from sginit_ros.config import FrontendConfig
from sginit_ros.frontend import covariance
from sginit_ros.frontend.keyframe_graph import KeyframeGraph
from sginit_ros.frontend.motion_filter import MotionFilter
from sginit_ros.frontend.types import Keyframe
from sginit_ros.geometry.flow import compose_flows, photometric_check
from sginit_ros.geometry.lie import se3_inv


def frame_pose(graph: KeyframeGraph, motion: MotionFilter, K_ba: torch.Tensor, cfg: FrontendConfig,
               last: Keyframe, image: np.ndarray, flow, check) -> tuple[np.ndarray, tuple]:
    """T_last_cam of a frame from the motion filter's flow against keyframe `last`, and the
    covariances (of its world pose, and its own part against the keyframe; None without information;
    the partial step since the keyframe counts as one of the scale walk's).
    When `last` still waits for the mapper, its depth is only an initial guess: the pose is then taken
    against the newest optimised keyframe, through the chained flow."""
    if not graph.initialized:
        return np.eye(4), (None, None)
    ref = last
    if last.id in graph.pending or last.id in graph.optimizing:
        mapped = graph.mapped_ids()
        chain = graph.chain_flow(mapped[-1], last.id) if mapped else None
        if chain is not None:
            ref = graph.keyframes[mapped[-1]]
            check = photometric_check(ref.image, image, compose_flows(chain, flow))
    T_ref_cam, information = motion.pose_against(ref, check, K_ba)
    T_last_cam = T_ref_cam if ref is last else (last.G @ se3_inv(ref.G)).numpy() @ T_ref_cam
    if ref.cov_world is None or information is None:
        return T_last_cam, (None, None)
    T_ref = graph.world_pose(ref)
    T = T_ref @ T_ref_cam
    rel = covariance.camera_to_world(T, covariance.block_covariance(information, 0, cfg.covariance_flow_sigma_px))
    sigma = covariance.step_scale_sigma(T_ref, T, cfg.covariance_scale_sigma, cfg.covariance_scale_turn_sigma)
    walk = ref.scale_walk.after_step(T_ref[:3, 3], sigma).covariance(T[:3, 3])
    return T_last_cam, (ref.cov_world + rel + walk, rel)
