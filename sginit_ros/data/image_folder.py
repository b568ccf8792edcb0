"""Frame source over a plain folder of frames: sorted PNG/JPEG files in DIR or DIR/images/,
intrinsics from DIR/K.txt (3x3) or given (fx, fy, cx, cy), stamps from DIR/times.txt
(seconds, one per frame) or a fixed rate. What a phone, a dashcam export or a dataset
without ROS looks like (the Málaga extract in ../shared/data/malaga07 is one)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sginit_ros.data.frame import DataError, Frame
from sginit_ros.data.image_codec import opencv_to_uint8_rgb, read_image_file
from sginit_ros.geometry.camera import intrinsics_matrix

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEFAULT_FPS = 10.0


def parse_intrinsics(text: str) -> np.ndarray:
    """'fx,fy,cx,cy' -> K (the --intrinsics flag)."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise DataError(f"intrinsics must be fx,fy,cx,cy (four numbers), got {text!r}") from None
    if not (fx > 0 and fy > 0 and np.isfinite([cx, cy]).all()):
        raise DataError(f"intrinsics need fx, fy > 0 and a finite principal point, got {text!r}")
    return intrinsics_matrix(fx, fy, cx, cy)


def read_K_file(path: Path) -> np.ndarray:
    try:
        K = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read intrinsics {path}: {exc}") from None
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{path}: expected a 3x3 camera matrix with fx, fy > 0, got shape {K.shape}")
    return K


def image_files_in(root: Path) -> list[Path]:
    """The frames of a folder: its images, or those of its images/ subfolder, in name order."""
    for folder in (root / "images", root):
        if folder.is_dir():
            files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if files:
                return files
    return []


def is_image_folder(root: Path) -> bool:
    return root.is_dir() and bool(image_files_in(root))


class ImageFolder:
    """K: the intrinsics at the images' size (else DIR/K.txt); fps: the rate without times.txt."""

    gt_poses = None

    def __init__(self, root: str | Path, K: np.ndarray | None = None, fps: float = DEFAULT_FPS):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"image folder {self.root} is not a directory")
        self.image_files = image_files_in(self.root)
        if not self.image_files:
            raise DataError(f"no PNG or JPEG images in {self.root} or {self.root / 'images'}")
        if K is None:
            k_file = self.root / "K.txt"
            if not k_file.is_file():
                raise DataError(f"{self.root} has no K.txt; give the intrinsics (--intrinsics fx,fy,cx,cy)")
            K = read_K_file(k_file)
        self.K = np.asarray(K, dtype=np.float64)
        n = len(self.image_files)
        times_file = self.root / "times.txt"
        if times_file.is_file():
            try:
                times = np.loadtxt(times_file, ndmin=1)
            except ValueError as exc:
                raise DataError(f"{times_file}: not one number per line ({exc})") from None
            if times.ndim != 1 or len(times) != n:
                raise DataError(f"{times_file} has {len(times)} stamps for {n} images")
            self.stamps_ns = np.round(times * 1e9).astype(np.int64)
        else:
            self.stamps_ns = np.round(np.arange(n) / fps * 1e9).astype(np.int64)
        self._size: tuple[int, int] | None = None

    def __len__(self) -> int:
        return len(self.image_files)

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i %= len(self)
        path = self.image_files[i]
        image = opencv_to_uint8_rgb(read_image_file(path))
        if self._size is None:
            self._size = image.shape[:2]
        elif image.shape[:2] != self._size:
            raise DataError(f"{path}: image size {image.shape[1]}x{image.shape[0]} differs from the folder's "
                            f"{self._size[1]}x{self._size[0]} (K is for one size)")
        return Frame(image, int(self.stamps_ns[i]), self.K.copy(), i)

    def __iter__(self):
        return (self[i] for i in range(len(self)))
