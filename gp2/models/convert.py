"""Map checkpoints of the official releases onto gp2 models.

Official GP² (SamsungLabs/geometry-preserving-de) layout, a plain state dict of a ``GridNet``:
- ``branches.0.*``: the encoder. Lite0: geffnet ``tf_efficientnet_lite0`` under ``model.``, whose
  names equal timm's. B0–B5: smp 0.1.0 / efficientnet-pytorch names (``_conv_stem``, ``_bn0``,
  ``_blocks.<n>.{_expand_conv,_bn0,_depthwise_conv,_bn1,_se_reduce,_se_expand,_project_conv,
  _bn2}``) with the blocks numbered flat. MobileNetV2: torchvision's ``features`` regrouped as
  ``layers.<L>.<j>.*`` (``layers.0`` empty; a level starts at each stride-2 block), the stem
  ``features.0`` a ``{0: conv, 1: bn}`` and each block's ``conv.*`` a torchvision
  ``InvertedResidual``.
- ``branches.1.backbone.*``: the same encoder again (the decoder keeps a reference to it).
- ``branches.1.up_branch.<k>.0.{adapt,<i>_outvar_dimred}.{0,1}.*``: CRP blocks, k = 0 the
  coarsest level; ``branches.1.adapters.<k>.0.*``: fusion convs, k = 0 from level 5 to 4;
  ``branches.1.final_decoder.0.*``: the head.
The official head predicts log-*disparity* p = -l, so the head's weight and bias are negated.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from gp2.fileio import load_torch_file
from gp2.models.io import describe_mismatch, save_model
from gp2.models.zoo import build_model
from gp2.registry import Registry

# A converter maps an official state dict onto ``model`` (a freshly built gp2 model whose
# ``config["name"]`` says which preset) and returns the gp2 state dict.
CONVERTERS: Registry[Callable[[dict[str, Any], nn.Module], dict[str, Tensor]]] = Registry(
    "converter"
)

# gp2 preset -> the family of its official encoder layout.
OFFICIAL_GP2_MODELS = {
    "mn_lrn": "mn",
    "lite0_lrn": "lite0",
    **{f"b{i}_lrn": "effnet" for i in range(6)},
}

# Encoder parts the official models keep but GP² never runs (head conv, classifier).
_UNUSED = {
    "mn": re.compile(r"(?!)"),  # the official MobileNetV2 encoder keeps only what it runs
    "lite0": re.compile(r"model\.(conv_head|bn2|classifier)\."),
    "effnet": re.compile(r"(_conv_head|_bn1|_fc)\."),
}

# torchvision MobileNetV2 ``features`` index where each official level L = 1..5 starts (the
# stem + first block, then a level at each stride-2 block: features 2, 4, 7, 14).
_MN_LEVEL_STARTS = {1: 0, 2: 2, 3: 4, 4: 7, 5: 14}
# torchvision InvertedResidual ``conv.*`` -> timm names: without expansion (the first block,
# timm's DepthwiseSeparableConv) and with it.
_MN_DS_NAMES = {"0.0": "conv_dw", "0.1": "bn1", "1": "conv_pw", "2": "bn2"}
_MN_IR_NAMES = {
    "0.0": "conv_pw", "0.1": "bn1", "1.0": "conv_dw", "1.1": "bn2", "2": "conv_pwl", "3": "bn3",
}  # fmt: skip

# efficientnet-pytorch MBConv names -> timm names; the BN numbering shifts by one in timm's
# inverted-residual block (no expansion conv in the first, depthwise-separable stage).
_EFFNET_BLOCK_NAMES = {
    "_expand_conv": "conv_pw",
    "_bn0": "bn1",
    "_depthwise_conv": "conv_dw",
    "_bn1": "bn2",
    "_se_reduce": "se.conv_reduce",
    "_se_expand": "se.conv_expand",
    "_project_conv": "conv_pwl",
    "_bn2": "bn3",
}
_EFFNET_DS_BLOCK_NAMES = {
    "_depthwise_conv": "conv_dw",
    "_bn1": "bn1",
    "_se_reduce": "se.conv_reduce",
    "_se_expand": "se.conv_expand",
    "_project_conv": "conv_pw",
    "_bn2": "bn2",
}


def convert_checkpoint(
    src: str | os.PathLike, dst: str | os.PathLike, source: str, model_name: str
) -> Path:
    """Convert the official checkpoint file ``src`` into a gp2 checkpoint ``dst``.

    Args:
        source: which release (``"gp2"``, ``"leres"``); see ``CONVERTERS.names()``.
        model_name: the gp2 preset the weights are for (e.g. ``"b5_lrn"``).
    """
    src = Path(src)
    if not src.is_file():
        raise FileNotFoundError(f"official checkpoint {str(src)!r} does not exist")
    state = load_torch_file(src, "official checkpoint")
    if not isinstance(state, dict):
        raise ValueError(
            f"official checkpoint {src} holds a {type(state).__name__}, not a state dict; give "
            f"the released .pth file as downloaded"
        )
    convert = CONVERTERS.get(source)
    model = build_model(model_name)
    model.load_state_dict(convert(state, model))
    return save_model(dst, model, converted_from=str(src), source_release=source)


@CONVERTERS.register("gp2")
def convert_official_gp2(state: dict[str, Any], model: nn.Module) -> dict[str, Tensor]:
    """gp2 state dict for ``model`` (a preset of ``OFFICIAL_GP2_MODELS``) from an official GP²
    state dict.

    Raises ``ValueError`` naming every official key that maps nowhere and every gp2 key that
    nothing maps to (and shape mismatches), so a wrong ``--model`` fails loudly.
    """
    model_name = model.config.get("name")
    if model_name not in OFFICIAL_GP2_MODELS:
        raise ValueError(
            f"no official GP² weights for {model_name!r}; use one of {sorted(OFFICIAL_GP2_MODELS)}"
        )
    family = OFFICIAL_GP2_MODELS[model_name]
    expected = model.state_dict()
    stage_lengths = _stage_lengths(expected)
    state = _unwrap(state)
    _check_encoder_copies(state)
    out, unmapped = {}, []
    for key, value in state.items():
        if key.startswith("branches.1.backbone."):
            continue  # checked equal to branches.0 above
        if key.startswith("branches.0."):
            name = key.removeprefix("branches.0.")
            if _UNUSED[family].match(name):
                continue
            new = _encoder_key(name, family, stage_lengths)
        elif key.startswith("branches.1."):
            new = _decoder_key(key.removeprefix("branches.1."), num_levels=5)
        else:
            new = None
        if new is None:
            unmapped.append(key)
            continue
        out[new] = -value if new.startswith("decoder.head.") else value
    _fill_batch_counters(out, expected)
    problems = describe_mismatch(expected, out)
    if unmapped:
        more = f" (+{len(unmapped) - 5} more)" if len(unmapped) > 5 else ""
        unmapped_note = f"{len(unmapped)} unmapped: {', '.join(unmapped[:5])}{more}"
        problems = "; ".join(filter(None, [unmapped_note, problems]))
    if problems:
        raise ValueError(f"official GP² checkpoint does not fit {model_name!r}: {problems}")
    return out


@CONVERTERS.register("leres")
def convert_official_leres(state: dict[str, Any], model: nn.Module) -> dict[str, Tensor]:
    """LeReS DepthNet checkpoints: provided by ``gp2.models.leres`` once that model exists."""
    try:
        from gp2.models.leres import convert_official_leres as convert
    except ImportError:
        raise NotImplementedError("added with leres_resnext101") from None
    return convert(state, model)


def _unwrap(state: dict[str, Any]) -> dict[str, Tensor]:
    for key in ("state_dict", "model"):
        if isinstance(state.get(key), dict):
            state = state[key]
    return {k.removeprefix("module."): v for k, v in state.items()}


def _check_encoder_copies(state: dict[str, Tensor]) -> None:
    """The decoder's ``backbone`` copy must equal ``branches.0``: it is the same module."""
    for key, value in state.items():
        if key.startswith("branches.1.backbone."):
            twin = "branches.0." + key.removeprefix("branches.1.backbone.")
            if twin not in state or not torch.equal(state[twin], value):
                raise ValueError(f"{key} differs from {twin}: not an official GP² checkpoint")


