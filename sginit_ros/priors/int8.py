"""int8 copies of the priors' fp32 ONNX graphs, for ONNX Runtime on CPUs without native bf16.

Static quantization (ONNX Runtime's tools: per-channel int8 weights, uint8 activations with
ranges calibrated on rendered frames of our own synthetic world, so nothing is downloaded).
The input convolution and the output convolutions stay fp32: the input's range on real images
is wider than on rendered ones (quantized, kitti_seq_a's inverse depth was 6% off at the median,
31% at the 95th percentile; kept fp32, 1% and 3%), and the outputs are the numbers the engine
uses. Deterministic: the same checkpoint gives the same graphs."""
from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path

import numpy as np

from sginit_ros.priors.state_file import PriorsError

# (preset, seed) of the rendered calibration drives: seeds no benchmark or training run uses
CALIBRATION_DRIVES = (("urban", 500), ("turns", 500), ("fast", 500))
CALIBRATION_FRAMES = 8  # per drive
# nodes left in fp32, by name: ResNet's first convolution (both networks), PoseNet's and DepthNet's last
KEEP_FLOAT = ("encoder/conv1/", "decoder/net.3/", "decoder.10/")


def recipe_key() -> str:
    """A key of what the int8 graphs depend on beyond the fp32 ones (the calibration, the layers kept
    in fp32, the quantizer's settings and version): a cached copy made another way is not reused."""
    import onnxruntime

    recipe = (f"onnxruntime {onnxruntime.__version__}; QOperator u8 activations, s8 per-channel weights, "
              f"reduce_range; {CALIBRATION_DRIVES} x {CALIBRATION_FRAMES}; fp32 {KEEP_FLOAT}")
    return hashlib.sha256(recipe.encode()).hexdigest()[:12]


def calibration_frames(size: tuple[int, int]) -> list[np.ndarray]:
    """Per drive, float32 1 x 3 x h x w frames in [0, 1] at the networks' size, in drive order."""
    from sginit_ros.data.synthetic import SyntheticSource

    drives = []
    for preset, seed in CALIBRATION_DRIVES:
        source = SyntheticSource(preset, CALIBRATION_FRAMES, seed, size=tuple(size), render_threads=1)
        drives.append([np.ascontiguousarray(source.rendered(i).image.transpose(2, 0, 1)[None], np.float32) / 255.0
                       for i in range(len(source))])
    return drives


class _Feeds:
    """ONNX Runtime's calibration reader over a list of input dicts."""

    def __init__(self, feeds: list[dict]):
        self._it = iter(feeds)

    def get_next(self):
        return next(self._it, None)


def _quantize(graph: bytes, feeds: list[dict], workdir: Path, name: str) -> bytes:
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    raw, pre, out = (workdir / f"{name}{tag}.onnx" for tag in ("", "_pre", "_int8"))
    raw.write_bytes(graph)
    quant_pre_process(str(raw), str(pre), skip_symbolic_shape=True)
    keep = [n.name for n in onnx.load(str(pre)).graph.node if any(k in n.name for k in KEEP_FLOAT)]
    # reduce_range: 7-bit weights, as ONNX Runtime advises for CPUs without VNNI (no saturation)
    quantize_static(str(pre), str(out), _Feeds(feeds), quant_format=QuantFormat.QOperator,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True,
                    reduce_range=True, nodes_to_exclude=keep)
    return out.read_bytes()


def int8_graphs(depth_graph: bytes, pose_graph: bytes, size: tuple[int, int]) -> tuple[bytes, bytes]:
    """The two fp32 graphs (inputs x; a, b) quantized; about 10 s on 2 cores (cached by the caller)."""
    try:
        drives = calibration_frames(size)
        with tempfile.TemporaryDirectory(prefix="sginit-int8-") as tmp:
            depth = _quantize(depth_graph, [{"x": f} for d in drives for f in d], Path(tmp), "depth")
            pose = _quantize(pose_graph, [{"a": a, "b": b} for d in drives for a, b in zip(d[:-1], d[1:])],
                             Path(tmp), "pose")
    except (ImportError, RuntimeError, ValueError) as exc:
        raise PriorsError(f"could not quantize the priors to int8: {exc}") from exc
    return depth, pose
