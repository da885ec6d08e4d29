"""DPT decoder head of Depth Anything v2 (relative disparity), names as in the release (`depth_head.*`).

Structure per `docs/depth_models.md` §1.3: 1x1 projections of the four taps,
resize layers (x4 transposed conv, x2 transposed conv, identity, stride-2 conv), 3x3 `layer{i}_rn`,
RefineNet-style fusion blocks (ReLU residual conv units, bilinear align_corners=True), `output_conv1`,
bilinear upsampling to (14*gh, 14*gw), `output_conv2` -> 1 channel, ReLU. `use_bn=False`, no CLS
readout. `refinenet4.resConfUnit1` exists (for strict loading) but is never called, as upstream.
Written for this project; not a copy of the upstream code.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

PATCH = 14
HEAD_FEATURES_2 = 32  # channels of output_conv2's hidden layer in DA-v2


class ResidualConvUnit(nn.Module):
    """x + conv2(relu(conv1(relu(x)))), 3x3 convs with bias."""

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FeatureFusionBlock(nn.Module):
    """out_conv(upsample(rcu2(x + rcu1(skip)))); upsampling to `size` or x2, bilinear, align_corners=True."""

    def __init__(self, features: int):
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, 1)
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None, size=None) -> torch.Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        else:
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)
        return self.out_conv(x)


class Scratch(nn.Module):
    def __init__(self, out_channels: tuple[int, ...], features: int):
        super().__init__()
        for i, oc in enumerate(out_channels, start=1):
            setattr(self, f"layer{i}_rn", nn.Conv2d(oc, features, 3, padding=1, bias=False))
        for i in range(1, 5):
            setattr(self, f"refinenet{i}", FeatureFusionBlock(features))
        self.output_conv1 = nn.Conv2d(features, features // 2, 3, padding=1)
        self.output_conv2 = nn.Sequential(
            nn.Conv2d(features // 2, HEAD_FEATURES_2, 3, padding=1), nn.ReLU(),
            nn.Conv2d(HEAD_FEATURES_2, 1, 1), nn.ReLU())


class DPTHead(nn.Module):
    """Four ViT taps (tokens (B, N, C), CLS ignored) on a (gh, gw) grid -> relative disparity (B, 1, 14gh, 14gw)."""

    def __init__(self, in_channels: int, features: int, out_channels: tuple[int, ...]):
        super().__init__()
        self.projects = nn.ModuleList([nn.Conv2d(in_channels, oc, 1) for oc in out_channels])
        self.resize_layers = nn.ModuleList([
            nn.ConvTranspose2d(out_channels[0], out_channels[0], kernel_size=4, stride=4),
            nn.ConvTranspose2d(out_channels[1], out_channels[1], kernel_size=2, stride=2),
            nn.Identity(),
            nn.Conv2d(out_channels[3], out_channels[3], kernel_size=3, stride=2, padding=1),
        ])
        self.scratch = Scratch(tuple(out_channels), features)
        # Random-weight models only (released weights overwrite this): start the final ReLU in its active
        # range, otherwise a randomly initialised head often outputs exactly 0 everywhere and passes no gradient.
        nn.init.constant_(self.scratch.output_conv2[2].bias, 1.0)

    def forward(self, taps: list, grid_h: int, grid_w: int) -> torch.Tensor:
        layers = []
        for i, (tokens, _cls) in enumerate(taps):
            x = tokens.transpose(1, 2).reshape(tokens.shape[0], tokens.shape[-1], grid_h, grid_w)
            layers.append(self.resize_layers[i](self.projects[i](x)))
        s = self.scratch
        l1, l2, l3, l4 = s.layer1_rn(layers[0]), s.layer2_rn(layers[1]), s.layer3_rn(layers[2]), s.layer4_rn(layers[3])
        path = s.refinenet4(l4, size=l3.shape[2:])
        path = s.refinenet3(path, l3, size=l2.shape[2:])
        path = s.refinenet2(path, l2, size=l1.shape[2:])
        path = s.refinenet1(path, l1)
        out = s.output_conv1(path)
        out = F.interpolate(out, size=(grid_h * PATCH, grid_w * PATCH), mode="bilinear", align_corners=True)
        return s.output_conv2(out)
