"""The registration feature network: a ConvNeXt-T encoder with an UperNet decoder (Fervers et al., IROS 2022).

The encoder is ConvNeXt-T (Liu et al., "A ConvNet for the 2020s", CVPR 2022), built module for module like
torchvision's ``convnext_tiny().features`` so that its ``state_dict`` keys and shapes are torchvision's
(``features.0.0.weight``, ``features.1.0.block.0.weight``, ``features.1.0.layer_scale``, ...) and torchvision's
ImageNet weights (``convnext_tiny-983f1562.pth``) load with :func:`load_convnext_tiny_weights`. torchvision itself is
not needed.

The decoder is UperNet (Xiao et al., "Unified Perceptual Parsing for Scene Understanding", ECCV 2018), laid out as
mmsegmentation's ``UPerHead``: a pyramid pooling module (PPM, pool scales 1, 2, 3, 6) on the last stage, 1x1 lateral
convs, a top-down FPN, 3x3 FPN convs and a 3x3 fusion conv over all levels upsampled to 1/4 of the input resolution.
Every BatchNorm is replaced by a channels-first LayerNorm (ConvNeXt's ``LayerNorm2d``), which is independent of the
batch size and works on the 1x1 maps of the PPM. A final 1x1 conv maps to ``feature_dim`` channels, bilinearly
upsampled to the input resolution.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "LayerNorm2d",
    "CNBlock",
    "ConvNeXtTinyEncoder",
    "UperNetDecoder",
    "ConvNeXtUperNet",
    "load_convnext_tiny_weights",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: ConvNeXt-T stage depths and widths (torchvision ``convnext_tiny``).
CONVNEXT_TINY_DEPTHS = (3, 3, 9, 3)
CONVNEXT_TINY_WIDTHS = (96, 192, 384, 768)

#: The encoder's total stride; inputs are padded to a multiple of it.
ENCODER_STRIDE = 32


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channels of a channels-first map (torchvision's / ConvNeXt's ``LayerNorm2d``).

    Parameters are ``weight`` and ``bias`` of shape (C,), as in ``nn.LayerNorm(C)``.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalises each pixel over its channels.

        Args:
            x: (B, C, H, W).

        Returns:
            (B, C, H, W).
        """
        x = x.permute(0, 2, 3, 1)
        x = F.layer_norm(x, self.normalized_shape, self.weight, self.bias, self.eps)
        return x.permute(0, 3, 1, 2)


class Permute(nn.Module):
    """Permutes the dimensions of a tensor (a parameter-free module, as torchvision's ``Permute``)."""

    def __init__(self, dims: list[int]):
        super().__init__()
        self.dims = list(dims)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Returns ``x.permute(*dims)``."""
        return torch.permute(x, self.dims)


class StochasticDepth(nn.Module):
    """Stochastic depth in torchvision's "row" mode: drops the whole residual branch per sample while training.

    Kept samples are scaled by ``1 / (1 - p)``; in evaluation (or with ``p == 0``) it is the identity.
    """

    def __init__(self, p: float):
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"drop probability must be in [0, 1), got {p}")
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args:
            x: (B, ...) residual branch.

        Returns:
            (B, ...), each sample either zeroed or scaled by ``1 / (1 - p)``.
        """
        if not self.training or self.p == 0.0:
            return x
        survival = 1.0 - self.p
        noise = torch.empty((x.shape[0],) + (1,) * (x.ndim - 1), dtype=x.dtype, device=x.device)
        noise.bernoulli_(survival).div_(survival)
        return x * noise

    def extra_repr(self) -> str:
        return f"p={self.p}"


