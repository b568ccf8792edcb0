"""Where the priors' networks run at inference: torch, ONNX Runtime (CPU, fp32 or int8) or OpenVINO
(CPU, fp32 or bf16). The ONNX graphs are exported from the loaded checkpoint's networks when Priors is
built (no second weights file to keep in sync), so the outputs are the checkpoint's up to float
rounding (bf16's rounding included).

Each runner takes float32 B x 3 x h x w inputs and returns torch tensors: DepthNet's
finest-scale sigmoid (B x 1 x h x w) and PoseNet's B x 6 pose vector."""
from __future__ import annotations

import hashlib
import io
import os
import tempfile
import threading
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sginit_ros.priors.checkpoint import is_prior_weight
from sginit_ros.priors.state_file import PriorsError

RUNTIMES = ("torch", "onnxruntime", "openvino")
CACHED_GRAPHS = 6  # exported graph pairs kept in cache_dir() (fp32 and int8 of a checkpoint: two)


class _FinestSigmoid(nn.Module):
    def __init__(self, depth_net: nn.Module):
        super().__init__()
        self.depth_net = depth_net

    def forward(self, x):
        return self.depth_net(x)[0]


class _PoseVector(nn.Module):
    def __init__(self, pose_net: nn.Module):
        super().__init__()
        self.pose_net = pose_net

    def forward(self, a, b):
        return self.pose_net.vector(a, b)


