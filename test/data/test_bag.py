"""rosbag2 round trips and the reader's handling of encodings and broken input."""
import cv2
import numpy as np
import pytest

from sginit_ros.data.bag import BagSource
from sginit_ros.data.bag_writer import write_frames_to_bag
from sginit_ros.data.frame import DataError
from sginit_ros.data.kitti import KittiOdometry
from sginit_ros.data.ros_types import (CAMERA_INFO, COMPRESSED_IMAGE, IMAGE, camera_info_msg, header,
                                       typestore)
from sginit_ros.data.synthetic import SyntheticSource


def _assert_same(source, bag):
    frames_a, frames_b = list(source), list(bag)
    assert len(frames_a) == len(frames_b) == len(bag)
    for a, b in zip(frames_a, frames_b):
        assert np.array_equal(a.image, b.image)
        assert np.allclose(a.K, b.K, atol=1e-12)
        assert a.stamp_ns == b.stamp_ns
    assert np.allclose(source.gt_poses, bag.gt_poses, atol=1e-9)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_synthetic_round_trip(tmp_path, storage):
    src = SyntheticSource("turns", frames=6, seed=2, size=(96, 320))
    summary = write_frames_to_bag(src, tmp_path / "bag", storage)
    assert summary["messages"] == {"/camera/image_raw": 6, "/camera/camera_info": 6, "/ground_truth/odom": 6}
    assert "version: 9" in (tmp_path / "bag" / "metadata.yaml").read_text()
    with BagSource(tmp_path / "bag") as bag:
        assert bag.image_topic == "/camera/image_raw" and bag.camera_info_topic == "/camera/camera_info"
        _assert_same(src, bag)
        assert np.array_equal(bag[4].image, src[4].image)  # random access


def test_real_kitti_round_trip_and_bare_mcap(tmp_path, kitti_seq_a):
    src = KittiOdometry(kitti_seq_a)
    write_frames_to_bag(src, tmp_path / "bag", "mcap")
    with BagSource(tmp_path / "bag") as bag:
        _assert_same(src, bag)
        assert bag[0].K[0, 0] == pytest.approx(707.0912)
    mcap_file = next((tmp_path / "bag").glob("*.mcap"))
    with BagSource(mcap_file) as bare:
        assert len(bare) == 51 and np.array_equal(bare[50].image, src[50].image)


