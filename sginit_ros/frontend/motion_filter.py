"""The motion filter: DIS flow from the newest keyframe to each frame, the keyframe decision,
and a non-keyframe's pose from that flow (a motion-only BA against the keyframe's depth)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sginit_ros.backend.dba import BAParams, dense_ba
from sginit_ros.geometry.flow import make_dis
from sginit_ros.config import FrontendConfig
from sginit_ros.frontend.types import Keyframe
from sginit_ros.geometry.flow import photometric_check, pool_to_grid
from sginit_ros.geometry.lie import se3_inv


@dataclass
class Motion:
    flow: np.ndarray  # full-resolution flow keyframe -> frame
    check: tuple  # its photometric_check: (where it lands, grey-level error, inside the frame)
    mean_px: float  # mean flow length, BA-grid pixels
    lost_flow: bool  # the flow no longer explains the image


class MotionFilter:
    def __init__(self, cfg: FrontendConfig, preset: str):
        self.cfg, self.preset = cfg, preset
        self.s = cfg.ba_downsample
        self.dis = make_dis(preset)
        self.restart()

    def restart(self) -> None:
        """A new keyframe: the next flow starts from it."""
        self.flow, self.count = None, 0

    def extrapolated_flow(self) -> np.ndarray | None:
        """DIS from zero saturates at large motion: the flow to the previous frame, extrapolated at
        constant velocity, is the next frame's start (None right after a keyframe)."""
        if self.flow is None:
            return None
        n = self.count
        return np.ascontiguousarray(self.flow * ((n + 1) / n), dtype=np.float32)

    def measure(self, key_image: np.ndarray, image: np.ndarray, init: np.ndarray | None) -> Motion:
        # (a fresh DIS without a start: OpenCV's DIS object keeps state between calls without one)
        dis = self.dis if init is not None else make_dis(self.preset)
        flow = dis.calc(key_image, image, init)
        self.flow, self.count = flow, self.count + 1
        mean_px = float(np.hypot(flow[..., 0], flow[..., 1]).mean()) / self.s
        check = photometric_check(key_image, image, flow)
        # A flow that no longer explains the image means the motion outgrew what DIS can
        # measure from here: that frame needs a keyframe too.
        lost_flow = float(np.median(check[1])) > self.cfg.keyframe_photo_error
        return Motion(flow, check, mean_px, lost_flow)

    def wants_keyframe(self, motion: Motion, initialized: bool) -> bool:
        cfg = self.cfg
        # DIS also under-reads large motion in plain images; a moving camera gets a keyframe
        # at least every max_keyframe_gap frames (a static one never does).
        overdue = self.count >= cfg.max_keyframe_gap and motion.mean_px > 0.25 * cfg.motion_threshold
        if initialized and self.count < cfg.min_keyframe_gap:
            return False  # a keyframe-rate cap: wider baselines for slow platforms
        # (the warm-up keeps the denser keyframes: its PoseNet chain and first map need them at fast motion)
        wide = initialized and cfg.mapped_motion_threshold > 0
        threshold = cfg.mapped_motion_threshold if wide else cfg.motion_threshold
        return motion.mean_px >= threshold or motion.lost_flow or overdue

    def pose_against(self, kf: Keyframe, check, K_ba: torch.Tensor) -> tuple[np.ndarray, np.ndarray | None]:
        """T_kf_cam of a frame from the flow's photometric_check against keyframe kf (a motion-only BA
        with the keyframe's depth), and the BA's information on the frame's pose (6x6, or None)."""
        xy, photo, inside = check
        conf = (np.exp(-(photo / self.cfg.photo_sigma) ** 2) * inside).astype(np.float32)
        target, weight = pool_to_grid(xy, conf, self.s)
        G = torch.stack([kf.G, kf.G.clone()])
        disp = torch.stack([kf.disp, kf.disp])
        tw = torch.from_numpy(weight).double()[None]
        G, _, report = dense_ba(G, disp, K_ba, torch.tensor([0]), torch.tensor([1]),
                                torch.from_numpy(target).double()[None], tw, torch.tensor([True, False]),
                                BAParams(iterations=4, motion_only=True, huber_px=self.cfg.huber_px))
        return (kf.G @ se3_inv(G[1])).numpy(), report.pose_information
