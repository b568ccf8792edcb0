"""The `Priors` facade the engine uses: inverse depth, relative pose and a
chained trajectory from the trained networks, on CPU or CUDA."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sginit_ros.config import PRIORS_PRECISIONS
from sginit_ros.cpu_info import cpu_has_native_bf16
from sginit_ros.priors.checkpoint import PriorsCheckpoint, load_checkpoint
from sginit_ros.priors.depth_net import sigmoid_to_inv_depth
from sginit_ros.priors.pose_net import vector_to_transform
from sginit_ros.priors.runtime import RUNTIMES, OnnxRuntimeRunner, OpenVinoRunner, TorchRunner
from sginit_ros.priors.state_file import PriorsError


def resolve_device(name: str) -> torch.device:
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise PriorsError(f"device {name!r} requested but CUDA is not available in this torch build")
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> torch.dtype:
    """The networks' dtype. auto: bf16 on a CPU with native bf16 (at 96x320 on 2 cores DepthNet
    1.56x, PoseNet 1.65x as fast; bench/priors_speed.py), else fp32 (CUDA included)."""
    if name not in PRIORS_PRECISIONS:
        raise PriorsError(f"priors precision must be one of {', '.join(PRIORS_PRECISIONS)}, got {name!r}")
    if name == "auto":
        return torch.bfloat16 if device.type == "cpu" and cpu_has_native_bf16() else torch.float32
    return torch.bfloat16 if name == "bf16" else torch.float32  # (int8: fp32 networks, quantized on export)


def images_to_tensor(images) -> torch.Tensor:
    """uint8 H×W, H×W×3 or a list of them, or a float B×3×H×W tensor in [0, 1]."""
    if isinstance(images, torch.Tensor):
        return images
    if isinstance(images, np.ndarray):
        images = [images]
    out = []
    for im in images:
        im = np.asarray(im)
        if im.ndim == 2:
            im = np.repeat(im[..., None], 3, axis=2)
        im = np.ascontiguousarray(im)
        if not im.flags.writeable:  # (a decoded message's buffer: torch would warn about sharing it)
            im = im.copy()
        out.append(torch.from_numpy(im).permute(2, 0, 1).float() / 255.0)
    return torch.stack(out)


class Priors:
    """precision: the networks' arithmetic (config.PRIORS_PRECISIONS); inputs and inverse depths
    stay float32, and the pose vector becomes its matrix in float64. channels_last: the torch
    networks' memory layout (the same numbers). runtime: where they run (priors/runtime.py):
    torch, onnxruntime (CPU, fp32 or int8) or openvino (CPU, fp32 or bf16), the last two exported
    from this checkpoint's networks."""

    def __init__(self, checkpoint: PriorsCheckpoint, device: str = "cpu", precision: str = "fp32",
                 channels_last: bool = True, runtime: str = "torch"):
        self.device = resolve_device(device)
        self.dtype = resolve_precision(precision, self.device)
        self.int8 = precision == "int8"
        self.meta = checkpoint.meta
        if runtime not in RUNTIMES:
            raise PriorsError(f"priors runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
        if runtime == "onnxruntime" and (self.device.type != "cpu" or self.dtype != torch.float32):
            raise PriorsError("the onnxruntime priors runtime runs fp32 on the CPU; use torch for "
                              f"{self.device.type} / {self.dtype}")
        if runtime == "openvino" and self.device.type != "cpu":
            raise PriorsError(f"the openvino priors runtime runs on the CPU; use torch for {self.device.type}")
        if self.int8 and runtime != "onnxruntime":
            raise PriorsError(f"int8 priors run on the onnxruntime runtime, not {runtime}")
        # Copies (Module.to converts in place: the caller's checkpoint stays as it is), by default in
        # channels-last layout: oneDNN's convolutions run faster on it (bench/priors_speed.py)
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        # (fp32 for an export: the other runtimes take the precision themselves)
        net_dtype = self.dtype if runtime == "torch" else torch.float32
        self.depth_net, self.pose_net = (
            copy.deepcopy(net).to(self.device, net_dtype, memory_format=self.memory_format).eval()
            for net in (checkpoint.depth_net, checkpoint.pose_net))
        self.pose_format = self.pose_net.pose_format
        if runtime == "onnxruntime":
            self.runner = OnnxRuntimeRunner(self.depth_net, self.pose_net, self.size, int8=self.int8)
        elif runtime == "openvino":
            self.runner = OpenVinoRunner(self.depth_net, self.pose_net, self.size, bf16=self.dtype == torch.bfloat16)
        else:
            self.runner = TorchRunner(self.depth_net, self.pose_net, self.dtype, self.memory_format)
        if runtime != "torch":  # the runtime holds its own copy of the weights: these would only take ~100 MB
            self.depth_net = self.pose_net = None

    @classmethod
    def from_file(cls, path: str | Path, device: str = "cpu", precision: str = "fp32",
                  runtime: str = "torch") -> "Priors":
        return cls(load_checkpoint(path), device, precision, runtime=runtime)

    @property
    def runtime(self) -> str:
        return self.runner.name

    @property
    def size(self) -> tuple[int, int]:
        return self.meta.height, self.meta.width

    def prepare(self, images) -> torch.Tensor:
        """The networks' input (B×3×h×w at the checkpoint's size): pass it back in to
        reuse one frame's resizing across calls."""
        x = images_to_tensor(images).to(self.device, torch.float32)
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"images must be B×3×H×W, got {tuple(x.shape)}")
        if tuple(x.shape[-2:]) != self.size:
            x = F.interpolate(x, size=self.size, mode="bilinear", align_corners=False, antialias=True)
        return x

    @torch.inference_mode()
    def inv_depth(self, images, size: tuple[int, int] | None = None) -> torch.Tensor:
        """B×1×H×W inverse depth (at the input size unless `size` is given), prior's scale."""
        x_in = images_to_tensor(images)
        out_size = tuple(size) if size else tuple(x_in.shape[-2:])
        sig = self.runner.depth_sigmoid(self.prepare(x_in))
        inv = sigmoid_to_inv_depth(sig, self.meta.min_depth, self.meta.max_depth)
        if tuple(inv.shape[-2:]) != out_size:
            # resampling depth (not inverse depth) keeps far structure from being smeared
            inv = 1.0 / F.interpolate(1.0 / inv, size=out_size, mode="bilinear", align_corners=False)
        return inv

    @torch.inference_mode()
    def relative_pose(self, img_a, img_b) -> torch.Tensor:
        """B×4×4 T_a_b: the pose of frame b in frame a's camera coordinates."""
        vec = self.runner.pose_vector(self.prepare(img_a), self.prepare(img_b))
        T_b_a = vector_to_transform(vec.double(), self.pose_format)
        return torch.linalg.inv(T_b_a)

    def chain(self, images) -> np.ndarray:
        """N×4×4 T_world_cam with frame 0 as the world (paper Eq. 6, b = 0)."""
        x = images_to_tensor(images)
        poses = [np.eye(4)]
        if len(x) > 1:
            rel = self.relative_pose(x[:-1], x[1:]).cpu().numpy()
            for T in rel:
                poses.append(poses[-1] @ T)
        return np.stack(poses)