def _encoder_key(name: str, family: str, stage_lengths: list[int]) -> str | None:
    if family == "lite0":
        if not name.startswith("model."):
            return None
        return "backbone." + name.removeprefix("model.")
    if family == "mn":
        return _mobilenet_key(name, stage_lengths)
    if name.startswith("_conv_stem."):
        return "backbone.conv_stem." + name.removeprefix("_conv_stem.")
    if name.startswith("_bn0."):
        return "backbone.bn1." + name.removeprefix("_bn0.")
    match = re.fullmatch(r"_blocks\.(\d+)\.(\w+)\.(\w+)", name)
    if not match:
        return None
    flat, module, param = int(match[1]), match[2], match[3]
    stage, index = _stage_of(flat, stage_lengths)
    names = _EFFNET_DS_BLOCK_NAMES if stage == 0 else _EFFNET_BLOCK_NAMES
    if stage < 0 or module not in names:
        return None
    return f"backbone.blocks.{stage}.{index}.{names[module]}.{param}"


def _mobilenet_key(name: str, stage_lengths: list[int]) -> str | None:
    """``layers.<L>.<j>.<rest>`` of the official MobileNetV2 encoder -> the timm key."""
    match = re.fullmatch(r"layers\.(\d+)\.(\d+)\.(.+)\.(\w+)", name)
    if not match or int(match[1]) not in _MN_LEVEL_STARTS:
        return None
    feature = _MN_LEVEL_STARTS[int(match[1])] + int(match[2])
    inner, param = match[3], match[4]
    if feature == 0:  # the stem: {0: conv, 1: bn}
        stem = {"0": "conv_stem", "1": "bn1"}.get(inner)
        return f"backbone.{stem}.{param}" if stem else None
    stage, index = _stage_of(feature - 1, stage_lengths)
    names = _MN_DS_NAMES if stage == 0 else _MN_IR_NAMES
    module = names.get(inner.removeprefix("conv.")) if inner.startswith("conv.") else None
    if stage < 0 or module is None:
        return None
    return f"backbone.blocks.{stage}.{index}.{module}.{param}"


