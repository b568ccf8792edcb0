"""ResNet-18 written out with torchvision's parameter names, so an ImageNet
state-dict file (torchvision's resnet18 layout) loads into it unchanged."""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from sginit_ros.priors.state_file import PriorsError, read_state_file

# Monodepth2 / SC-Depth normalisation of RGB in [0, 1]
IMAGE_MEAN = 0.45
IMAGE_STD = 0.225
ENCODER_CHANNELS = (64, 64, 128, 256, 512)


class BasicBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision.models.resnet18's module tree (conv1, bn1, layer1..4, fc)."""

    def __init__(self, in_channels: int = 3):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, 1000)  # unused by the priors; kept so ImageNet files load strictly
        self.fc.requires_grad_(False)  # (and frozen, so DDP does not wait for its gradients)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)


class ResnetEncoder(nn.Module):
    """Five feature maps (strides 2, 4, 8, 16, 32) of a normalised image stack.

    in_images > 1 stacks frames along channels (PoseNet); the ImageNet first
    layer is then repeated per frame and divided by the frame count.
    """

    def __init__(self, in_images: int = 1):
        super().__init__()
        self.in_images = in_images
        self.encoder = ResNet18(3 * in_images)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        e = self.encoder
        x = (x - IMAGE_MEAN) / IMAGE_STD
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        f4 = e.layer4(f3)
        return [f0, f1, f2, f3, f4]

    def load_imagenet(self, path: str | Path) -> None:
        """Load a torchvision resnet18 state-dict file (the user's own copy)."""
        state = read_state_file(path)
        if "conv1.weight" not in state:
            raise PriorsError(f"{path}: not a torchvision ResNet-18 state dict (no conv1.weight)")
        state = dict(state)
        w = state["conv1.weight"]
        if w.shape[1] != 3:
            raise PriorsError(f"{path}: conv1 takes {w.shape[1]} channels, expected an RGB ImageNet model")
        if self.in_images > 1:
            state["conv1.weight"] = torch.cat([w] * self.in_images, 1) / self.in_images
        try:
            self.encoder.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise PriorsError(f"{path}: does not fit ResNet-18: {str(exc).splitlines()[0]}") from exc
