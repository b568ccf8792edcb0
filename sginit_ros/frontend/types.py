"""The engine's shared types: what track() returns, the final trajectory, a keyframe, and
the `Odometry` contract both facades (VisualOdometry, PoseNetOdometry) implement."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Callable, Protocol

import numpy as np
import torch

from sginit_ros.frontend.covariance import ScaleWalk


class Status(str, Enum):
    INITIALIZING = "initializing"
    TRACKING = "tracking"
    LOST = "lost"


@dataclass
class TrackResult:
    index: int
    stamp_ns: int
    T_world_cam: np.ndarray  # 4x4, the current estimate for this frame
    is_keyframe: bool
    status: Status
    inv_depth: np.ndarray | None = None  # BA-grid inverse depth of a new keyframe
    notes: list[str] = field(default_factory=list)
    covariance: np.ndarray | None = None  # 6x6 of T_world_cam (frontend/covariance.py), None without information
    relative_covariance: np.ndarray | None = None  # its own part: against the keyframe it was tracked from


@dataclass
class Trajectory:
    stamps_ns: np.ndarray  # (N,)
    T_world_cam: np.ndarray  # (N, 4, 4)
    is_keyframe: np.ndarray  # (N,) bool
    indices: np.ndarray  # (N,) frame indices


@dataclass
class Keyframe:
    id: int
    frame_index: int
    stamp_ns: int
    image: np.ndarray | None  # grey working-resolution image (dropped when retired)
    G: torch.Tensor  # world->camera (map frame of its session)
    disp: torch.Tensor | None  # (h, w) BA-grid inverse depth (None once retired, unless kept)
    session: int
    flow_from_prev: np.ndarray | None = None  # motion-filter flow from the previous keyframe (full res)
    disp_prior: torch.Tensor | None = None  # the priors' inverse depth in the map's scale, for the DBA's prior residual
    prior_disp: torch.Tensor | None = None  # DepthNet's own inverse depth (priors' scale)
    prior_step: float | None = None  # PoseNet's step from the previous keyframe (priors' scale)
    depth_input: torch.Tensor | None = None  # DepthNet's input, until the mapper runs it (background mode)
    cov_world: np.ndarray | None = None  # 6x6 covariance of T_world_cam, once its first optimisation gave
    # one, but for the scale walk's part (scale_walk.covariance at its position: frontend/covariance.py)
    cov_step: np.ndarray | None = None  # the part of it this keyframe's step added (its scale drift too)
    scale_walk: ScaleWalk | None = None


class Odometry(Protocol):
    """What every driver (`sginit run`, vo_node, the worker, the benchmarks) may call."""

    background_mapping: bool  # track() leaves the optimisation to map_pending() (another thread)
    pipelined: bool  # the optimisation runs on the odometry's own mapper thread, on a fixed schedule
    mapping_runs: int  # optimisations written back so far (a driver publishes the map when it grows)
    lost_count: int

    def track(self, frame) -> TrackResult: ...

    def reset(self) -> None: ...

    def finish(self) -> Trajectory: ...

    def refine_globally(self, log: Callable[[str], None] | None = None): ...

    @property
    def has_pending(self) -> bool: ...

    @property
    def has_work_ahead(self) -> bool: ...  # (a mapper thread may do it: VisualOdometry.has_work_ahead)

    def map_pending(self) -> bool: ...

    def keyframe_history(self, last: int | None = None) -> list[tuple[int, np.ndarray]]: ...

    def newest_mapped_keyframe(self) -> tuple[int, np.ndarray] | None: ...

    @property
    def keyframe_count(self) -> int: ...

    def keyframe_depths(self) -> dict[int, np.ndarray]: ...