def _decoder_key(name: str, num_levels: int) -> str | None:
    match = re.fullmatch(r"up_branch\.(\d+)\.0\.adapt\.([01]\.\w+)", name)
    if match:
        return f"decoder.crp.{num_levels - 1 - int(match[1])}.adapt.{match[2]}"
    match = re.fullmatch(r"up_branch\.(\d+)\.0\.(\d+)_outvar_dimred\.([01]\.\w+)", name)
    if match:
        level, stage = num_levels - 1 - int(match[1]), int(match[2]) - 1
        return f"decoder.crp.{level}.stages.{stage}.{match[3]}"
    match = re.fullmatch(r"adapters\.(\d+)\.0\.(weight|bias)", name)
    if match:
        return f"decoder.fuse.{num_levels - 2 - int(match[1])}.{match[2]}"
    match = re.fullmatch(r"final_decoder\.0\.(weight|bias)", name)
    return f"decoder.head.{match[1]}" if match else None


def _stage_lengths(expected: dict[str, Tensor]) -> list[int]:
    """Blocks per timm stage of our backbone, read off its state-dict keys."""
    counts: dict[int, int] = {}
    for key in expected:
        match = re.match(r"backbone\.blocks\.(\d+)\.(\d+)\.", key)
        if match:
            stage, index = int(match[1]), int(match[2])
            counts[stage] = max(counts.get(stage, 0), index + 1)
    return [counts[s] for s in sorted(counts)]


def _stage_of(flat: int, stage_lengths: list[int]) -> tuple[int, int]:
    """``(stage, index)`` of the ``flat``-th block; ``(-1, -1)`` past the end."""
    for stage, length in enumerate(stage_lengths):
        if flat < length:
            return stage, flat
        flat -= length
    return -1, -1


def _fill_batch_counters(out: dict[str, Tensor], expected: dict[str, Tensor]) -> None:
    """Files saved before PyTorch 0.4.1 lack BN ``num_batches_tracked``; it only counts steps."""
    for key, value in expected.items():
        if key.endswith("num_batches_tracked") and key not in out:
            out[key] = torch.zeros_like(value)
