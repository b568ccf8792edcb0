"""`sginit synth` and `sginit kitti2bag` as users run them."""
import json
import subprocess
from pathlib import Path

import pytest


def _run(venv_bin, *args, timeout=300):
    return subprocess.run([str(venv_bin / "sginit"), *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory, venv_bin):
    out = tmp_path_factory.mktemp("cli") / "kitti"
    res = _run(venv_bin, "synth", "--out", str(out), "--preset", "dynamic", "--frames", "4", "--seed", "5",
               "--size", "96x320", "--workers", "2")
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)


def test_synth_prints_what_it_wrote(synth_dir):
    out, summary = synth_dir
    assert summary["frames"] == 4 and summary["preset"] == "dynamic" and summary["size"] == [96, 320]
    seq = out / "sequences" / "00"
    assert len(list((seq / "image_2").glob("*.png"))) == 4
    assert len(list((seq / "depth_2").glob("*.png"))) == 4
    assert len(list((seq / "mask_2").glob("*.png"))) == 4
    assert (out / "poses" / "00.txt").read_text().count("\n") == 4
    assert (seq / "calib.txt").read_text().startswith("P0: ")
    assert any(str(seq / "image_2") == w for w in summary["written"])


def test_synth_refuses_to_overwrite(synth_dir, venv_bin):
    out, _ = synth_dir
    res = _run(venv_bin, "synth", "--out", str(out), "--frames", "2", "--size", "96x320")
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "--force" in res.stderr


def test_synth_bad_size(venv_bin, tmp_path):
    res = _run(venv_bin, "synth", "--out", str(tmp_path), "--size", "big")
    assert res.returncode == 2 and "HEIGHTxWIDTH" in res.stderr


def test_kitti2bag_and_refusal(synth_dir, venv_bin, tmp_path):
    out, _ = synth_dir
    bag = tmp_path / "bag"
    res = _run(venv_bin, "kitti2bag", "--root", str(out), "--out", str(bag), "--storage", "sqlite3")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["messages"]["/camera/image_raw"] == 4 and summary["storage"] == "sqlite3"
    assert list(bag.glob("*.db3"))
    again = _run(venv_bin, "kitti2bag", "--root", str(out), "--out", str(bag))
    assert again.returncode == 2 and "already exists" in again.stderr


def test_kitti2bag_missing_calib(venv_bin, tmp_path):
    (tmp_path / "image_l").mkdir()
    import numpy as np
    import cv2

    cv2.imwrite(str(tmp_path / "image_l" / "000000.png"), np.zeros((8, 8), np.uint8))
    res = _run(venv_bin, "kitti2bag", "--root", str(tmp_path), "--out", str(tmp_path / "bag"))
    assert res.returncode == 2
    assert "missing calibration file" in res.stderr and "calib.txt" in res.stderr
    assert not (tmp_path / "bag").exists()


def test_eval_prints_evo_figures(venv_bin, shared_data):
    d = shared_data / "evo_traj"
    res = _run(venv_bin, "eval", "--gt", str(d / "KITTI_00_gt.txt"), "--est", str(d / "KITTI_00_ORB.txt"))
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert abs(out["ate_se3"] - 1.3034) < 1e-4 and {"ate", "ate_sim3", "rpe_10m"} <= set(out)
    bad = _run(venv_bin, "eval", "--gt", str(d / "KITTI_00_gt.txt"), "--est", str(d / "SOURCE.txt"))
    assert bad.returncode == 2 and "SOURCE.txt" in bad.stderr


def test_run_on_a_bag_writes_every_output(synth_dir, venv_bin, tmp_path):
    out, _ = synth_dir
    bag = tmp_path / "bag"
    assert _run(venv_bin, "kitti2bag", "--root", str(out), "--out", str(bag)).returncode == 0
    res = _run(venv_bin, "run", "--input", str(bag), "--out", str(tmp_path / "run"), "--size", "96x320")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["frames"] == 4 and "metrics" in summary
    assert 0 < summary["fps_end_to_end"] <= summary["fps"]  # (the latter counts tracking only)
    for name in ("trajectory_tum.txt", "trajectory_kitti.txt", "config.yaml", "keyframes.npz", "trajectory.png",
                 "metrics.json", "timing.json"):
        assert (tmp_path / "run" / name).is_file(), name
    assert (tmp_path / "run" / "trajectory_kitti.txt").read_text().count("\n") == 4  # a pose for every frame
    again = _run(venv_bin, "run", "--input", str(bag), "--out", str(tmp_path / "run"), "--size", "96x320")
    assert again.returncode == 2 and "--force" in again.stderr


