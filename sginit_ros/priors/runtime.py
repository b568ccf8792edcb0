"""Where the priors' networks run at inference: torch, or ONNX Runtime on a CPU. The ONNX graphs
are exported from the loaded checkpoint's networks when Priors is built (no second weights
file to keep in sync), so the outputs are the checkpoint's up to float rounding.

Each runner takes float32 B x 3 x h x w inputs and returns torch tensors: DepthNet's
finest-scale sigmoid (B x 1 x h x w) and PoseNet's B x 6 pose vector."""
from __future__ import annotations

import io
import warnings

import numpy as np
import torch
from torch import nn

from sginit_ros.priors.state_file import PriorsError

RUNTIMES = ("torch", "onnxruntime")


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


class OnnxRuntimeRunner:
    """fp32 networks on ONNX Runtime's CPU kernels (faster than torch's on CPUs without native bf16)."""

    name = "onnxruntime"

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, size: tuple[int, int], threads: int = 0):
        try:
            import onnxruntime as ort
        except ImportError as exc:  # pragma: no cover - a pinned dependency
            raise PriorsError("init.priors_runtime onnxruntime needs the onnxruntime package") from exc
        x = torch.zeros(1, 3, *size)
        with torch.no_grad():
            graphs = (_onnx_bytes(_FinestSigmoid(depth_net).float().eval(), (x,), ["x"]),
                      _onnx_bytes(_PoseVector(pose_net).float().eval(), (x, x), ["a", "b"]))
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()  # (torch's: the engine's setting)
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # errors only: ORT's notes would reach stderr outside the logger
        self.depth, self.pose = (ort.InferenceSession(g, options, providers=["CPUExecutionProvider"]) for g in graphs)

    def depth_sigmoid(self, x: torch.Tensor) -> torch.Tensor:
        (out,) = self.depth.run(None, {"x": np.ascontiguousarray(x.float().cpu().numpy())})
        return torch.from_numpy(out)

    def pose_vector(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        (out,) = self.pose.run(None, {"a": np.ascontiguousarray(a.float().cpu().numpy()),
                                      "b": np.ascontiguousarray(b.float().cpu().numpy())})
        return torch.from_numpy(out)
