"""int8 priors on ONNX Runtime: quantized graphs, near the fp32 outputs, cached, clear errors."""
import numpy as np
import onnx
import pytest

from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.eval.pose_metrics import relative_pose_errors
from sginit_ros.priors.api import Priors
from sginit_ros.priors.checkpoint import load_checkpoint
from sginit_ros.priors import int8
from sginit_ros.priors.int8 import KEEP_FLOAT, recipe_key
from sginit_ros.priors.runtime import _graphs, cache_dir
from sginit_ros.priors.shipped import DEFAULT_PRIORS
from sginit_ros.priors.state_file import PriorsError


@pytest.fixture(scope="module")
def shipped():
    return load_checkpoint(DEFAULT_PRIORS)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def quantized(shipped, cache):
    """fp32 and int8 priors of the shipped checkpoint, exported into this module's cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("SGINIT_CACHE_DIR", str(cache))
    try:
        yield (Priors(shipped, precision="fp32", runtime="onnxruntime"),
               Priors(shipped, precision="int8", runtime="onnxruntime"))
    finally:
        mp.undo()


def test_int8_graphs_are_quantized_but_for_the_input_and_output_layers(shipped, quantized, cache, monkeypatch):
    """Cached beside the fp32 export (a second load reads them); every convolution int8 but the
    first (real images reach a wider input range than the rendered calibration frames) and the last."""
    monkeypatch.setenv("SGINIT_CACHE_DIR", str(cache))
    entries = sorted((p.name for p in (cache_dir() / "onnx").glob("*.npz")), key=len)
    assert len(entries) == 2 and entries[1] == entries[0].replace(".npz", f"-int8-{recipe_key()}.npz")
    stamp = (cache_dir() / "onnx" / entries[1]).stat().st_mtime_ns
    size = (shipped.meta.height, shipped.meta.width)
    for graph in _graphs(shipped.depth_net, shipped.pose_net, size, int8=True):
        nodes = onnx.load_from_string(graph).graph.node
        ops = [n.op_type for n in nodes]
        assert ops.count("QLinearConv") >= 15  # (ResNet-18's convolutions)
        kept = [n for n in nodes if n.op_type == "Conv"]
        assert kept and all(any(k in n.name for k in KEEP_FLOAT) for n in kept)
        assert any("encoder/conv1/" in n.name for n in kept)
    assert (cache_dir() / "onnx" / entries[1]).stat().st_mtime_ns == stamp  # (read, not made again)


def test_int8_priors_stay_near_fp32_on_frames_they_were_not_calibrated_on(quantized):
    """Rendered frames of a drive the calibration did not use: inverse depth within 2% at the
    median (measured 0.7%; on kitti_seq_a and malaga07 0.8%), PoseNet's rotation within 0.1 deg and
    its translation's direction within 3 deg of fp32's (measured 0.015 deg, 1 deg)."""
    p32, p8 = quantized
    assert (p8.runtime, p8.int8) == ("onnxruntime", True)
    source = SyntheticSource("urban", 4, seed=7, size=p8.size)
    frames = [source[i].image for i in range(len(source))]
    a, b = p32.inv_depth(frames), p8.inv_depth(frames)
    rel = ((a - b).abs() / a).numpy()
    assert 0 < np.median(rel) < 0.02 and np.percentile(rel, 95) < 0.08
    Ta, Tb = p32.relative_pose(frames[:-1], frames[1:]), p8.relative_pose(frames[:-1], frames[1:])
    errors = [relative_pose_errors(ta, tb) for ta, tb in zip(Ta.numpy(), Tb.numpy())]
    assert None not in errors  # (the drive moves between frames)
    assert max(e["rot_err_deg"] for e in errors) < 0.1 and max(e["dir_err_deg"] for e in errors) < 3.0


def test_the_int8_cache_key_follows_the_recipe(monkeypatch):
    """int8 graphs made with other layers in fp32 (or another calibration, another quantizer) are
    another cache entry, not a stale copy."""
    key = recipe_key()
    assert recipe_key() == key
    monkeypatch.setattr(int8, "KEEP_FLOAT", KEEP_FLOAT[1:])
    assert recipe_key() != key
    monkeypatch.setattr(int8, "KEEP_FLOAT", KEEP_FLOAT)
    monkeypatch.setattr(int8, "CALIBRATION_FRAMES", int8.CALIBRATION_FRAMES + 1)
    assert recipe_key() != key


def test_int8_runs_on_onnx_runtime_only(shipped):
    for runtime in ("torch", "openvino"):
        with pytest.raises(PriorsError, match="int8 priors run on the onnxruntime runtime"):
            Priors(shipped, precision="int8", runtime=runtime)