def test_run_profiles_and_refusals(synth_dir, tmp_path, capsys):
    """The same command in this process (the console script is the one above)."""
    from sginit_ros.cli import main

    out, _ = synth_dir
    args = ["run", "--input", str(out), "--size", "96x320"]
    assert main([*args, "--out", str(tmp_path / "default")]) == 0  # finishes with the fast global BA
    written = (tmp_path / "default" / "config.yaml").read_text()
    assert "final_global_ba: true" in written and "global_ba_rounds: 1" in written
    assert main([*args, "--out", str(tmp_path / "window"), "--no-global-ba"]) == 0
    assert "final_global_ba: false" in (tmp_path / "window" / "config.yaml").read_text()
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "gba"), "--global-ba"]) == 0
    assert "final global BA" in capsys.readouterr().err
    assert "final_global_ba: true" in (tmp_path / "gba" / "config.yaml").read_text()
    assert main([*args, "--out", str(tmp_path / "fast"), "--global-ba", "fast"]) == 0
    written = (tmp_path / "fast" / "config.yaml").read_text()
    assert "global_ba_rounds: 1" in written and "global_ba_reuse_px: 0.5" in written
    with pytest.raises(SystemExit) as wrong:
        main([*args, "--out", str(tmp_path / "gba0"), "--global-ba", "quick"])
    assert wrong.value.code == 2 and "fast" in capsys.readouterr().err
    missing = tmp_path / "missing.pt"
    assert main(["run", "--input", str(out), "--out", str(tmp_path / "r2"), "--init", "sginit",
                 "--priors", str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and err.count("\n") == 1 and not (tmp_path / "r2").exists()  # (no folder left)
    # without --out: a new timestamped folder under --results-root, and latest pointing at it
    capsys.readouterr()
    assert main([*args, "--results-root", str(tmp_path / "results")]) == 0
    summary = json.loads(capsys.readouterr().out)
    folder = Path(summary["output"])
    assert folder.parent == tmp_path / "results" and folder.name.startswith("run-")
    assert (tmp_path / "results" / "latest").resolve() == folder.resolve()
    assert (folder / "trajectory_tum.txt").is_file()


@pytest.mark.slow
def test_demo_writes_its_outputs(venv_bin, tmp_path):
    out = subprocess.run([str(venv_bin / "sginit"), "demo", "--frames", "20", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stderr[-2000:]
    # a report for a person: the table, the figures, where the JSON is; progress and no warnings on stderr
    assert "| init | ATE (m) | ATE-dagger (m) |" in out.stdout and "| sginit |" in out.stdout
    assert "render: 20 frames ..." in out.stderr and "vo (default): done in" in out.stderr
    assert "Warning" not in out.stderr and "warn(" not in out.stderr, out.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert f"summary:  {tmp_path / 'summary.json'}" in out.stdout
    run = Path(summary["output"])
    assert summary["bag_round_trip"]["ok"]
    for name in ("preview.png", "ate_table.md", "trajectories.png", "depth.png", "vo_default/trajectory.png",
                 "vo_default/trajectory_tum.txt"):
        assert (run / name).is_file(), name
    assert "default" in summary["ate_table"]
    from rosbags.highlevel import AnyReader

    with AnyReader([run / "vo_default" / "results_bag"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        depth = next(reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                     if c.topic == "/sginit/keyframe_depth")
    assert counts["/sginit/odometry"] == counts["/ground_truth/odom"] == 20 and counts["/sginit/path"] == 1
    assert counts["/sginit/keyframe_depth"] == summary["vo"]["default"]["keyframes"]
    assert depth.encoding == "32FC1" and len(depth.data) == 4 * depth.width * depth.height
