"""LeReS DepthNet (Yin et al., CVPR 2021) as ``leres_resnext101``: ResNeXt101-32x8d + FTB/FFM/AO.

Built exactly as the official ``DepthNet`` + ``Decoder`` (aim-uofa/AdelaiDepth, LeReS
``lib/network_auxi.py``), so a released checkpoint maps on by renaming (see
:func:`convert_official_leres`). Shapes: image ``[B,3,H,W]``, H and W multiples of 32; encoder
levels ``[256, 512, 1024, 2048]`` at strides ``[4, 8, 16, 32]`` (timm ``layer1..layer4``; the /2
stem map is unused); the decoder returns one map at full resolution.

**What the network outputs, and the log-depth it returns.** The official head has no final
activation: it predicts affine-invariant *depth* ``d`` (any sign). Official inference turns it
into a positive depth with ``d - min(d) + 0.01``. With ``output="official"`` (the default, what
converted checkpoints use) the model returns ``log(d - min_per_image(d) + 0.01)``: the depth the
released code produces, in log space (the official min is over the whole batch; per image is the
same for batch 1 and keeps images independent). With ``output="log_depth"`` the head's output is
read as log-depth directly, as the LRN models do: the better choice to *train* LeReS with the
scale-invariant log-depth losses of ``gp2.losses``.

**One behaviour of the official code kept on purpose.** The FTB residual branch opens with an
*in-place* ReLU applied to the very tensor that is then added as the skip, so the official block
computes ``relu(relu(y) + branch(relu(y)))`` with ``y = conv1(x)``, not ``relu(y + branch(y))``.
Released weights were trained and run that way, so :class:`FTB` does the same, explicitly.
"""

from __future__ import annotations

import re
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gp2.models.backbones import _probe
from gp2.models.io import describe_mismatch
from gp2.models.lrn import DepthModel
from gp2.models.pretrained import create_timm_model
from gp2.registry import MODELS

LERES_CHANNELS = [256, 512, 1024, 2048]
LERES_MID_CHANNELS = [256, 256, 256, 512]
OUTPUTS = ("official", "log_depth")
# Official inference adds this to ``d - min(d)`` so the nearest pixel has a positive depth.
OFFICIAL_DEPTH_OFFSET = 0.01

# Official ``RelDepthModel.state_dict()`` prefixes -> ours.
_OFFICIAL_PREFIXES = {
    "depth_model.encoder_modules.encoder.": "backbone.",
    "depth_model.decoder_modules.": "decoder.",
}
# In training checkpoints only: the auxiliary disparity branch and loss-module state.
_TRAINING_ONLY = ("depth_model.auxi_modules.", "losses.")


class ResNeXtLayers(nn.Module):
    """timm ``resnext101_32x8d`` (torchvision layout) returning ``layer1..layer4``.

    Submodule names equal timm's and torchvision's (``conv1``, ``bn1``, ``layer1`` ...), so timm
    ImageNet weights (``.tv_in1k`` = the torchvision file LeReS started from) load by name; the
    pooling and classifier are dropped (LeReS never uses them; 86.7 M parameters remain).
    """

    def __init__(self, timm_name: str = "resnext101_32x8d", pretrained: str | None = None):
        super().__init__()
        trunk, self.pretrained_info = create_timm_model(timm_name, pretrained)
        self.timm_name = timm_name
        for name in ("conv1", "bn1", "act1", "maxpool", "layer1", "layer2", "layer3", "layer4"):
            setattr(self, name, getattr(trunk, name))
        self.channels, self.reductions = _probe(self)

    def forward(self, image: Tensor) -> list[Tensor]:
        x = self.maxpool(self.act1(self.bn1(self.conv1(image))))
        features = []
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            features.append(x)
        return features


def conv3x3(in_channels: int, out_channels: int) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=True)


def up2(x: Tensor) -> Tensor:
    """The official ``nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True)``."""
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=True)


class FTB(nn.Module):
    """Feature transfer block: ``y = relu(conv1(x))``; ``relu(y + conv_branch(y))``.

    ``conv_branch`` keeps the official indices (``0`` ReLU, ``1`` conv, ``2`` BN, ``3`` ReLU,
    ``4`` conv) so keys match; its leading ReLU is a no-op here because ``y`` is already rectified
    (the official in-place ReLU rectifies the skip too, see the module docstring).
    """

    def __init__(self, in_channels: int, mid_channels: int):
        super().__init__()
        self.conv1 = conv3x3(in_channels, mid_channels)
        self.conv_branch = nn.Sequential(
            nn.ReLU(),
            conv3x3(mid_channels, mid_channels),
            nn.BatchNorm2d(mid_channels),
            nn.ReLU(),
            conv3x3(mid_channels, mid_channels),
        )

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.conv1(x))
        return F.relu(y + self.conv_branch(y))