class TorchRunner:
    """The networks as they are (any device, fp32 or bf16, channels-last or plain layout)."""

    name = "torch"

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, dtype: torch.dtype, memory_format):
        self.depth_net, self.pose_net = depth_net, pose_net
        self.dtype, self.memory_format = dtype, memory_format

    def _in(self, x: torch.Tensor) -> torch.Tensor:
        return x.to(self.dtype, memory_format=self.memory_format)

    def depth_sigmoid(self, x: torch.Tensor) -> torch.Tensor:
        return self.depth_net(self._in(x))[0].float()

    def pose_vector(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.pose_net.vector(self._in(a), self._in(b))


def _onnx_bytes(module: nn.Module, inputs: tuple, names: list[str]) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (the exporter's notes on its own future)
        torch.onnx.export(module, inputs, buf, input_names=names, output_names=["out"], opset_version=17,
                          dynamic_axes={**{n: {0: "batch"} for n in names}, "out": {0: "batch"}}, dynamo=False)
    return buf.getvalue()


def cache_dir() -> Path:
    """Where exported graphs are kept: $SGINIT_CACHE_DIR, else $XDG_CACHE_HOME/sginit_ros (~/.cache)."""
    if os.environ.get("SGINIT_CACHE_DIR"):
        return Path(os.environ["SGINIT_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sginit_ros"


def _fingerprint(nets, size) -> str:
    """A key for the graphs of these networks at this size: every module's type and plain settings
    (a pose gain, an upsampling mode), every weight and buffer the priors use, the exporter's version."""
    h = hashlib.sha256(f"onnx opset 17, torch {torch.__version__}, size {tuple(size)}".encode())
    for net in nets:
        for name, module in net.named_modules():
            plain = sorted((k, v) for k, v in vars(module).items()
                           if isinstance(v, (bool, int, float, str, type(None))) and k != "training")
            h.update(f"{name}:{type(module).__qualname__}:{plain}".encode())
        for name, tensor in net.state_dict().items():
            if not is_prior_weight(name):
                continue  # (the unused classifier is drawn afresh by every process)
            h.update(name.encode())
            h.update(tensor.detach().float().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:32]


def _graphs(depth_net: nn.Module, pose_net: nn.Module, size: tuple[int, int],
            int8: bool = False) -> tuple[bytes, bytes]:
    """The two networks as ONNX graphs (inputs x; a, b; output out; any batch size), fp32 or
    quantized to int8 (priors/int8.py). The export (about 2 s on 2 cores; int8 about 10 s more) is
    kept in cache_dir() under a key of the networks' settings and weights, so a second load of the
    same checkpoint reads it (an unwritable cache only costs the export)."""
    key = _fingerprint((depth_net, pose_net), size)
    if int8:
        from sginit_ros.priors.int8 import int8_graphs, recipe_key

        key += f"-int8-{recipe_key()}"
    path = cache_dir() / "onnx" / f"{key}.npz"
    try:
        with np.load(path) as cached:
            return cached["depth"].tobytes(), cached["pose"].tobytes()
    except (OSError, KeyError, ValueError):
        pass
    if int8:
        graphs = int8_graphs(*_graphs(depth_net, pose_net, size), size)
    else:
        x = torch.zeros(1, 3, *size)
        with torch.no_grad():
            graphs = (_onnx_bytes(_FinestSigmoid(depth_net).float().eval(), (x,), ["x"]),
                      _onnx_bytes(_PoseVector(pose_net).float().eval(), (x, x), ["a", "b"]))
    try:  # (written whole and renamed: a reader never sees half a file)
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as f:
            np.savez(f, depth=np.frombuffer(graphs[0], np.uint8), pose=np.frombuffer(graphs[1], np.uint8))
        os.replace(f.name, path)
        for old in sorted(path.parent.glob("*.npz"), key=lambda p: p.stat().st_mtime)[:-CACHED_GRAPHS]:
            old.unlink(missing_ok=True)  # (about 100 MB each: only the newest few are kept)
    except OSError:
        pass
    return graphs


def _numpy_in(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.float().cpu().numpy())


def _ort_session(ort, graph: bytes, options):
    """An ONNX Runtime CPU session of a graph, read from a file: onnxruntime's Python session keeps
    the bytes it was built from for as long as it lives (the fp32 pair's 107 MB beside its own copy
    of the weights); the file goes once the session has read it. No writable temporary folder: from
    the bytes."""
    try:
        with tempfile.TemporaryDirectory(prefix="sginit_onnx_") as folder:
            path = Path(folder) / "graph.onnx"
            path.write_bytes(graph)
            return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except OSError:
        return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])


class OnnxRuntimeRunner:
    """fp32 or int8 networks on ONNX Runtime's CPU kernels (faster than torch's on CPUs without
    native bf16)."""

    name = "onnxruntime"

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, size: tuple[int, int], threads: int = 0,
                 int8: bool = False):
        try:
            import onnxruntime as ort
        except ImportError as exc:  # pragma: no cover - a pinned dependency
            raise PriorsError("init.priors_runtime onnxruntime needs the onnxruntime package") from exc
        graphs = _graphs(depth_net, pose_net, size, int8)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()  # (torch's: the engine's setting)
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # errors only: ORT's notes would reach stderr outside the logger
        # ORT's idle workers spin by default: between calls they would hold the core that the
        # update operator's DIS threads and the BA need (on 2 cores, 2 threads ran no faster than 1)
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.depth, self.pose = (_ort_session(ort, g, options) for g in graphs)

    def depth_sigmoid(self, x: torch.Tensor) -> torch.Tensor:
        (out,) = self.depth.run(None, {"x": _numpy_in(x)})
        return torch.from_numpy(out)

    def pose_vector(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        (out,) = self.pose.run(None, {"a": _numpy_in(a), "b": _numpy_in(b)})
        return torch.from_numpy(out)


class OpenVinoRunner:
    """The networks on OpenVINO's CPU plugin, in fp32 or bf16 (its inference precision; bf16 is
    native on CPUs with AVX512-BF16 or AMX, where it is the fastest runtime: bench/priors_speed.py)."""

    name = "openvino"

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, size: tuple[int, int], bf16: bool = False,
                 threads: int = 0):
        # importing openvino starts a thread that sends usage statistics to Intel: a robot's VO
        # does not phone home (a user's own OPENVINO_TELEMETRY_OPTOUT wins)
        os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")
        try:
            import openvino as ov
        except ImportError as exc:  # pragma: no cover - a pinned dependency
            raise PriorsError("init.priors_runtime openvino needs the openvino package") from exc
        core = ov.Core()
        core.set_property("CPU", {"INFERENCE_NUM_THREADS": threads or torch.get_num_threads(),
                                  "INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32"})
        self.depth, self.pose = (core.compile_model(core.read_model(g, b""), "CPU")
                                 for g in _graphs(depth_net, pose_net, size))
        # a compiled model's call reuses one infer request: vo_node's tracking and mapping threads take turns
        self._locks = {"depth": threading.Lock(), "pose": threading.Lock()}

    def depth_sigmoid(self, x: torch.Tensor) -> torch.Tensor:
        with self._locks["depth"]:
            out = self.depth([_numpy_in(x)])[0]
        return torch.from_numpy(np.array(out))

    def pose_vector(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        with self._locks["pose"]:
            out = self.pose([_numpy_in(a), _numpy_in(b)])[0]
        return torch.from_numpy(np.array(out))
