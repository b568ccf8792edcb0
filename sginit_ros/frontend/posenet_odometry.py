"""`posenet_only`: odometry from the PoseNet chain alone, no bundle adjustment
(paper Eq. 6 with b = 0 over every frame): the baseline row of the ablation.
Same facade as VisualOdometry, so `sginit run` and vo_node take either."""
from __future__ import annotations

import numpy as np

from sginit_ros.data.frame import Frame, fit_frame
from sginit_ros.frontend.types import Status, Trajectory, TrackResult


class PoseNetOdometry:
    background_mapping = False  # (nothing to map)
    has_pending = has_work_ahead = False
    pipelined = False
    mapping_runs = 0

    def __init__(self, priors, size: tuple[int, int], crop_center_y: float = -1.0):
        self.priors = priors
        self.size = tuple(size)
        self.crop_center_y = crop_center_y
        self.reset()

    def reset(self) -> None:
        self._prev = None
        self._pose = np.eye(4)
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._indices: list[int] = []
        self.lost_count = 0

    def track(self, frame: Frame) -> TrackResult:
        image = fit_frame(frame, self.size, self.crop_center_y).image
        if self._prev is not None:
            self._pose = self._pose @ self.priors.relative_pose(self._prev, image)[0].cpu().numpy()
        self._prev = image
        self._stamps.append(frame.stamp_ns)
        self._poses.append(self._pose.copy())
        self._indices.append(frame.index)
        return TrackResult(frame.index, frame.stamp_ns, self._pose.copy(), len(self._poses) == 1, Status.TRACKING)

    def refine_globally(self, log=None):
        """No bundle adjustment here, so nothing to refine (VisualOdometry's final global BA)."""
        return None

    def map_pending(self) -> bool:
        return False

    def newest_mapped_keyframe(self):
        return None

    def finish(self) -> Trajectory:
        n = len(self._poses)
        return Trajectory(np.array(self._stamps, dtype=np.int64),
                          np.stack(self._poses) if n else np.zeros((0, 4, 4)),
                          np.arange(n) == 0, np.array(self._indices, dtype=np.int64))

    def keyframe_history(self, last: int | None = None) -> list[tuple[int, np.ndarray]]:
        return [(self._stamps[0], self._poses[0])] if self._poses and (last is None or last > 0) else []

    @property
    def keyframe_count(self) -> int:
        return 1 if self._poses else 0

    def keyframe_depths(self) -> dict[int, np.ndarray]:
        return {}
