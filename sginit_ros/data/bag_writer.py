"""Frame source -> rosbag2 (Jazzy, metadata version 9): `sginit kitti2bag`."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from sginit_ros.data.frame import DataError
from sginit_ros.data.ros_types import (CAMERA_INFO, IMAGE, ODOMETRY, camera_info_msg, depth_from_inv_depth,
                                       depth_image_msg, image_msg, odometry_msg, path_msg, typestore)

PATH = "nav_msgs/msg/Path"


@dataclass
class BagTopics:
    image: str = "/camera/image_raw"
    camera_info: str = "/camera/camera_info"
    ground_truth: str = "/ground_truth/odom"
    camera_frame: str = "camera_optical_frame"  # REP 103 optical frame of the camera
    world_frame: str = "world"  # parent frame of the ground-truth poses
    distortion_model: str = "plumb_bob"  # camera_info's, with d: the images' lens distortion (none by default)
    d: tuple[float, ...] = (0.0,) * 5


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
            info = camera_info_msg(frame.K, frame.size, t, topics.camera_frame, topics.distortion_model, topics.d)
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


def write_results_to_bag(out: str | Path, stamps_ns, T_world_cam, keyframe_depths: dict[int, np.ndarray],
                         gt_poses=None, prefix: str = "/sginit", odom_frame: str = "odom",
                         camera_frame: str = "camera_optical_frame") -> dict:
    """A VO run's results as the node would publish them: Odometry per frame, the final
    Path, keyframe depth (32FC1, metres) and ground truth when given. Never overwrites."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    out = Path(out)
    if out.exists():
        raise DataError(f"output {out} already exists; choose a new path (bags are never overwritten)")
    ts = typestore()
    topics = {"odometry": f"{prefix}/odometry", "path": f"{prefix}/path", "depth": f"{prefix}/keyframe_depth",
              "gt": "/ground_truth/odom"}
    counts = {t: 0 for t in topics.values()}
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        c_odom = writer.add_connection(topics["odometry"], ODOMETRY, typestore=ts)
        c_path = writer.add_connection(topics["path"], PATH, typestore=ts)
        c_depth = writer.add_connection(topics["depth"], IMAGE, typestore=ts)
        c_gt = writer.add_connection(topics["gt"], ODOMETRY, typestore=ts) if gt_poses is not None else None
        for i, (t, T) in enumerate(zip(stamps_ns, T_world_cam)):
            t = int(t)
            writer.write(c_odom, t, ts.serialize_cdr(odometry_msg(T, t, odom_frame, camera_frame), ODOMETRY))
            counts[topics["odometry"]] += 1
            if i in keyframe_depths:
                depth = depth_from_inv_depth(keyframe_depths[i])
                writer.write(c_depth, t, ts.serialize_cdr(depth_image_msg(depth, t, camera_frame), IMAGE))
                counts[topics["depth"]] += 1
            if c_gt is not None:
                writer.write(c_gt, t, ts.serialize_cdr(odometry_msg(gt_poses[i], t, "world", camera_frame), ODOMETRY))
                counts[topics["gt"]] += 1
        if len(stamps_ns):
            last = int(stamps_ns[-1])
            writer.write(c_path, last, ts.serialize_cdr(path_msg(T_world_cam, stamps_ns, odom_frame), PATH))
            counts[topics["path"]] += 1
    return {"bag": str(out), "messages": {k: v for k, v in counts.items() if v or k != topics["gt"]}}
