"""Frame source over a video file (mp4, avi, mkv, ... as OpenCV's FFmpeg reads them) with
the camera's intrinsics given; stamps from the file's frame times."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sginit_ros.data.frame import DataError, Frame
from sginit_ros.data.image_codec import MAX_IMAGE_PIXELS

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm")


class VideoFile:
    gt_poses = None

    def __init__(self, path: str | Path, K: np.ndarray | None):
        self.path = Path(path)
        if K is None:
            raise DataError(f"{self.path}: a video carries no intrinsics; give them with --intrinsics fx,fy,cx,cy")
        self.K = np.asarray(K, dtype=np.float64)
        cap = self._open()
        try:
            self._count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.frame_ns = int(1e9 / fps) if fps and fps > 0 else 100_000_000
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        finally:
            cap.release()
        if w * h > MAX_IMAGE_PIXELS or w <= 0 or h <= 0:
            raise DataError(f"{self.path}: frame size {w}x{h} is zero or over {MAX_IMAGE_PIXELS} pixels")
        self.size = (h, w)

    def _open(self) -> cv2.VideoCapture:
        if not self.path.is_file():
            raise DataError(f"video {self.path} does not exist")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise DataError(f"{self.path}: OpenCV cannot read this video")
        return cap

    def __len__(self) -> int:
        return max(self._count, 0)

    def __iter__(self):
        cap = self._open()
        try:
            index, last = 0, -1
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                if bgr.shape[:2] != self.size:
                    raise DataError(f"{self.path}: frame {index} is {bgr.shape[1]}x{bgr.shape[0]}, "
                                    f"the video's first {self.size[1]}x{self.size[0]}")
                stamp_ns = int(round(cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
                if stamp_ns <= last:  # (containers without frame times)
                    stamp_ns = last + self.frame_ns
                last = stamp_ns
                yield Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp_ns, self.K.copy(), index)
                index += 1
        finally:
            cap.release()