class CNBlock(nn.Module):
    """The ConvNeXt block, laid out as torchvision's ``CNBlock``.

    ``block`` = (0) depthwise 7x7 conv, (1) permute to channels-last, (2) LayerNorm, (3) Linear C -> 4C, (4) GELU,
    (5) Linear 4C -> C, (6) permute back; the branch is scaled by ``layer_scale`` (shape (C, 1, 1)), passed through
    stochastic depth and added to the input.
    """

    def __init__(self, dim: int, layer_scale: float = 1e-6, drop_path: float = 0.0):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv2d(dim, dim, kernel_size=7, padding=3, groups=dim, bias=True),
            Permute([0, 2, 3, 1]),
            nn.LayerNorm(dim, eps=1e-6),
            nn.Linear(dim, 4 * dim, bias=True),
            nn.GELU(),
            nn.Linear(4 * dim, dim, bias=True),
            Permute([0, 3, 1, 2]),
        )
        self.layer_scale = nn.Parameter(torch.ones(dim, 1, 1) * layer_scale)
        self.stochastic_depth = StochasticDepth(drop_path)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args:
            x: (B, C, H, W).

        Returns:
            (B, C, H, W).
        """
        return x + self.stochastic_depth(self.layer_scale * self.block(x))


class ConvNeXtTinyEncoder(nn.Module):
    """ConvNeXt-T as torchvision's ``convnext_tiny().features``; ``state_dict`` keys are ``features.*``.

    ``features`` = (0) stem: 4x4 stride-4 conv + LayerNorm2d; (1, 3, 5, 7) stages of 3, 3, 9, 3 :class:`CNBlock`;
    (2, 4, 6) downsampling: LayerNorm2d + 2x2 stride-2 conv. The stochastic depth probability grows linearly from
    0 at the first block to ``drop_path_rate`` at the last.

    Args:
        drop_path_rate: stochastic depth probability of the last block.
    """

    def __init__(self, drop_path_rate: float = 0.1):
        super().__init__()
        depths, widths = CONVNEXT_TINY_DEPTHS, CONVNEXT_TINY_WIDTHS
        total_blocks = sum(depths)
        layers: list[nn.Module] = [
            nn.Sequential(
                nn.Conv2d(3, widths[0], kernel_size=4, stride=4, padding=0, bias=True),
                LayerNorm2d(widths[0], eps=1e-6),
            )
        ]
        block_id = 0
        for i, (depth, width) in enumerate(zip(depths, widths, strict=True)):
            blocks = []
            for _ in range(depth):
                blocks.append(CNBlock(width, 1e-6, drop_path_rate * block_id / (total_blocks - 1.0)))
                block_id += 1
            layers.append(nn.Sequential(*blocks))
            if i + 1 < len(depths):
                layers.append(
                    nn.Sequential(
                        LayerNorm2d(width, eps=1e-6),
                        nn.Conv2d(width, widths[i + 1], kernel_size=2, stride=2),
                    )
                )
        self.features = nn.Sequential(*layers)
        self.out_channels = tuple(widths)
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Multi-scale features.

        Args:
            x: (B, 3, H, W) normalised image, H and W multiples of 32.

        Returns:
            Four maps (B, 96, H/4, W/4), (B, 192, H/8, W/8), (B, 384, H/16, W/16), (B, 768, H/32, W/32).
        """
        outs = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i % 2 == 1:
                outs.append(x)
        return outs

    def layer_groups(self) -> list[list[nn.Parameter]]:
        """Parameters from the input side to the output side: the stem, then each stage with the downsampling
        layer before it (5 groups)."""
        f = self.features
        groups = [list(f[0].parameters()), list(f[1].parameters())]
        for i in (3, 5, 7):
            groups.append(list(f[i - 1].parameters()) + list(f[i].parameters()))
        return groups


class _ConvNormAct(nn.Sequential):
    """Conv (no bias) + LayerNorm2d + ReLU: mmsegmentation's ``ConvModule`` with LayerNorm in place of BatchNorm."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int):
        super().__init__(
            nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False),
            LayerNorm2d(out_channels, eps=1e-6),
            nn.ReLU(inplace=True),
        )


def _resize(x: torch.Tensor, size: tuple[int, int] | torch.Size) -> torch.Tensor:
    """Bilinear resize of (B, C, h, w) to (B, C, *size), ``align_corners=False``."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


class UperNetDecoder(nn.Module):
    """UperNet head (mmsegmentation's ``UPerHead`` layout) with LayerNorm instead of BatchNorm.

    Args:
        in_channels: channels of the four encoder maps, from 1/4 to 1/32 resolution.
        channels: channels of every decoder level.
        pool_scales: output sizes of the PPM's adaptive average pools.
    """

    def __init__(
        self,
        in_channels: tuple[int, ...] = CONVNEXT_TINY_WIDTHS,
        channels: int = 512,
        pool_scales: tuple[int, ...] = (1, 2, 3, 6),
    ):
        super().__init__()
        self.pool_scales = tuple(pool_scales)
        self.ppm = nn.ModuleList(
            [nn.Sequential(nn.AdaptiveAvgPool2d(s), _ConvNormAct(in_channels[-1], channels, 1)) for s in pool_scales]
        )
        self.ppm_bottleneck = _ConvNormAct(in_channels[-1] + len(pool_scales) * channels, channels, 3)
        self.lateral_convs = nn.ModuleList([_ConvNormAct(c, channels, 1) for c in in_channels[:-1]])
        self.fpn_convs = nn.ModuleList([_ConvNormAct(channels, channels, 3) for _ in in_channels[:-1]])
        self.fpn_bottleneck = _ConvNormAct(len(in_channels) * channels, channels, 3)
        self.out_channels = channels
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        """Fuses the encoder maps.

        Args:
            feats: four maps (B, C_i, H/2^(i+2), W/2^(i+2)), i = 0..3.

        Returns:
            (B, channels, H/4, W/4).
        """
        top = feats[-1]
        ppm = [top] + [_resize(p(top), top.shape[-2:]) for p in self.ppm]
        laterals = [conv(f) for conv, f in zip(self.lateral_convs, feats[:-1], strict=True)]
        laterals.append(self.ppm_bottleneck(torch.cat(ppm, dim=1)))
        for i in range(len(laterals) - 1, 0, -1):
            laterals[i - 1] = laterals[i - 1] + _resize(laterals[i], laterals[i - 1].shape[-2:])
        outs = [conv(lat) for conv, lat in zip(self.fpn_convs, laterals[:-1], strict=True)]
        outs.append(laterals[-1])
        size = outs[0].shape[-2:]
        return self.fpn_bottleneck(torch.cat([_resize(o, size) for o in outs], dim=1))


