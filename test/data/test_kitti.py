"""KITTI folders: the real excerpt in ../shared/data and our official-layout writer."""
import shutil

import numpy as np
import pytest

from sginit_ros.data.frame import DataError
from sginit_ros.data.kitti import KittiOdometry
from sginit_ros.data.kitti_writer import write_synthetic_kitti
from sginit_ros.data.synth import SyntheticSequence

SYNTH = dict(preset="urban", frames=5, seed=21, size=(96, 320))


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    write_synthetic_kitti(root, SYNTH, workers=1)
    return root


def test_flat_layout_of_the_real_excerpt(kitti_seq_a):
    src = KittiOdometry(kitti_seq_a)
    assert len(src) == 51
    assert src.K[0, 0] == pytest.approx(707.0912) and src.K[1, 2] == pytest.approx(183.1104)
    f = src[0]
    assert f.image.dtype == np.uint8 and f.image.shape == (370, 1226)
    assert src.gt_poses.shape == (51, 4, 4) and np.allclose(src.gt_poses[0], np.eye(4))
    assert np.all(np.diff(src.stamps_ns) == 100_000_000)  # no times.txt: 10 Hz
    length = np.linalg.norm(np.diff(src.gt_poses[:, :3, 3], axis=0), axis=1).sum()
    assert 59.0 < length < 61.0


def test_official_layout_matches_renderer(synth_root):
    src = KittiOdometry(synth_root, "00", 2)
    seq = SyntheticSequence(**SYNTH)
    assert len(src) == 5
    assert np.allclose(src.K, seq.K)
    assert np.allclose(src.gt_poses, seq.poses, atol=1e-8)
    assert np.array_equal(src.stamps_ns, seq.stamps_ns)
    rendered = seq.render(3)
    assert np.array_equal(src[3].image, rendered.image)
    assert np.abs(src.depth(3) - rendered.depth).max() <= 1 / 512 + 1e-6
    assert src.moving_mask(3) is None  # urban has no moving objects


def _copy(root, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(root, dst)
    return dst


def test_missing_calib_names_the_file(synth_root, tmp_path):
    root = _copy(synth_root, tmp_path)
    (root / "sequences" / "00" / "calib.txt").unlink()
    with pytest.raises(DataError, match=r"missing calibration file .*calib\.txt"):
        KittiOdometry(root)


def test_pose_count_mismatch_names_the_file(synth_root, tmp_path):
    root = _copy(synth_root, tmp_path)
    poses = root / "poses" / "00.txt"
    poses.write_text("\n".join(poses.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(DataError, match=r"00\.txt has 4 poses for 5 images"):
        KittiOdometry(root)


def test_missing_camera_in_calib(synth_root, tmp_path):
    root = _copy(synth_root, tmp_path)
    calib = root / "sequences" / "00" / "calib.txt"
    calib.write_text("P0: " + " ".join(["1"] * 12) + "\n")
    with pytest.raises(DataError, match="no P2: line"):
        KittiOdometry(root)


def test_not_a_kitti_folder(tmp_path):
    with pytest.raises(DataError, match="not a KITTI odometry folder"):
        KittiOdometry(tmp_path)
    with pytest.raises(DataError, match="not a directory"):
        KittiOdometry(tmp_path / "absent")


def test_writer_refuses_to_overwrite(synth_root):
    with pytest.raises(DataError, match="already exists; pass --force"):
        write_synthetic_kitti(synth_root, SYNTH, workers=1)
