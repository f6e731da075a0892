"""Building blocks shared by the projection networks (CENet, FiDNet).

Layer definitions follow CENet's `modules/network/ResNet.py` as described in docs/reference.md §1.4:
`BasicConv2d` = Conv2d (no bias) -> BatchNorm -> activation; `BasicBlock` = the ResNet-34 residual
block with the activation after the add. The activation is chosen by name; CENet's trained model
replaces every LeakyReLU by Hardswish (docs/reference.md §1.4), so "hardswish" is what CENet uses.

`scale_channels` implements the `width` option of the CPU presets: every channel count is scaled by
the same factor, so the topology (and so the ONNX graph) stays the one of the reference.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "hardswish": nn.Hardswish,
    "leakyrelu": lambda: nn.LeakyReLU(0.01),  # nn.LeakyReLU's default slope, as CENet's BasicConv2d
    "relu": nn.ReLU,
    "silu": nn.SiLU,
}


def make_activation(name: str) -> nn.Module:
    """A fresh activation module by name (one of ACTIVATIONS)."""
    key = name.lower()
    if key not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; known: {', '.join(ACTIVATIONS)}")
    return ACTIVATIONS[key]()


def scale_channels(channels: int, width: float, minimum: int = 4) -> int:
    """`channels` scaled by `width`, rounded, and never below `minimum` (BatchNorm needs a few)."""
    if width <= 0:
        raise ValueError(f"width must be positive, got {width}")
    return max(minimum, int(round(channels * width)))


class BasicConv2d(nn.Module):
    """Conv2d without bias, BatchNorm2d (eps 1e-5, momentum 0.1), activation."""

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int = 3, padding: int = 1, activation: str = "hardswish"
    ):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)
        self.act = make_activation(activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class BasicBlock(nn.Module):
    """ResNet BasicBlock: 3x3 conv, BN, act, 3x3 conv, BN, plus the (downsampled) identity, act.

    A 1x1 strided conv + BN projects the identity when the stride or channel count changes.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, activation: str = "hardswish"):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.act1 = make_activation(activation)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.act2 = make_activation(activation)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.act1(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.act2(out + identity)


def make_res_layer(
    in_channels: int, out_channels: int, blocks: int, stride: int = 1, activation: str = "hardswish"
) -> nn.Sequential:
    """`blocks` BasicBlocks; only the first one strides (and projects the identity if needed)."""
    layers = [BasicBlock(in_channels, out_channels, stride, activation)]
    layers += [BasicBlock(out_channels, out_channels, 1, activation) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def upsample_to(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear upsampling with align_corners=True, as CENet's decoder (exports to ONNX Resize)."""
    return nn.functional.interpolate(x, size=size, mode="bilinear", align_corners=True)


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
