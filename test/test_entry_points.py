"""The console scripts users run exist, print --help and fail clearly."""
import subprocess

import pytest


@pytest.mark.parametrize("script", ["sginit", "vo_node"])
def test_help(venv_bin, script):
    out = subprocess.run([str(venv_bin / script), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage" in out.stdout.lower()


@pytest.mark.parametrize("sub", ["synth", "to-bag", "run", "eval", "demo", "train", "eval-depth", "zero-shot-sim",
                                 "import-priors", "bench"])
def test_subcommand_help(venv_bin, sub):
    out = subprocess.run([str(venv_bin / "sginit"), sub, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert f"sginit {sub}" in out.stdout


def test_vo_node_help_lists_every_parameter(venv_bin):
    from sginit_ros.config import SginitConfig, flatten

    out = subprocess.run([str(venv_bin / "vo_node"), "--help"], capture_output=True, text=True, timeout=60)
    for name in flatten(SginitConfig()):
        assert name in out.stdout


def test_vo_node_rejects_unknown_parameter(venv_bin):
    out = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", "-p", "frontend.typo:=3"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "unknown parameter" in out.stderr and "frontend.typo" in out.stderr


def test_vo_node_rejects_ill_typed_parameter(venv_bin):
    out = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", "-p", "frontend.image_width:=wide"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "frontend.image_width" in out.stderr


def test_sginit_without_command_fails(venv_bin):
    out = subprocess.run([str(venv_bin / "sginit")], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "COMMAND" in out.stderr or "required" in out.stderr


def test_run_with_a_missing_checkpoint_fails_clearly(venv_bin, tmp_path, kitti_seq_a):
    missing = tmp_path / "nowhere.pt"
    out = subprocess.run([str(venv_bin / "sginit"), "run", "--input", str(kitti_seq_a), "--out", str(tmp_path / "o"),
                          "--init", "sginit", "--priors", str(missing)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and str(missing) in out.stderr and "Traceback" not in out.stderr
    assert out.stderr.count("\n") == 1 and not (tmp_path / "o").exists()


def test_vo_node_with_an_unreadable_priors_file_fails_clearly(venv_bin, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    out = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", "-p", "init.mode:=sginit", "-p",
                          f"init.priors_path:={bad}"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "bad.pt" in out.stderr and "Traceback" not in out.stderr