class FFM(nn.Module):
    """Feature fusion module: ``up2(ftb2(ftb1(low) + high))`` (the paper's fusion block)."""

    def __init__(self, in_channels: int, mid_channels: int, out_channels: int):
        super().__init__()
        self.ftb1 = FTB(in_channels, mid_channels)
        self.ftb2 = FTB(mid_channels, out_channels)

    def forward(self, low: Tensor, high: Tensor) -> Tensor:
        return up2(self.ftb2(self.ftb1(low) + high))


class AO(nn.Module):
    """Adaptive output: conv3x3 ``c -> c/2`` -> BN -> ReLU -> conv3x3 ``c/2 -> 1`` -> up2.

    ``adapt_conv`` keeps the official indices (0 conv, 1 BN, 2 ReLU, 3 conv); the official
    upsample (index 4) has no weights and runs in ``forward``.
    """

    def __init__(self, in_channels: int, out_channels: int = 1):
        super().__init__()
        self.adapt_conv = nn.Sequential(
            conv3x3(in_channels, in_channels // 2),
            nn.BatchNorm2d(in_channels // 2),
            nn.ReLU(),
            conv3x3(in_channels // 2, out_channels),
        )

    def forward(self, x: Tensor) -> Tensor:
        return up2(self.adapt_conv(x))


class LeReSDecoder(nn.Module):
    """The official ``Decoder``: four encoder maps (stride 4..32) -> one map at stride 1.

    ``conv = FTB(2048 -> 512)`` at /32, ``conv1`` 3x3 512 -> 256 then up2 to /16, ``ffm2`` (1024)
    -> /8, ``ffm1`` (512) -> /4, ``ffm0`` (256) -> /2, ``outconv = AO(256 -> 128 -> 1)`` -> /1.
    ``forward`` returns log-depth ``[B,1,H,W]`` read from the raw output as ``output`` says.

    ``fast_layout = "nchw"`` tells :func:`gp2.models.inference.optimize_for_inference` to keep the
    model in NCHW: half of LeReS's FLOPs are these dense 3x3 convs, which its fast path runs as
    Winograd (NNPACK, NCHW only), and ResNeXt's grouped convs are no faster in NHWC on CPU.
    ``fast_graph = "frozen"`` asks it to run the network as a frozen TorchScript graph
    (:class:`gp2.models.inference.FrozenGraph`): 1.55x instead of 1.43x over eager at 384x384
    (docs/results/leres_fast_options.json, ``jit_optimize_on_fast_path``).
    """

    fast_layout = "nchw"
    fast_graph = "frozen"

    def __init__(self, output: str = "official"):
        super().__init__()
        if output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {output!r}")
        self.output = output
        inc, mid = LERES_CHANNELS, LERES_MID_CHANNELS
        self.conv = FTB(inc[3], mid[3])
        self.conv1 = conv3x3(mid[3], mid[2])
        self.ffm2 = FFM(inc[2], mid[2], mid[2])
        self.ffm1 = FFM(inc[1], mid[1], mid[1])
        self.ffm0 = FFM(inc[0], mid[0], mid[0])
        self.outconv = AO(mid[0], 1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """The official init: conv weights N(0, 0.01), biases 0, BN (1, 0)."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.normal_(m.weight, std=0.01)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def raw(self, features: list[Tensor]) -> Tensor:
        """The official network output: affine-invariant depth ``[B,1,H,W]``, no activation."""
        if len(features) != 4:
            raise ValueError(f"LeReS decodes 4 levels (strides 4..32), got {len(features)}")
        x = up2(self.conv1(self.conv(features[3])))
        x = self.ffm2(features[2], x)
        x = self.ffm1(features[1], x)
        x = self.ffm0(features[0], x)
        return self.outconv(x)

    def forward(self, features: list[Tensor]) -> Tensor:
        return raw_to_log_depth(self.raw(features), self.output)


def raw_to_log_depth(raw: Tensor, output: str = "official") -> Tensor:
    """Log-depth ``[B,1,H,W]`` from the LeReS head's raw map (see the module docstring)."""
    if output == "log_depth":
        return raw
    lowest = raw.flatten(1).amin(dim=1).view(-1, 1, 1, 1)
    return torch.log(raw - lowest + OFFICIAL_DEPTH_OFFSET)


@MODELS.register("leres_resnext101")
def leres_resnext101(pretrained: str | None = None, output: str = "official") -> DepthModel:
    """LeReS DepthNet: timm ``resnext101_32x8d`` layers 1-4 + the FTB/FFM/AO decoder.

    Args:
        pretrained: a choice of :mod:`gp2.models.pretrained`; ``imagenet`` is the torchvision
            ImageNet file LeReS started from.
        output: ``"official"`` (log of the official inference depth) or ``"log_depth"``.
    """
    encoder = ResNeXtLayers("resnext101_32x8d", pretrained)
    if encoder.channels != LERES_CHANNELS:
        raise AssertionError(f"encoder levels {encoder.channels} != official {LERES_CHANNELS}")
    return DepthModel(encoder, LeReSDecoder(output))


def convert_official_leres(state: dict[str, Any], model: nn.Module) -> dict[str, Tensor]:
    """gp2 state dict for ``leres_resnext101`` from a released LeReS file (``res101.pth``).

    Accepts the whole released dict (its ``depth_model`` entry is used; ``shift_model`` and
    ``focal_model`` are torchsparse networks with no gp2 counterpart and are skipped), a training
    checkpoint (``model_state_dict``; the auxiliary branch ``depth_model.auxi_modules.*`` is
    training-only and skipped) or a bare ``RelDepthModel`` state dict, with or without DDP
    ``module.`` prefixes. Keys are renamed
    ``depth_model.encoder_modules.encoder.* -> backbone.*`` and
    ``depth_model.decoder_modules.* -> decoder.*``; values are unchanged (the output mapping lives
    in ``raw_to_log_depth``, so the converted model gives the official depth, in log space).
    Raises ``ValueError`` listing unmapped, missing and mis-shaped keys.
    """
    name = getattr(model, "config", {}).get("name")
    if name != "leres_resnext101":
        raise ValueError(f"LeReS DepthNet weights fit leres_resnext101 only, not {name!r}")
    for wrapper in ("depth_model", "model_state_dict"):
        if isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    out, unmapped = {}, []
    for key, value in state.items():
        key = re.sub(r"^(module\.)+", "", key)
        if key.startswith(_TRAINING_ONLY):
            continue
        new = _official_to_gp2(key)
        if new is None:
            unmapped.append(key)
        else:
            out[new] = value
    expected = model.state_dict()
    for key, value in expected.items():
        # Files saved before PyTorch 0.4.1 lack BN step counters; they only count steps.
        if key.endswith("num_batches_tracked") and key not in out:
            out[key] = torch.zeros_like(value)
    problems = describe_mismatch(expected, out)
    if unmapped:
        note = f"{len(unmapped)} unmapped: {', '.join(unmapped[:5])}"
        problems = "; ".join(filter(None, [note, problems]))
    if problems:
        raise ValueError(f"LeReS checkpoint does not fit leres_resnext101: {problems}")
    return out


def _official_to_gp2(key: str) -> str | None:
    for official, ours in _OFFICIAL_PREFIXES.items():
        if key.startswith(official):
            return ours + key.removeprefix(official)
    return None


def official_parameter_count() -> int:
    """Parameters of the official DepthNet main branch, counted from its layer list alone
    (torchvision ResNeXt101-32x8d without fc, plus the Decoder), to check the build against."""

    def conv(cin: int, cout: int, k: int, groups: int = 1, bias: bool = False) -> int:
        return cout * (cin // groups) * k * k + (cout if bias else 0)

    encoder = conv(3, 64, 7) + 2 * 64
    inplanes = 64
    for planes, blocks in zip((64, 128, 256, 512), (3, 4, 23, 3)):
        width = planes * 8 // 64 * 32
        for index in range(blocks):
            encoder += conv(inplanes, width, 1) + conv(width, width, 3, 32) + 4 * width
            encoder += conv(width, planes * 4, 1) + 2 * planes * 4
            if index == 0:
                encoder += conv(inplanes, planes * 4, 1) + 2 * planes * 4
            inplanes = planes * 4

    def ftb(cin: int, mid: int) -> int:
        return conv(cin, mid, 3, bias=True) + 2 * conv(mid, mid, 3, bias=True) + 2 * mid

    inc, mid = LERES_CHANNELS, LERES_MID_CHANNELS
    decoder = ftb(inc[3], mid[3]) + conv(mid[3], mid[2], 3, bias=True)
    decoder += sum(ftb(inc[i], mid[i]) + ftb(mid[i], mid[i]) for i in range(3))
    decoder += conv(mid[0], mid[0] // 2, 3, bias=True) + 2 * (mid[0] // 2)
    decoder += conv(mid[0] // 2, 1, 3, bias=True)
    return encoder + decoder
