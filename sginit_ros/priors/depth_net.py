"""DepthNet: ResNet-18 encoder and a U-Net decoder with sigmoid disparity heads
at four scales. The decoder's module list has Monodepth2's key layout
(decoder.0-9 up-convolutions, decoder.10-13 disparity heads)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sginit_ros.priors.resnet import ENCODER_CHANNELS, ResnetEncoder

DECODER_CHANNELS = (16, 32, 64, 128, 256)
SCALES = (0, 1, 2, 3)


class Conv3x3(nn.Module):
    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_ch, out_ch, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.conv = Conv3x3(in_ch, out_ch)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    def __init__(self, upsample: str = "nearest"):
        super().__init__()
        self.upsample_mode = upsample
        blocks = []
        for i in range(4, -1, -1):
            c_in = ENCODER_CHANNELS[-1] if i == 4 else DECODER_CHANNELS[i + 1]
            blocks.append(ConvBlock(c_in, DECODER_CHANNELS[i]))
            c_in = DECODER_CHANNELS[i] + (ENCODER_CHANNELS[i - 1] if i > 0 else 0)
            blocks.append(ConvBlock(c_in, DECODER_CHANNELS[i]))
        heads = [Conv3x3(DECODER_CHANNELS[s], 1) for s in SCALES]
        self.decoder = nn.ModuleList(blocks + heads)

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """Sigmoid disparities, finest first: scale s has 1/2^s of the input size."""
        out = {}
        x = features[-1]
        for n, i in enumerate(range(4, -1, -1)):
            x = self.decoder[2 * n](x)
            kw = {} if self.upsample_mode == "nearest" else {"align_corners": False}
            x = [F.interpolate(x, scale_factor=2, mode=self.upsample_mode, **kw)]
            if i > 0:
                x.append(features[i - 1])
            x = self.decoder[2 * n + 1](torch.cat(x, 1))
            if i in SCALES:
                out[i] = torch.sigmoid(self.decoder[10 + i](x))
        return [out[s] for s in SCALES]


class DepthNet(nn.Module):
    def __init__(self, upsample: str = "nearest"):
        super().__init__()
        self.encoder = ResnetEncoder(1)
        self.decoder = DepthDecoder(upsample)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images B×3×H×W in [0, 1] (H, W multiples of 32) -> sigmoid disparities."""
        return self.decoder(self.encoder(images))


def sigmoid_to_inv_depth(sigmoid: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Monodepth2's mapping: inverse depth spans [1/max_depth, 1/min_depth]."""
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return lo + (hi - lo) * sigmoid
