"""The feature networks N_A (aerial) and N_G (ground, shared by all cameras): encoder-decoders that predict
c-dimensional per-pixel features at the input resolution (paper III-B).

Two backbones:

- ``small`` (default): a 4-level U-Net (widths 16-24-48-96 at strides 2-16, GroupNorm, a residual block per
  level below the stem, a top-down decoder with skips) whose head predicts at stride 2, upsampled bilinearly to
  the input resolution. Sized for registration at 5 frames per second on 2 CPU cores
  (``benchmarks/bench_registration_speed.py``).
- ``convnext_t``: the paper's ConvNeXt-T encoder with an UperNet decoder, LayerNorm for BatchNorm
  (:mod:`geoloc.model.convnext_upernet`), initialised from a local torchvision ``convnext_tiny`` weights file
  when one is named.

Images enter as float RGB in [0, 1], shape (B, 3, H, W); ImageNet mean/std normalisation happens inside.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["SmallUNet", "build_feature_net", "IMAGENET_MEAN", "IMAGENET_STD"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _norm(ch: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, ch // 4), ch)


class _ConvNormAct(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, stride: int = 1, kernel: int = 3):
        super().__init__(
            nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False), _norm(c_out), nn.ReLU(inplace=True)
        )


class _Residual(nn.Module):
    def __init__(self, ch: int):
        super().__init__()
        self.conv1 = _ConvNormAct(ch, ch)
        self.conv2 = nn.Conv2d(ch, ch, 3, 1, 1, bias=False)
        self.norm2 = _norm(ch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.norm2(self.conv2(self.conv1(x))))


class SmallUNet(nn.Module):
    """The small default feature network.

    Encoder: a stride-2 stem, then three levels (strides 4, 8, 16) of a strided convolution and a residual block.
    Decoder: top-down, each level upsampled to the next finer one, projected to its width (1 x 1) and added to its
    skip, then a 3 x 3 convolution; the head predicts at stride 2 and is upsampled to the input resolution.

    Args:
        feature_dim: c.
        widths: channels at strides 2, 4, 8, 16.
    """

    def __init__(self, feature_dim: int = 8, widths: tuple[int, ...] = (16, 24, 48, 96)):
        super().__init__()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.down = nn.ModuleList([_ConvNormAct(3, widths[0], stride=2)])
        for w_in, w in zip(widths[:-1], widths[1:], strict=True):
            self.down.append(nn.Sequential(_ConvNormAct(w_in, w, stride=2), _Residual(w)))
        pairs = zip(widths[:-1], widths[1:], strict=True)
        self.project = nn.ModuleList([nn.Conv2d(w_coarse, w, 1) for w, w_coarse in pairs])
        self.up = nn.ModuleList([_ConvNormAct(w, w) for w in widths[:-1]])
        self.head = nn.Conv2d(widths[0], feature_dim, 1)
        self.feature_dim = feature_dim
        self.to(memory_format=torch.channels_last)  # oneDNN convolutions are about 25 % faster on CPU this way

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Features of an image.

        Args:
            image: shape (B, 3, H, W), RGB in [0, 1].

        Returns:
            shape (B, c, H, W).
        """
        H, W = image.shape[-2:]
        x = ((image - self.mean) / self.std).contiguous(memory_format=torch.channels_last)
        skips = []
        for stage in self.down:
            x = stage(x)
            skips.append(x)
        x = skips[-1]
        for i in range(len(skips) - 2, -1, -1):
            skip = skips[i]
            x = F.interpolate(self.project[i](x), size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = self.up[i](x + skip)
        return F.interpolate(self.head(x), size=(H, W), mode="bilinear", align_corners=False)

    def layer_groups(self) -> list[list[nn.Parameter]]:
        """All parameters in one group (no layer decay: the small network trains from scratch)."""
        return [list(self.parameters())]


def build_feature_net(
    backbone: str, feature_dim: int, weights_path: str | None = None, widths: tuple[int, ...] = (16, 24, 48, 96)
) -> nn.Module:
    """A feature network by name.

    Args:
        backbone: ``small`` or ``convnext_t``.
        feature_dim: c.
        weights_path: for ``convnext_t``, a torchvision ``convnext_tiny`` ImageNet state dict to start from (None:
            random initialisation, said by the caller); not accepted for ``small``.
        widths: channels of the ``small`` network's four levels.

    Raises:
        ValueError: an unknown backbone; FileNotFoundError: a named weights file that does not exist.
    """
    if backbone == "small":
        if weights_path:
            raise ValueError("backbone 'small' has no pretrained weights; weights_path must be empty")
        return SmallUNet(feature_dim, tuple(widths))
    if backbone == "convnext_t":
        from geoloc.model.convnext_upernet import ConvNeXtUperNet, load_convnext_tiny_weights

        net = ConvNeXtUperNet(feature_dim=feature_dim)
        if weights_path:
            load_convnext_tiny_weights(net, weights_path)
        return net
    raise ValueError(f"backbone {backbone!r}: expected 'small' or 'convnext_t'")
