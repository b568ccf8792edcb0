"""Frame source over an RGB-D folder in the slambook2 layout: color/N.png,
depth/N.pgm (uint16, value / depth_scale = metres), intrinsics.txt
(fx/fy/cx/cy/depth_scale lines) and pose.txt (tx ty tz qx qy qz qw, T_world_cam)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sginit_ros.data.frame import DataError, Frame
from sginit_ros.data.image_codec import opencv_to_uint8_rgb, read_image_file
from sginit_ros.geometry.camera import intrinsics_matrix


def _read_intrinsics(path: Path) -> dict:
    values = {}
    for line in path.read_text().splitlines():
        line = line.split("#")[0].split()
        if len(line) == 2:
            try:
                values[line[0]] = float(line[1])
            except ValueError:
                raise DataError(f"{path}: malformed line {' '.join(line)!r}") from None
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in values]
    if missing:
        raise DataError(f"{path}: missing {', '.join(missing)}")
    return values


def _numeric_key(p: Path):
    return (int(p.stem), "") if p.stem.isdigit() else (1 << 62, p.stem)


class RgbdFolder:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        intr = self.root / "intrinsics.txt"
        if not (self.root / "color").is_dir() or not intr.is_file():
            raise DataError(f"{self.root} is not an RGB-D folder (needs color/ and intrinsics.txt)")
        values = _read_intrinsics(intr)
        self.K = intrinsics_matrix(values["fx"], values["fy"], values["cx"], values["cy"])
        self.depth_scale = values.get("depth_scale", 1000.0)
        self.image_files = sorted((p for p in (self.root / "color").iterdir() if p.suffix.lower() in (".png", ".jpg")),
                                  key=_numeric_key)
        if not self.image_files:
            raise DataError(f"no images in {self.root / 'color'}")
        self.stamps_ns = np.arange(len(self.image_files), dtype=np.int64) * 100_000_000
        self.gt_poses = None
        pose_file = self.root / "pose.txt"
        if pose_file.is_file():
            from sginit_ros.data.trajectory_io import tum_rows_to_matrices

            rows = np.loadtxt(pose_file, ndmin=2)
            if rows.shape != (len(self.image_files), 7):
                raise DataError(f"{pose_file}: expected {len(self.image_files)} rows of 7 numbers, got {rows.shape}")
            self.gt_poses = tum_rows_to_matrices(rows)

    def __len__(self) -> int:
        return len(self.image_files)

    def __getitem__(self, i: int) -> Frame:
        return Frame(opencv_to_uint8_rgb(read_image_file(self.image_files[i])), int(self.stamps_ns[i]),
                     self.K.copy(), i)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def has_depth(self) -> bool:
        return (self.root / "depth").is_dir()

    def depth(self, i: int) -> np.ndarray | None:
        stem = self.image_files[i].stem
        for suffix in (".pgm", ".png"):
            path = self.root / "depth" / f"{stem}{suffix}"
            if path.is_file():
                raw = read_image_file(path)
                if raw.dtype != np.uint16:
                    raise DataError(f"{path} is not a uint16 depth image")
                return raw.astype(np.float32) / self.depth_scale
        return None
