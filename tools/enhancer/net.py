"""LitNet: a small U-Net with channel and spatial attention, shaped for speed on a CPU.

The paper enhances with a U-Net with attention on a GPU. Here a frame is first folded 4 × 4 into channels
(1280×720×3 → 48 × 320×180, no information lost), and the network works on the folded frame only: every
convolution runs on a sixteenth of the pixels or fewer (levels 1/4, 1/8 and 1/16 of the resolution), with
squeeze-and-excitation channel attention and a spatial attention map at the coarse levels. Its answer is a
gain per colour on the 1/16 grid (the brightening and the colour shift: smooth, so it cannot amplify
noise), interpolated and applied to the folded input, plus a residual for every folded value (the
denoising and the detail, at full resolution once unfolded). Skips are added, not concatenated, to keep
the decoder cheap: about 1.5 GMAC per 1280×720 frame. In the exported graph the fold is a 4 × 4, stride-4
convolution with fixed one-hot weights (onnxruntime's convolution is far faster than its 6-D transpose)
and the unfold a depth-to-space on the uint8 result.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

FOLD = 4
BLOCK = FOLD * 4  # H and W must be multiples of this: two halvings after the fold


def fold(x: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) → (N, 48, H/4, W/4), channel = colour × 16 + row × 4 + column (pixel unshuffle)."""
    return F.pixel_unshuffle(x, FOLD)


def unfold(folded: torch.Tensor) -> torch.Tensor:
    """The inverse of `fold` (pixel shuffle)."""
    return F.pixel_shuffle(folded, FOLD)


def fold_weights(scale: float = 1.0) -> torch.Tensor:
    """Weights of a stride-4 convolution that computes `fold(x) × scale`."""
    w = torch.zeros(3 * FOLD * FOLD, 3, FOLD, FOLD)
    for c in range(3):
        for i in range(FOLD):
            for j in range(FOLD):
                w[c * FOLD * FOLD + i * FOLD + j, c, i, j] = scale
    return w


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
    def __init__(self, c1: int = 24, c2: int = 48, c3: int = 64) -> None:
        super().__init__()
        cf = 3 * FOLD * FOLD
        self.inp = nn.Sequential(nn.Conv2d(cf, c1, 1), _act(), nn.Conv2d(c1, c1, 3, 1, 1), _act())
        self.enc2 = nn.Sequential(nn.Conv2d(c1, c2, 3, 2, 1), _act(), nn.Conv2d(c2, c2, 3, 1, 1), _act(),
                                  ChannelAttention(c2))
        self.enc3 = nn.Sequential(nn.Conv2d(c2, c3, 3, 2, 1), _act(), nn.Conv2d(c3, c3, 3, 1, 1), _act(),
                                  ChannelAttention(c3), SpatialAttention())
        self.gain = nn.Conv2d(c3, 3, 1)  # log gain per colour at 1/16
        self.up3 = nn.Conv2d(c3, c2, 1)
        self.dec2 = nn.Sequential(nn.Conv2d(c2, c2, 3, 1, 1), _act(), SpatialAttention())
        self.up2 = nn.Conv2d(c2, c1, 1)
        self.dec1 = nn.Sequential(nn.Conv2d(c1, c1, 3, 1, 1), _act())
        self.out = nn.Conv2d(c1, cf, 1)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        """Folded frames in 0..1 (N, 48, h, w) → folded enhanced frames in 0..1."""
        e1 = self.inp(f)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        d2 = self.dec2(e2 + F.interpolate(self.up3(e3), size=e2.shape[2:], mode="bilinear", align_corners=False))
        d1 = self.dec1(e1 + F.interpolate(self.up2(d2), size=e1.shape[2:], mode="bilinear", align_corners=False))
        gain = torch.exp(self.gain(e3).clamp(-3.0, 5.0))
        gain = F.interpolate(gain, size=f.shape[2:], mode="bilinear", align_corners=False)
        n, cf, h, w = f.shape
        lifted = (f.reshape(n, 3, cf // 3, h, w) * gain.reshape(n, 3, 1, h, w)).reshape(n, cf, h, w)
        return (lifted + self.out(d1)).clamp(0.0, 1.0)


class Uint8Frames(nn.Module):
    """The exported graph: (N, H, W, 3) uint8 BGR in and out (see fusion/enhance/runtime.py)."""

    def __init__(self, net: LitNet) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("fold", fold_weights(1.0 / 255.0))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        f = F.conv2d(frames.permute(0, 3, 1, 2).float(), self.fold, stride=FOLD)
        y = torch.round(self.net(f) * 255.0).to(torch.uint8)
        return unfold(y).permute(0, 2, 3, 1)
