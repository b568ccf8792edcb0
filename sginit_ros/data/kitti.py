"""KITTI odometry folders: the official tree and the flat excerpt layout.

Official: ROOT/sequences/XX/{image_0,image_2,...}/%06d.png, calib.txt with
`P0:` prefixes, times.txt, ROOT/poses/XX.txt (+ depth_Y/, mask_Y/ from
`sginit synth`). Flat: ROOT/image_l/, calib.txt without prefixes (row i = Pi),
poses.txt, no times (10 Hz).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sginit_ros.data.frame import DataError, Frame
from sginit_ros.data.image_codec import opencv_to_uint8_rgb, read_image_file
from sginit_ros.data.trajectory_io import read_kitti_poses

FLAT_IMAGE_DIRS = {"l": ("image_l", 0), "r": ("image_r", 1)}
DEFAULT_FPS = 10.0


def _read_projection(calib: Path, row: int) -> np.ndarray:
    if not calib.is_file():
        raise DataError(f"missing calibration file {calib}")
    lines = [ln.strip() for ln in calib.read_text().splitlines() if ln.strip()]
    prefixed = {ln.split(":", 1)[0]: ln.split(":", 1)[1] for ln in lines if ":" in ln}
    if prefixed:
        key = f"P{row}"
        if key not in prefixed:
            raise DataError(f"{calib} has no {key}: line (cameras there: {', '.join(sorted(prefixed))})")
        text = prefixed[key]
    else:
        if row >= len(lines):
            raise DataError(f"{calib} has {len(lines)} projection rows, camera needs row {row}")
        text = lines[row]
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError as exc:
        raise DataError(f"{calib}: malformed projection row P{row}") from exc
    if values.size != 12:
        raise DataError(f"{calib}: P{row} must have 12 numbers, got {values.size}")
    return values.reshape(3, 4)


def is_kitti_folder(root: Path, sequence: str = "00") -> bool:
    """The official tree (sequences/XX/) or the flat excerpt layout (image_l/ or image_r/)."""
    return (root / "sequences" / sequence).is_dir() or any((root / d).is_dir() for d, _ in FLAT_IMAGE_DIRS.values())


class KittiOdometry:
    """Frame source over a KITTI folder; ground-truth poses and depth when present."""

    def __init__(self, root: str | Path, sequence: str = "00", camera: int | str = 2):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"KITTI root {self.root} is not a directory")
        official = self.root / "sequences" / sequence
        if official.is_dir():
            cam = int(camera)
            self.seq_dir = official
            self.image_dir = official / f"image_{cam}"
            calib_row = cam
            pose_file = self.root / "poses" / f"{sequence}.txt"
            times_file = official / "times.txt"
            self.depth_dir = official / f"depth_{cam}"
            self.mask_dir = official / f"mask_{cam}"
        elif any((self.root / d).is_dir() for d, _ in FLAT_IMAGE_DIRS.values()):
            key = camera if camera in FLAT_IMAGE_DIRS else "l"
            sub, calib_row = FLAT_IMAGE_DIRS[key]
            self.seq_dir = self.root
            self.image_dir = self.root / sub
            pose_file = self.root / "poses.txt"
            times_file = self.root / "times.txt"
            self.depth_dir = self.root / f"depth_{key}"
            self.mask_dir = self.root / f"mask_{key}"
        else:
            raise DataError(f"{self.root} is not a KITTI odometry folder "
                            f"(no sequences/{sequence}/ and no image_l/)")
        if not self.image_dir.is_dir():
            raise DataError(f"missing image folder {self.image_dir}")
        self.image_files = sorted(p for p in self.image_dir.iterdir() if p.suffix.lower() in (".png", ".jpg"))
        if not self.image_files:
            raise DataError(f"no images in {self.image_dir}")
        P = _read_projection(self.seq_dir / "calib.txt", calib_row)
        self.K = P[:, :3].copy()
        self.calib_file = self.seq_dir / "calib.txt"

        n = len(self.image_files)
        if times_file.is_file():
            times = np.loadtxt(times_file, ndmin=1)
            if len(times) != n:
                raise DataError(f"{times_file} has {len(times)} stamps for {n} images in {self.image_dir}")
            self.stamps_ns = np.round(times * 1e9).astype(np.int64)
        else:
            self.stamps_ns = np.round(np.arange(n) / DEFAULT_FPS * 1e9).astype(np.int64)
        self.pose_file = pose_file if pose_file.is_file() else None
        self.gt_poses = None
        if self.pose_file is not None:
            self.gt_poses = read_kitti_poses(pose_file)
            if len(self.gt_poses) != n:
                raise DataError(f"{pose_file} has {len(self.gt_poses)} poses for {n} images in {self.image_dir}")

    def __len__(self) -> int:
        return len(self.image_files)

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i %= len(self)
        path = self.image_files[i]
        return Frame(opencv_to_uint8_rgb(read_image_file(path)), int(self.stamps_ns[i]), self.K.copy(), i)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def has_depth(self) -> bool:
        return self.depth_dir.is_dir()

    def depth(self, i: int) -> np.ndarray | None:
        """Ground-truth depth in metres (0 = none), or None when the folder has none."""
        from sginit_ros.data.kitti_writer import decode_depth_png

        path = self.depth_dir / self.image_files[i].name
        if not path.is_file():
            return None
        raw = read_image_file(path)
        if raw.dtype != np.uint16:
            raise DataError(f"{path} is not a KITTI depth PNG (uint16)")
        return decode_depth_png(raw)

    def moving_mask(self, i: int) -> np.ndarray | None:
        path = self.mask_dir / self.image_files[i].name
        if not path.is_file():
            return None
        return read_image_file(path, cv2.IMREAD_GRAYSCALE) > 127
