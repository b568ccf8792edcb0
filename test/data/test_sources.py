"""open_source: every kind of input a user hands to `sginit run`, `train` and `to-bag`, and
the one clear error for what is not one (missing K, unreadable frame, size change)."""
import cv2
import numpy as np
import pytest

from sginit_ros.data.frame import DataError
from sginit_ros.data.image_folder import ImageFolder, parse_intrinsics
from sginit_ros.data.sources import open_source
from sginit_ros.data.synthetic import SyntheticSource

K_TEXT = "200 0 160\n0 200 48\n0 0 1\n"


@pytest.fixture(scope="module")
def frames():
    return list(SyntheticSource("urban", frames=5, seed=3, size=(96, 320)))


def _folder(root, frames, sub="images", times=True, K=True, ext=".png"):
    (root / sub).mkdir(parents=True)
    for f in frames:
        cv2.imwrite(str(root / sub / f"{f.index:06d}{ext}"), f.image[..., ::-1])
    if K:
        (root / "K.txt").write_text(K_TEXT)
    if times:
        (root / "times.txt").write_text("".join(f"{0.25 * n}\n" for n in range(len(frames))))
    return root


def test_a_folder_of_frames_with_K_and_times(tmp_path, frames):
    root = _folder(tmp_path / "drive", frames)
    source = open_source(root)
    assert isinstance(source, ImageFolder) and len(source) == 5
    got = list(source)
    assert [f.stamp_ns for f in got] == [n * 250_000_000 for n in range(5)]
    assert np.array_equal(got[2].image, frames[2].image) and np.allclose(got[0].K, np.loadtxt(root / "K.txt"))
    # frames in the folder itself, no times.txt (10 Hz), JPEG, intrinsics given instead of K.txt
    flat = _folder(tmp_path / "flat", frames, sub=".", times=False, K=False, ext=".jpg")
    K = parse_intrinsics("210,211,159.5,47.5")
    got = list(open_source(flat, intrinsics=K))
    assert [f.stamp_ns for f in got] == [n * 100_000_000 for n in range(5)] and np.allclose(got[0].K, K)
    assert np.abs(got[0].image.astype(int) - frames[0].image).mean() < 6  # (JPEG)


def test_frame_folders_fail_clearly(tmp_path, frames):
    no_k = _folder(tmp_path / "no_k", frames, K=False)
    with pytest.raises(DataError, match="no K.txt; give the intrinsics"):
        open_source(no_k)
    resized = _folder(tmp_path / "resized", frames)
    cv2.imwrite(str(resized / "images" / "000003.png"), np.zeros((50, 60, 3), np.uint8))
    with pytest.raises(DataError, match="000003.png: image size 60x50 differs"):
        list(open_source(resized))
    broken = _folder(tmp_path / "broken", frames)
    (broken / "images" / "000001.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(DataError, match="000001.png"):
        list(open_source(broken))
    short = _folder(tmp_path / "short_times", frames)
    (short / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(DataError, match="2 stamps for 5 images"):
        open_source(short)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="not a recording this package reads"):
        open_source(tmp_path / "empty")
    with pytest.raises(DataError, match="does not exist"):
        open_source(tmp_path / "missing")
    with pytest.raises(DataError, match="fx,fy,cx,cy"):
        parse_intrinsics("1,2,3")


def test_a_video_with_intrinsics(tmp_path, frames):
    path = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 96))
    assert writer.isOpened()
    for f in frames:
        writer.write(np.ascontiguousarray(f.image[..., ::-1]))
    writer.release()
    with pytest.raises(DataError, match="carries no intrinsics"):
        open_source(path)
    K = parse_intrinsics("200,200,160,48")
    got = list(open_source(path, intrinsics=K))
    assert len(got) == 5 and got[0].image.shape == (96, 320, 3) and np.allclose(got[0].K, K)
    stamps = [f.stamp_ns for f in got]
    assert stamps == sorted(set(stamps)) and abs((stamps[1] - stamps[0]) - 100_000_000) < 2_000_000
    assert np.abs(got[1].image.astype(int) - frames[1].image).mean() < 8  # (MJPG)


def test_synthetic_specs(frames):
    source = open_source("synth:urban:3:5", size=(96, 320))
    assert len(source) == 5 and np.array_equal(source[2].image, frames[2].image)
    with pytest.raises(DataError, match="synth:PRESET:SEED"):
        open_source("synth:urban")
