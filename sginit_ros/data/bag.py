"""rosbag2 recordings (directories with mcap or sqlite3 storage, and bare .mcap
files) as a frame source, read with rosbags and the Jazzy typestore."""
from __future__ import annotations

import bisect
from pathlib import Path

import numpy as np

from sginit_ros.data.calibration import Calibration, calibration_from_msg
from sginit_ros.data.frame import DataError, Frame
from sginit_ros.data.image_codec import decode_compressed, decode_image
from sginit_ros.data.ros_types import (CAMERA_INFO, COMPRESSED_IMAGE, IMAGE, ODOMETRY, pose_to_matrix,
                                       stamp_to_ns, typestore)

GT_TOPIC = "/ground_truth/odom"


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise DataError(f"bag {path} does not exist")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise DataError(f"{path} is a directory without metadata.yaml: not a rosbag2 recording")
    if path.is_file() and path.stat().st_size == 0:
        raise DataError(f"bag {path} is empty")
    reader = AnyReader([path], default_typestore=typestore())
    try:
        reader.open()
    except Exception as exc:  # rosbags raises several types for broken files
        raise DataError(f"cannot open bag {path}: {exc}") from exc
    return reader


def _camera_info_namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0] + "/camera_info"


class BagSource:
    """Frames from an image topic, each paired with the latest camera_info."""

    def __init__(self, path: str | Path, image_topic: str | None = None, camera_info_topic: str | None = None,
                 gt_topic: str = GT_TOPIC):
        self.path = Path(path)
        self._reader = _open_reader(self.path)
        try:
            self._select_topics(image_topic, camera_info_topic, gt_topic)
            self._read_camera_infos()
            self._read_ground_truth()
        except DataError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise DataError(f"cannot read bag {self.path}: {exc}") from exc
        self._log_times: list[int] | None = None
        self._stamps: np.ndarray | None = None

    # ------------------------------------------------------------------ set-up
    def _select_topics(self, image_topic, camera_info_topic, gt_topic):
        cons = self._reader.connections
        images = {c.topic: c for c in cons if c.msgtype in (IMAGE, COMPRESSED_IMAGE)}
        infos = {c.topic: c for c in cons if c.msgtype == CAMERA_INFO}
        if image_topic is None:
            if not images:
                raise DataError(f"bag {self.path} has no sensor_msgs/Image or CompressedImage topic")
            if len(images) > 1:
                raise DataError(f"bag {self.path} has several image topics ({', '.join(sorted(images))}); "
                                "choose one with --image-topic")
            image_topic = next(iter(images))
        elif image_topic not in images:
            raise DataError(f"bag {self.path} has no image topic {image_topic!r} "
                            f"(image topics: {', '.join(sorted(images)) or 'none'})")
        if camera_info_topic is None:
            guess = _camera_info_namespace(image_topic)
            if guess in infos:
                camera_info_topic = guess
            elif len(infos) == 1:
                camera_info_topic = next(iter(infos))
            elif not infos:
                raise DataError(f"bag {self.path} has no sensor_msgs/CameraInfo topic; intrinsics are needed")
            else:
                raise DataError(f"bag {self.path} has several camera_info topics ({', '.join(sorted(infos))}); "
                                "choose one with --camera-info-topic")
        elif camera_info_topic not in infos:
            raise DataError(f"bag {self.path} has no camera_info topic {camera_info_topic!r} "
                            f"(camera_info topics: {', '.join(sorted(infos)) or 'none'})")
        self.image_topic = image_topic
        self.camera_info_topic = camera_info_topic
        self._image_con = images[image_topic]
        self._info_con = infos[camera_info_topic]
        self.compressed = self._image_con.msgtype == COMPRESSED_IMAGE
        gt = [c for c in cons if c.topic == gt_topic and c.msgtype == ODOMETRY]
        self._gt_con = gt[0] if gt else None
        self.gt_topic = gt_topic if gt else None

    def _read_camera_infos(self):
        self._info_times: list[int] = []
        self._calibrations: list[Calibration] = []
        for con, t, raw in self._reader.messages(connections=[self._info_con]):
            msg = self._reader.deserialize(raw, con.msgtype)
            self._info_times.append(t)
            self._calibrations.append(calibration_from_msg(msg, f"bag {self.path}: {self.camera_info_topic} "
                                                                f"at t={t} ns"))
        if not self._info_times:
            raise DataError(f"bag {self.path}: topic {self.camera_info_topic} holds no messages")

    def _read_ground_truth(self):
        self.gt_stamps_ns = None
        self._gt_by_stamp: dict[int, np.ndarray] = {}
        if self._gt_con is None:
            return
        for con, _, raw in self._reader.messages(connections=[self._gt_con]):
            msg = self._reader.deserialize(raw, con.msgtype)
            self._gt_by_stamp[stamp_to_ns(msg.header.stamp)] = pose_to_matrix(msg.pose.pose)
        self.gt_stamps_ns = np.array(sorted(self._gt_by_stamp), dtype=np.int64)

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return int(self._image_con.msgcount)

    def _calibration_at(self, log_time: int) -> Calibration:
        # The latest camera_info at or before the image; the first one for images before it.
        return self._calibrations[max(bisect.bisect_right(self._info_times, log_time) - 1, 0)]

    def _decode(self, raw: bytes, con) -> tuple[np.ndarray, int]:
        msg = self._reader.deserialize(raw, con.msgtype)
        if self.compressed:
            image = decode_compressed(msg.format, msg.data)
        else:
            image = decode_image(msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step, msg.data)
        return image, stamp_to_ns(msg.header.stamp)

    def _frame(self, index: int, con, log_time: int, raw: bytes) -> Frame:
        try:
            image, stamp = self._decode(raw, con)
        except DataError as exc:
            raise DataError(f"bag {self.path}, {self.image_topic} message {index}: {exc}") from exc
        stamp = stamp or log_time
        calibration = self._calibration_at(log_time)
        return Frame(calibration.undistort(image), stamp, calibration.K_at(image.shape[:2]), index)

    def __iter__(self):
        try:
            for i, (con, t, raw) in enumerate(self._reader.messages(connections=[self._image_con])):
                yield self._frame(i, con, t, raw)
        except DataError:
            raise
        except Exception as exc:  # truncated chunks surface mid-iteration
            raise DataError(f"bag {self.path} is corrupt or truncated: {exc}") from exc

    def __getitem__(self, i: int) -> Frame:
        if self._log_times is None:
            self._log_times = [t for _, t, _ in self._reader.messages(connections=[self._image_con])]
        if not 0 <= i < len(self._log_times):
            raise IndexError(i)
        t = self._log_times[i]
        for con, tt, raw in self._reader.messages(connections=[self._image_con], start=t, stop=t + 1):
            return self._frame(i, con, tt, raw)
        raise DataError(f"bag {self.path}: image {i} vanished")  # pragma: no cover

    @property
    def stamps_ns(self) -> np.ndarray:
        if self._stamps is None:
            stamps = []
            for con, t, raw in self._reader.messages(connections=[self._image_con]):
                msg = self._reader.deserialize(raw, con.msgtype)
                stamps.append(stamp_to_ns(msg.header.stamp) or t)
            self._stamps = np.array(stamps, dtype=np.int64)
        return self._stamps

    @property
    def gt_poses(self) -> np.ndarray | None:
        """Ground-truth pose per image (matched by stamp), or None without a full match."""
        if not self._gt_by_stamp:
            return None
        out = []
        for stamp in self.stamps_ns:
            T = self._gt_by_stamp.get(int(stamp))
            if T is None:
                return None
            out.append(T)
        return np.stack(out)

    def raw_ground_truth(self):
        """(log_time_ns, CDR bytes) of every ground-truth message, for copying into another bag."""
        if self._gt_con is None:
            return
        for _con, t, raw in self._reader.messages(connections=[self._gt_con]):
            yield t, raw

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001 - closing a broken bag must not mask the real error
                pass
            self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
