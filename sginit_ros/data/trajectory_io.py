"""Trajectory files: KITTI (12 numbers a line, row-major 3x4) and TUM
(`stamp tx ty tz qx qy qz qw`). All I/O of poses lives here."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sginit_ros.data.frame import DataError


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """(N, 4, 4) poses from a KITTI pose file."""
    path = Path(path)
    try:
        rows = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read KITTI poses {path}: {exc}") from exc
    if rows.shape[1] != 12:
        raise DataError(f"{path}: expected 12 numbers per line, got {rows.shape[1]}")
    if not np.all(np.isfinite(rows)):
        raise DataError(f"{path}: poses contain NaN or infinite values")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    return T


def write_kitti_poses(path: str | Path, poses: np.ndarray) -> None:
    poses = np.asarray(poses)
    np.savetxt(path, poses[:, :3, :].reshape(len(poses), 12), fmt="%.9e")


def poses_to_tum_rows(stamps_s: np.ndarray, poses: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x y z w, as ROS
    return np.column_stack([stamps_s, poses[:, :3, 3], q])


def write_tum(path: str | Path, stamps_s: np.ndarray, poses: np.ndarray) -> None:
    np.savetxt(path, poses_to_tum_rows(np.asarray(stamps_s, dtype=np.float64), np.asarray(poses)),
               fmt=["%.9f"] + ["%.9e"] * 7)


def tum_rows_to_matrices(rows: np.ndarray) -> np.ndarray:
    """N×7 (tx ty tz qx qy qz qw) -> N×4×4."""
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(rows[:, 3:7]).as_matrix()
    T[:, :3, 3] = rows[:, :3]
    return T


def write_trajectory(tum_path: str | Path, kitti_path: str | Path, stamps_ns: np.ndarray, poses: np.ndarray) -> None:
    """The same trajectory as a TUM file (seconds) and a KITTI file."""
    write_tum(tum_path, np.asarray(stamps_ns).astype(np.float64) * 1e-9, poses)
    write_kitti_poses(kitti_path, poses)


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    path = Path(path)
    try:
        rows = np.loadtxt(path, ndmin=2, comments="#")
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read TUM trajectory {path}: {exc}") from exc
    if rows.shape[1] != 8:
        raise DataError(f"{path}: expected 8 columns (stamp tx ty tz qx qy qz qw), got {rows.shape[1]}")
    return rows[:, 0], tum_rows_to_matrices(rows[:, 1:8])
