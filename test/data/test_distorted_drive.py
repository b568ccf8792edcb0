"""A drive seen through a distorting lens (plumb_bob, KITTI-like barrel distortion), recorded
into a bag whose camera_info carries D, is tracked about as well as the same drive seen by a
pinhole camera; with D ignored it is not (bench/distortion.py measures this over many drives)."""
import pytest

from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.data.bag import BagSource
from sginit_ros.data.bag_writer import BagTopics, write_frames_to_bag
from sginit_ros.data.synth.distortion import KITTI_LIKE, drive_pair
from sginit_ros.eval.trajectory_metrics import trajectory_errors
from sginit_ros.pipeline import run_vo

pytestmark = pytest.mark.slow


def test_a_distorted_bag_is_tracked_like_the_pinhole_drive(tmp_path):
    model, D = KITTI_LIKE
    pinhole, distorted = drive_pair("urban", 5, 24, (192, 640), model, D)
    write_frames_to_bag(distorted, tmp_path / "bag", topics=BagTopics(distortion_model=model, d=D))
    cfg = from_flat({}, base=SginitConfig())

    def ate(source):
        _, traj, _, _ = run_vo(source, cfg)
        return trajectory_errors(pinhole.gt_poses, traj.T_world_cam)["ate_sim3"]

    with BagSource(tmp_path / "bag") as bag:
        frame = next(iter(bag))
        assert frame.image.shape == pinhole[0].image.shape
        undistorted = ate(bag)
    plain, ignored = ate(pinhole), ate(distorted)
    assert undistorted < 1.5 * plain + 0.02, (plain, undistorted)
    assert ignored > 3 * undistorted, (ignored, undistorted)