def _write_bag(path, images, storage="mcap", extra_image_topic=False):
    """A bag with hand-built (topic, msgtype, message) tuples plus one camera_info."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        c_info = w.add_connection("/cam/camera_info", CAMERA_INFO, typestore=ts)
        w.write(c_info, 1, ts.serialize_cdr(camera_info_msg(K, (24, 32), 1, "cam"), CAMERA_INFO))
        cons = {}
        for k, (topic, msgtype, msg) in enumerate(images):
            if topic not in cons:
                cons[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(cons[topic], 10 + k, ts.serialize_cdr(msg, msgtype))
        if extra_image_topic:
            other = w.add_connection("/other/image", IMAGE, typestore=ts)
            w.write(other, 99, ts.serialize_cdr(images[0][2], IMAGE))
    return K


def _raw(arr, encoding, stamp=5, bigendian=0):
    ts = typestore()
    data = np.ascontiguousarray(arr)
    if data.dtype == np.uint16 and bigendian:
        data = data.astype(">u2")
    h, w = arr.shape[:2]
    return ts.types[IMAGE](header=header(stamp, "cam"), height=h, width=w, encoding=encoding,
                           is_bigendian=bigendian, step=data.strides[0], data=data.view(np.uint8).reshape(-1))


def _compressed(arr, ext):
    ts = typestore()
    ok, buf = cv2.imencode(ext, arr[..., ::-1] if arr.ndim == 3 else arr)
    return ts.types[COMPRESSED_IMAGE](header=header(6, "cam"), format=ext[1:],
                                      data=np.frombuffer(buf.tobytes(), np.uint8))


def test_encodings(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
    mono = rng.integers(0, 255, (24, 32), dtype=np.uint8)
    mono16 = rng.integers(0, 65535, (24, 32), dtype=np.uint16)
    cases = [
        (_raw(mono, "mono8"), mono),
        (_raw(rgb, "rgb8"), rgb),
        (_raw(np.ascontiguousarray(rgb[..., ::-1]), "bgr8"), rgb),
        (_raw(mono16, "mono16"), (mono16 >> 8).astype(np.uint8)),
        (_raw(mono16, "mono16", bigendian=1), (mono16 >> 8).astype(np.uint8)),
    ]
    for k, (msg, expected) in enumerate(cases):
        path = tmp_path / f"raw{k}"
        K = _write_bag(path, [("/cam/image", IMAGE, msg)])
        with BagSource(path) as bag:
            (frame,) = list(bag)
            assert np.array_equal(frame.image, expected), msg.encoding
            assert np.allclose(frame.K, K) and frame.stamp_ns == 5
    smooth = cv2.GaussianBlur(rgb, (7, 7), 3)
    for ext, tol in ((".png", 0), (".jpg", 12)):
        path = tmp_path / f"comp{ext[1:]}"
        _write_bag(path, [("/cam/image", COMPRESSED_IMAGE, _compressed(smooth, ext))])
        with BagSource(path) as bag:
            (frame,) = list(bag)
            assert bag.compressed and frame.image.shape == (24, 32, 3)
            assert np.abs(frame.image.astype(int) - smooth.astype(int)).mean() <= tol


def test_unknown_encoding_is_a_clear_error(tmp_path):
    _write_bag(tmp_path / "b", [("/cam/image", IMAGE, _raw(np.zeros((24, 32), np.uint8), "yuv422"))])
    with BagSource(tmp_path / "b") as bag, pytest.raises(DataError, match=r"message 0: unsupported image encoding"):
        list(bag)


def test_wrong_data_length_is_a_clear_error(tmp_path):
    msg = _raw(np.zeros((24, 32), np.uint8), "mono8")
    msg.height = 48
    _write_bag(tmp_path / "b", [("/cam/image", IMAGE, msg)])
    with BagSource(tmp_path / "b") as bag, pytest.raises(DataError, match="expected step x height"):
        list(bag)


def test_topic_selection_errors(tmp_path):
    msg = _raw(np.zeros((24, 32), np.uint8), "mono8")
    _write_bag(tmp_path / "two", [("/cam/image", IMAGE, msg)], extra_image_topic=True)
    with pytest.raises(DataError, match=r"several image topics .*--image-topic"):
        BagSource(tmp_path / "two")
    with BagSource(tmp_path / "two", image_topic="/cam/image") as bag:
        assert len(bag) == 1
    with pytest.raises(DataError, match=r"no image topic '/nope' \(image topics: /cam/image, /other/image\)"):
        BagSource(tmp_path / "two", image_topic="/nope")
    with pytest.raises(DataError, match="no camera_info topic '/x'"):
        BagSource(tmp_path / "two", image_topic="/cam/image", camera_info_topic="/x")


def test_missing_empty_and_truncated_bags(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        BagSource(tmp_path / "absent")
    (tmp_path / "dir").mkdir()
    with pytest.raises(DataError, match="without metadata.yaml"):
        BagSource(tmp_path / "dir")
    empty = tmp_path / "empty.mcap"
    empty.touch()
    with pytest.raises(DataError, match="empty"):
        BagSource(empty)
    src = SyntheticSource("urban", frames=4, seed=1, size=(96, 320))
    write_frames_to_bag(src, tmp_path / "full", "mcap")
    mcap_file = next((tmp_path / "full").glob("*.mcap"))
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=str(tmp_path / "full")):
        with BagSource(tmp_path / "full") as bag:
            list(bag)


def test_bag_writer_refuses_to_overwrite(tmp_path):
    src = SyntheticSource("urban", frames=2, seed=1, size=(96, 320))
    write_frames_to_bag(src, tmp_path / "bag")
    with pytest.raises(DataError, match="already exists"):
        write_frames_to_bag(src, tmp_path / "bag")
