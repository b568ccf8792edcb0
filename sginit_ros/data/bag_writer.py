"""Frame source -> rosbag2 (Jazzy, metadata version 9): `sginit kitti2bag`."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from sginit_ros.data.frame import DataError
from sginit_ros.data.ros_types import (CAMERA_INFO, IMAGE, ODOMETRY, camera_info_msg, image_msg, odometry_msg,
                                       typestore)


@dataclass
class BagTopics:
    image: str = "/camera/image_raw"
    camera_info: str = "/camera/camera_info"
    ground_truth: str = "/ground_truth/odom"
    camera_frame: str = "camera_optical_frame"  # REP 103 optical frame of the camera
    world_frame: str = "world"  # parent frame of the ground-truth poses


def storage_plugin(name: str):
    from rosbags.rosbag2 import StoragePlugin

    try:
        return {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[name]
    except KeyError:
        raise DataError(f"unknown storage {name!r}: mcap or sqlite3") from None


def write_frames_to_bag(source, out: str | Path, storage: str = "mcap", topics: BagTopics | None = None,
                        progress: Callable[[int], None] | None = None) -> dict:
    """Write every frame (and ground truth when the source has it); returns counts."""
    from rosbags.rosbag2 import Writer

    topics = topics or BagTopics()
    out = Path(out)
    if out.exists():
        raise DataError(f"output {out} already exists; choose a new path (bags are never overwritten)")
    ts = typestore()
    gt = getattr(source, "gt_poses", None)
    counts = {topics.image: 0, topics.camera_info: 0}
    if gt is not None:
        counts[topics.ground_truth] = 0
    with Writer(out, version=9, storage_plugin=storage_plugin(storage)) as writer:
        c_img = writer.add_connection(topics.image, IMAGE, typestore=ts)
        c_info = writer.add_connection(topics.camera_info, CAMERA_INFO, typestore=ts)
        c_gt = writer.add_connection(topics.ground_truth, ODOMETRY, typestore=ts) if gt is not None else None
        for frame in source:
            t = frame.stamp_ns
            info = camera_info_msg(frame.K, frame.size, t, topics.camera_frame)
            writer.write(c_info, t, ts.serialize_cdr(info, CAMERA_INFO))
            writer.write(c_img, t, ts.serialize_cdr(image_msg(frame.image, t, topics.camera_frame), IMAGE))
            counts[topics.camera_info] += 1
            counts[topics.image] += 1
            if c_gt is not None:
                odom = odometry_msg(gt[frame.index], t, topics.world_frame, topics.camera_frame)
                writer.write(c_gt, t, ts.serialize_cdr(odom, ODOMETRY))
                counts[topics.ground_truth] += 1
            if progress:
                progress(frame.index)
    return {"bag": str(out), "storage": storage, "messages": counts}
