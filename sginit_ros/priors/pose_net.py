"""PoseNet: ResNet-18 on two stacked frames and a small convolutional head
(Monodepth2's key layout net.0-3) giving a 6-vector per pair.

Convention (Monodepth2's and SC-Depth's): net(a, b) is T_b_a, the transform
that maps points in frame a's camera coordinates into frame b's."""
from __future__ import annotations

import torch
from torch import nn

from sginit_ros.geometry.lie import so3_exp
from sginit_ros.priors.resnet import ENCODER_CHANNELS, ResnetEncoder

POSE_FORMATS = ("axisangle_translation", "translation_euler")
# Monodepth2 and SC-Depth scale the whole 6-vector by 0.01; their released weights need it.
RELEASED_OUTPUT_SCALE = 0.01


class PoseDecoder(nn.Module):
    def __init__(self, outputs: int = 6):
        super().__init__()
        self.net = nn.ModuleList([
            nn.Conv2d(ENCODER_CHANNELS[-1], 256, 1),
            nn.Conv2d(256, 256, 3, 1, 1),
            nn.Conv2d(256, 256, 3, 1, 1),
            nn.Conv2d(256, outputs, 1),
        ])
        self.relu = nn.ReLU()

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        x = f
        for k, conv in enumerate(self.net):
            x = conv(x)
            if k < 3:
                x = self.relu(x)
        # small initial rotations keep the first training steps stable
        return 0.01 * x.mean((2, 3))[:, :6]


def euler_xyz_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """SC-Depth's rotation: R = Rx(x) Ry(y) Rz(z)."""
    def axis(theta, k):
        phi = torch.zeros(theta.shape + (3,), dtype=theta.dtype, device=theta.device)
        phi[..., k] = theta
        return so3_exp(phi)

    return axis(angles[..., 0], 0) @ axis(angles[..., 1], 1) @ axis(angles[..., 2], 2)


def vector_to_transform(vec: torch.Tensor, pose_format: str = "axisangle_translation") -> torch.Tensor:
    """B×6 network output -> B×4×4 transform."""
    if pose_format == "axisangle_translation":
        R, t = so3_exp(vec[:, :3]), vec[:, 3:]
    elif pose_format == "translation_euler":
        R, t = euler_xyz_to_matrix(vec[:, 3:]), vec[:, :3]
    else:
        raise ValueError(f"unknown pose format {pose_format!r}")
    T = torch.zeros(vec.shape[0], 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T


class PoseNet(nn.Module):
    """translation_scale and rotation_scale scale the two parts of the head's output.
    The released networks use 0.01 for both; trained from
    scratch on a short budget that keeps the translation ~100x below a metric
    step for thousands of steps, so the depth collapses onto its lower bound to
    compensate. `sginit train` therefore uses 1.0 (see TrainConfig)."""

    def __init__(self, pose_format: str = "axisangle_translation",
                 translation_scale: float = RELEASED_OUTPUT_SCALE,
                 rotation_scale: float = RELEASED_OUTPUT_SCALE):
        super().__init__()
        if pose_format not in POSE_FORMATS:
            raise ValueError(f"unknown pose format {pose_format!r}")
        self.pose_format = pose_format
        self.translation_gain = translation_scale / RELEASED_OUTPUT_SCALE
        self.rotation_gain = rotation_scale / RELEASED_OUTPUT_SCALE
        self.encoder = ResnetEncoder(2)
        self.decoder = PoseDecoder()

    def forward(self, img_a: torch.Tensor, img_b: torch.Tensor) -> torch.Tensor:
        """B×4×4 T_b_a from two B×3×H×W images in [0, 1]."""
        return vector_to_transform(self.vector(img_a, img_b), self.pose_format)

    def vector(self, img_a: torch.Tensor, img_b: torch.Tensor) -> torch.Tensor:
        """The B×6 pose vector of T_b_a (in pose_format), before it becomes a matrix."""
        vec = self.decoder(self.encoder(torch.cat([img_a, img_b], 1))[-1])
        if self.translation_gain != 1.0 or self.rotation_gain != 1.0:
            t, r = (slice(3, 6), slice(0, 3)) if self.pose_format == "axisangle_translation" else (slice(0, 3), slice(3, 6))
            gain = torch.ones(6, dtype=vec.dtype, device=vec.device)
            gain[t], gain[r] = self.translation_gain, self.rotation_gain
            vec = vec * gain
        return vec
