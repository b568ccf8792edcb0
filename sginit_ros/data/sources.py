"""Opening any input as a frame source, chosen from what the path holds: a rosbag2 (directory
or bare .mcap / .db3), a video file, a KITTI odometry folder (official or flat), an RGB-D
folder (slambook2), a plain folder of frames, or a `synth:PRESET:SEED[:FRAMES]` drive rendered
on the fly. Every `sginit` command and vo_node's replay open their inputs here."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sginit_ros.data.frame import DataError

SYNTH_PREFIX = "synth:"


def open_source(spec: str | Path, sequence: str = "00", camera: str | int = 2, image_topic: str | None = None,
                intrinsics: np.ndarray | None = None, size: tuple[int, int] | None = None):
    """intrinsics: K for a video or a frame folder without K.txt (overrides K.txt); size: the
    render size of a synth: spec (default 192x640)."""
    text = str(spec)
    if text.startswith(SYNTH_PREFIX):
        return _synthetic(text, size)
    path = Path(spec)
    if not path.exists():
        raise DataError(f"input {path} does not exist")
    from sginit_ros.data.video import VIDEO_SUFFIXES

    if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
        from sginit_ros.data.video import VideoFile

        return VideoFile(path, intrinsics)
    if path.is_file() or (path / "metadata.yaml").is_file():
        from sginit_ros.data.bag import BagSource

        return BagSource(path, image_topic=image_topic)
    if (path / "color").is_dir() and (path / "intrinsics.txt").is_file():
        from sginit_ros.data.rgbd_folder import RgbdFolder

        return RgbdFolder(path)
    from sginit_ros.data.kitti import KittiOdometry, is_kitti_folder

    if is_kitti_folder(path, sequence):
        if (path / "image_l").is_dir() and str(camera) == "2":
            camera = "l"
        return KittiOdometry(path, sequence, int(camera) if str(camera).isdigit() else camera)
    from sginit_ros.data.image_folder import ImageFolder, is_image_folder

    if is_image_folder(path):
        return ImageFolder(path, intrinsics)
    raise DataError(f"{path} is not a recording this package reads: a rosbag2, a video, a KITTI odometry folder, "
                    "an RGB-D folder (color/ + intrinsics.txt) or a folder of PNG/JPEG frames (+ K.txt)")


def _synthetic(spec: str, size: tuple[int, int] | None):
    from sginit_ros.data.synthetic import SyntheticSource

    parts = spec.split(":")
    if len(parts) not in (3, 4):
        raise DataError(f"synthetic input must be synth:PRESET:SEED[:FRAMES], got {spec!r}")
    try:
        frames = int(parts[3]) if len(parts) == 4 else 200
        seed = int(parts[2])
    except ValueError:
        raise DataError(f"synthetic input must be synth:PRESET:SEED[:FRAMES] with integers, got {spec!r}") from None
    kwargs = {"size": size} if size else {}
    return SyntheticSource(parts[1], frames=frames, seed=seed, **kwargs)


def open_bag_for_replay(path: str | Path, image_topic: str, log):
    """vo_node's replay: the bag's image_topic, or its only image topic when it lacks that one."""
    from sginit_ros.data.bag import BagSource

    try:
        return BagSource(path, image_topic=image_topic)
    except DataError as exc:
        if "topic" not in str(exc):
            raise
        source = BagSource(path)  # the bag's only image topic, if it has just one
        log(f"{image_topic} is not in {path}; replaying its image topic {source.image_topic}")
        return source
