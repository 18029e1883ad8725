"""LitNet: a small U-Net with channel and spatial attention that steers fixed full-resolution filters.

The paper enhances with a U-Net with attention on a GPU; on two CPU cores every full-resolution convolution
is too dear, so here the network never convolves at full resolution. Its coarse part starts with an 8 × 8,
stride-8 convolution (a 1 × 1 convolution of the frame folded into 8 × 8 blocks) and works at 1/8, 1/16 and
1/32 of the resolution, with squeeze-and-excitation channel attention and spatial attention maps. Its
answer, at 1/8, is per pixel block:
- a gain per colour (the brightening and the colour shift; smooth, so it cannot amplify noise by itself),
- weights over three versions of the frame: as it is, and its 4 × 4 and 8 × 8 block means interpolated
  (the denoising: flat areas take the smooth versions, edges keep the frame).
A fine branch at 1/4 (the frame's 4 × 4 blocks, a 4 × 4 stride-4 convolution, with the coarse features
added) gives a residual for every pixel of its block: the edges and detail 8 × 8 blocks blur (a perfect
1/8 image scores 0.64 SSIM against the LIGHT frame, a perfect 1/4 one 0.77).
Gains and weights are combined at 1/8 and interpolated once (a softmax or a slice at full resolution costs
more in onnxruntime than the whole network); the only full-resolution work is three interpolations and
a few multiply-adds, which the exported graph leaves to `fusion.enhance.compose` (numba: in
onnxruntime they took 60 % of the frame's time). About 0.7 GMAC per 1280×720 frame.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn import functional as F

FOLD = 8  # H and W must be multiples of this (the halvings after it round up and the decoder interpolates
# to its skips' sizes, so 1280×720 needs no padding)
SCALES = 3  # the frame, its box blur, its block means
FINE = 4  # the fine branch's block: it works at 1/4 and answers for every pixel of its 4 × 4 blocks


class ChannelAttention(nn.Module):
    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        self.fc = nn.Sequential(nn.Conv2d(channels, channels // reduction, 1), nn.ReLU(inplace=True),
                                nn.Conv2d(channels // reduction, channels, 1), nn.Sigmoid())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.fc(x.mean((2, 3), keepdim=True))


class SpatialAttention(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, 5, padding=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.conv(pooled))


def _act() -> nn.Module:
    return nn.LeakyReLU(0.1, inplace=True)


class LitNet(nn.Module):
    def __init__(self, fold: int = FOLD, c1: int = 24, c2: int = 32, c3: int = 48, cf: int = 16) -> None:
        super().__init__()
        self.fold = fold
        self.inp = nn.Sequential(nn.Conv2d(3, c1, fold, fold), _act(), nn.Conv2d(c1, c1, 3, 1, 1), _act())
        self.enc2 = nn.Sequential(nn.Conv2d(c1, c2, 3, 2, 1), _act(), nn.Conv2d(c2, c2, 3, 1, 1), _act(),
                                  ChannelAttention(c2))
        self.enc3 = nn.Sequential(nn.Conv2d(c2, c3, 3, 2, 1), _act(), nn.Conv2d(c3, c3, 3, 1, 1), _act(),
                                  ChannelAttention(c3), SpatialAttention())
        self.up3 = nn.Conv2d(c3, c2, 1)
        self.dec2 = nn.Sequential(nn.Conv2d(c2, c2, 3, 1, 1), _act(), SpatialAttention())
        self.up2 = nn.Conv2d(c2, c1, 1)
        self.dec1 = nn.Sequential(nn.Conv2d(c1, c1, 3, 1, 1), _act())
        self.steer = nn.Conv2d(c1, 3 + SCALES, 1)  # log gain per colour, scale logits
        # the fine branch at 1/4: the frame's 4 × 4 blocks with the coarse features, a residual per pixel
        self.fine_in = nn.Sequential(nn.Conv2d(3, cf, FINE, FINE), _act(), nn.Conv2d(cf, cf, 3, 1, 1), _act())
        self.fine_up = nn.Conv2d(c1, cf, 1)
        self.fine_dec = nn.Sequential(nn.Conv2d(cf, cf, 3, 1, 1), _act())
        self.residual = nn.Conv2d(cf, 3 * FINE * FINE, 1)
        with torch.no_grad():  # start as "brighten a little, keep the frame"
            self.residual.weight.mul_(0.1)
            self.steer.bias.zero_()
            self.steer.bias[:3] = 1.0

    def forward(self, x: torch.Tensor, top: float = 1.0) -> torch.Tensor:
        """Frames in 0..1 (N, 3, H, W), H and W multiples of `fold` → enhanced frames in 0..1."""
        return compose(x, *self.maps(x), top=top)

    def maps(self, x: torch.Tensor, offset: float = 0.0) -> tuple[torch.Tensor, ...]:
        """The network's answer before the full-resolution steps (what the exported graph returns):
        the gain on the frame at 1/8, the smooth terms at 1/4 and 1/8, and the fine branch's residual per
        4 × 4 block."""
        e1 = self.inp(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        d2 = self.dec2(e2 + F.interpolate(self.up3(e3), size=e2.shape[2:], mode="bilinear", align_corners=False))
        d1 = self.dec1(e1 + F.interpolate(self.up2(d2), size=e1.shape[2:], mode="bilinear", align_corners=False))
        steer = self.steer(d1)  # everything per block is decided at 1/8, then interpolated once
        gain = torch.exp(steer[:, :3].clamp(-3.0, 5.0))
        weights = torch.softmax(steer[:, 3:], 1)
        half = F.avg_pool2d(x, self.fold // 2)  # block means at 1/4 and 1/8: the smooth versions
        means = F.avg_pool2d(half, 2)
        quarter = _twice(gain * weights[:, 1:2]) * half
        fine = self.fine_in(x)
        fine = self.fine_dec(fine + _twice(self.fine_up(d1)))
        return gain * weights[:, 0:1], quarter, gain * weights[:, 2:3] * means + offset, self.residual(fine)


def _up(t: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(t, size=size, mode="bilinear", align_corners=False)


def _twice(t: torch.Tensor) -> torch.Tensor:
    """`_up` from 1/8 to 1/4 (always exactly twice the size: H and W are multiples of the fold), by a
    constant factor, which onnxruntime runs in its blocked channel layout (a size read from a tensor
    made it leave that layout for the Resize and come back after it)."""
    return F.interpolate(t, scale_factor=2.0, mode="bilinear", align_corners=False)


def compose(x: torch.Tensor, frame_gain: torch.Tensor, quarter: torch.Tensor, eighth: torch.Tensor,
            residual: torch.Tensor, top: float = 1.0) -> torch.Tensor:
    """The full-resolution steps (`fusion.enhance.compose` does the same at run time, outside the graph:
    onnxruntime's Resize and DepthToSpace cost 60 % of the whole model there)."""
    size = x.shape[2:]
    out = _up(frame_gain, size) * x + _up(quarter, size) + _up(eighth, size)
    return (out + F.pixel_shuffle(residual, size[0] // residual.shape[2])).clamp(0.0, top)


class Uint8Frames(nn.Module):
    """The exported graph: (N, H, W, 3) uint8 BGR frames in, `LitNet.maps` out, on 0..255 (the first
    layer's weights divided by 255, the residual's multiplied), with a half added to the smooth term so
    that truncating to uint8 rounds. `fusion.enhance.compose` makes the frame of them."""

    OUTPUTS = ("frame_gain", "quarter", "eighth", "residual")

    def __init__(self, net: LitNet) -> None:
        super().__init__()
        self.net = copy.deepcopy(net)
        with torch.no_grad():
            self.net.inp[0].weight.div_(255.0)
            self.net.fine_in[0].weight.div_(255.0)
            self.net.residual.weight.mul_(255.0)
            self.net.residual.bias.mul_(255.0)

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net.maps(frames.permute(0, 3, 1, 2).float(), offset=0.5)

    def litnet(self) -> LitNet:
        """The network these weights came from (undoing the scaling above)."""
        net = copy.deepcopy(self.net)
        with torch.no_grad():
            net.inp[0].weight.mul_(255.0)
            net.fine_in[0].weight.mul_(255.0)
            net.residual.weight.div_(255.0)
            net.residual.bias.div_(255.0)
        return net