class ConvNeXtUperNet(nn.Module):
    """ConvNeXt-T encoder + UperNet decoder: a dense ``feature_dim``-channel map at the input resolution.

    Args:
        feature_dim: channels of the output map.
        decoder_channels: channels of every UperNet level (512 in UperNet and the paper).
        drop_path_rate: stochastic depth probability of the encoder's last block.
    """

    def __init__(self, feature_dim: int = 32, decoder_channels: int = 512, drop_path_rate: float = 0.1):
        super().__init__()
        if feature_dim <= 0 or decoder_channels <= 0:
            raise ValueError(
                f"feature_dim and decoder_channels must be positive, got {feature_dim}, {decoder_channels}"
            )
        self.feature_dim = int(feature_dim)
        self.encoder = ConvNeXtTinyEncoder(drop_path_rate)
        self.decoder = UperNetDecoder(self.encoder.out_channels, decoder_channels)
        self.head = nn.Conv2d(decoder_channels, feature_dim, kernel_size=1)
        nn.init.normal_(self.head.weight, std=0.01)
        nn.init.zeros_(self.head.bias)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Dense features of an image.

        The normalised image is zero-padded on the right and bottom to a multiple of 32 (i.e. padded with the
        ImageNet mean colour); the output is upsampled 4x to the padded size and cropped back.

        Args:
            image: (B, 3, H, W) float, RGB in [0, 1]; ImageNet mean/std normalisation happens here.

        Returns:
            (B, feature_dim, H, W).
        """
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"expected an image of shape (B, 3, H, W), got {tuple(image.shape)}")
        h, w = image.shape[-2:]
        x = (image - self.mean) / self.std
        pad_h, pad_w = -h % ENCODER_STRIDE, -w % ENCODER_STRIDE
        if pad_h or pad_w:
            x = F.pad(x, (0, pad_w, 0, pad_h))
        x = self.head(self.decoder(self.encoder(x)))
        x = F.interpolate(x, scale_factor=4, mode="bilinear", align_corners=False)
        return x[..., :h, :w]

    def encoder_layer_groups(self) -> list[list[nn.Parameter]]:
        """Encoder parameters for layer-wise learning-rate decay.

        Returns:
            Five groups from the input side to the output side: the stem, then each stage with the downsampling
            layer before it. The decoder is not included.
        """
        return self.encoder.layer_groups()

    def decoder_parameters(self) -> list[nn.Parameter]:
        """Parameters of the UperNet decoder and the final 1x1 conv."""
        return list(self.decoder.parameters()) + list(self.head.parameters())


def _first(items: list[str], n: int = 5) -> str:
    more = f" (and {len(items) - n} more)" if len(items) > n else ""
    return ", ".join(items[:n]) + more


def load_convnext_tiny_weights(model: ConvNeXtUperNet, path: str | os.PathLike) -> None:
    """Loads torchvision ``convnext_tiny`` ImageNet weights into the encoder of ``model``.

    The file is a state dict saved with ``torch.save`` (torchvision's ``convnext_tiny-983f1562.pth``), optionally
    nested under a ``'state_dict'`` or ``'model'`` key and optionally with a ``module.`` prefix. ``features.*`` go
    to the encoder; ``classifier.*`` is ignored. Every encoder key must be present with its shape.

    Args:
        model: the network whose encoder is overwritten.
        path: the weights file.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a torch state dict, or not one of ``convnext_tiny`` (names the first
            missing, unexpected and mis-shaped keys).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"ConvNeXt-T ImageNet weights not found at '{path}' (expected torchvision's convnext_tiny-983f1562.pth);"
            " refusing to continue with random encoder weights"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"could not read '{path}' as a torch state dict: {e}") from e
    for key in ("state_dict", "model"):
        if isinstance(state, Mapping) and isinstance(state.get(key), Mapping):
            state = state[key]
            break
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"'{path}' does not hold a state dict of tensors (got {type(state).__name__})")
    state = {str(k): v for k, v in state.items()}
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module.") :]: v for k, v in state.items()}

    expected = model.encoder.state_dict()
    features = {k: v for k, v in state.items() if k.startswith("features.")}
    missing = [k for k in expected if k not in features]
    unexpected = [k for k in state if k not in expected and not k.startswith("classifier.")]
    misshaped = [
        f"{k}: file {tuple(features[k].shape)} vs model {tuple(v.shape)}"
        for k, v in expected.items()
        if k in features and features[k].shape != v.shape
    ]
    if missing or unexpected or misshaped:
        problems = []
        if missing:
            problems.append(f"{len(missing)} missing keys [{_first(missing)}]")
        if unexpected:
            problems.append(f"{len(unexpected)} unexpected keys [{_first(unexpected)}]")
        if misshaped:
            problems.append(f"{len(misshaped)} mis-shaped keys [{_first(misshaped)}]")
        raise ValueError(f"'{path}' is not a torchvision convnext_tiny state dict: " + "; ".join(problems))
    model.encoder.load_state_dict(features, strict=True)
