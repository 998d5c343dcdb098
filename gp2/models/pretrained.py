"""Where an encoder's initial weights come from: the ``pretrained`` vocabulary (docs/design.md §5).

``pretrained`` (``model.pretrained`` in a config) is one of:

- ``none`` (or ``None`` / YAML null): random init, on purpose.
- ``imagenet``: the ImageNet-1k weights :data:`IMAGENET_WEIGHTS` records for the encoder's
  timm architecture (for the paper presets, the weights their official counterparts started
  from); for any other architecture, timm's default weights of it when they are ImageNet-1k
  ones (a tag ending in ``in1k``).
- ``timm:<name>.<tag>``: any timm pretrained weights of the encoder's architecture ``<name>``.
- a path to a local weights file in timm's layout (``.pth``, ``.pt``, ``.bin``,
  ``.safetensors``, ``.ckpt``): a value holding a path separator or one of these suffixes.

Anything else is a :class:`~gp2.errors.ConfigError` naming the key and these choices.

Every source ends as one local file that timm's own loader reads
(``timm.create_model(..., pretrained=True, pretrained_cfg_overlay=dict(file=...))``), so hub
weights and a user's file take one path. timm's pretrained config names the hub repository and
file of ``<name>.<tag>``; they are looked up in, or downloaded into, the Hugging Face hub cache
that timm itself uses, so weights timm fetched before are reused, and nothing is fetched twice.
Without network a missing file fails at once (``HF_HUB_OFFLINE=1``: no request at all;
otherwise one metadata request of at most :data:`HUB_PROBE_TIMEOUT_S`, never the hub client's
retries), with the fix on one line. The loaded file's sha256 is the model's ``pretrained_info``.
"""

from __future__ import annotations

import difflib
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import huggingface_hub
import timm
from huggingface_hub.errors import EntryNotFoundError, HfHubHTTPError, LocalEntryNotFoundError
from timm.models._hub import HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME, hf_split
from torch import nn

from gp2.errors import ConfigError
from gp2.provenance import sha256_file

KEY = "model.pretrained"
NONE = "none"
IMAGENET = "imagenet"
TIMM_PREFIX = "timm:"
WEIGHT_SUFFIXES = (".pth", ".pt", ".bin", ".safetensors", ".ckpt")
CHOICES = (
    f"{NONE}, {IMAGENET}, {TIMM_PREFIX}<name>.<tag>, or a weights file path "
    f"({'/'.join(WEIGHT_SUFFIXES)})"
)
# One hub metadata request, no retries: enough for a reachable hub, short for a dead network
# (the hub client's own retries take ~45 s to give up on an unknown host).
HUB_PROBE_TIMEOUT_S = 5.0
_MAX_SHOWN = 120  # characters of a user value or an upstream message shown in an error

# What ``imagenet`` means per timm architecture: ``<name>.<tag>`` of timm's pretrained weights.
IMAGENET_WEIGHTS = {
    # Official Lite0-LRN: geffnet 0.9.8 tf_efficientnet_lite0(pretrained=True), the file
    # tf_efficientnet_lite0-0aa007d2.pth, which is this tag's own source url.
    "tf_efficientnet_lite0": "tf_efficientnet_lite0.in1k",
    # Official B0-B5-LRN: segmentation_models_pytorch 0.1.0 get_encoder("efficientnet-bN",
    # weights="imagenet"), i.e. efficientnet-pytorch 0.6.3's files (efficientnet-b5-b6417697.pth
    # ...), ported from TF's AutoAugment checkpoints, as these timm tags are.
    **{f"tf_efficientnet_b{i}": f"tf_efficientnet_b{i}.aa_in1k" for i in range(6)},
    # Official MobileNetV2-LRN started from torchvision's mobilenet_v2-b0353104.pth, which timm
    # does not carry: this is timm's own ImageNet training of the same network, not a match.
    "mobilenetv2_100": "mobilenetv2_100.ra_in1k",
    # LeReS: torchvision's resnext101_32x8d-8ba56ff5.pth, this tag's source.
    "resnext101_32x8d": "resnext101_32x8d.tv_in1k",
    # The timm_lrn presets (no official counterpart): ImageNet-1k-only weights, as the paper's.
    "convnext_tiny": "convnext_tiny.fb_in1k",
    "resnet50": "resnet50.a1_in1k",
    "regnetx_032": "regnetx_032.tv2_in1k",
    "tf_efficientnetv2_s": "tf_efficientnetv2_s.in1k",
}


@dataclass(frozen=True)
class EncoderWeights:
    """Initial weights of one timm encoder, resolved to a local file.

    ``source`` says what was asked for (``timm:<name>.<tag>`` or the file's absolute path);
    ``pretrained_tag`` is the timm ``<name>.<tag>`` whose pretrained config timm applies while
    loading (its key filters), or None for a user's file (the architecture's default config).
    """

    file: Path
    source: str
    pretrained_tag: str | None

    def info(self) -> dict[str, str]:
        """``{"source": ..., "sha256": ...}`` as a model's ``pretrained_info``."""
        return {"source": self.source, "sha256": sha256_file(self.file)}


def wants_weights(pretrained: str | os.PathLike | None) -> bool:
    """Whether ``pretrained`` asks for any weights (a :class:`ConfigError` if it is no choice)."""
    return _parse(pretrained) is not None


def resolve_encoder_weights(
    pretrained: str | os.PathLike | None, timm_name: str
) -> EncoderWeights | None:
    """The weights file ``pretrained`` names for the timm architecture ``timm_name``.

    Args:
        pretrained: a value of the vocabulary above.
        timm_name: the encoder's timm architecture (no tag), e.g. ``"tf_efficientnet_lite0"``.

    Returns None for ``none``. Raises :class:`ConfigError` for a value that fits no choice or
    not this encoder, and when hub weights are neither cached nor reachable;
    ``FileNotFoundError`` for a local file that does not exist.
    """
    parsed = _parse(pretrained)
    if parsed is None:
        return None
    if isinstance(parsed, Path):
        parsed = parsed.expanduser()
        if not parsed.is_file():
            raise FileNotFoundError(
                f"{KEY}: weights file {_cap(str(parsed))} does not exist; save the timm "
                f"'{timm_name}' state dict (.pth or .safetensors) there, or set {KEY}={NONE}"
            )
        path = parsed.resolve()
        return EncoderWeights(path, str(path), None)
    name_tag = asked_timm_weights(pretrained, timm_name)
    _check_tag(name_tag, timm_name, str(pretrained))
    return EncoderWeights(
        fetch_timm_weights(name_tag, str(pretrained)), f"timm:{name_tag}", name_tag
    )


def asked_timm_weights(pretrained: str | os.PathLike | None, timm_name: str) -> str | None:
    """The timm ``<name>.<tag>`` that ``pretrained`` names for ``timm_name`` (``imagenet`` or
    ``timm:...``, unchecked), or None (random init, a local file)."""
    parsed = _parse(pretrained)
    if parsed is None or isinstance(parsed, Path):
        return None
    return imagenet_weights(timm_name) if parsed == IMAGENET else parsed


def create_timm_model(
    timm_name: str, pretrained: str | os.PathLike | None = None, **timm_kwargs: Any
) -> tuple[nn.Module, dict[str, str] | None]:
    """``timm.create_model(timm_name, **timm_kwargs)`` with the weights ``pretrained`` names.

    Returns the model and its ``pretrained_info`` (None for random init). Loading prints one
    line naming the source and its sha256.
    """
    weights = resolve_encoder_weights(pretrained, timm_name)
    if weights is None:
        return timm.create_model(timm_name, pretrained=False, **timm_kwargs), None
    try:
        model = timm.create_model(
            weights.pretrained_tag or timm_name,
            pretrained=True,
            pretrained_cfg_overlay=dict(file=str(weights.file)),
            **timm_kwargs,
        )
    except (RuntimeError, KeyError, ValueError, pickle.UnpicklingError, EOFError) as err:
        reason = _reason(err)
        raise ValueError(
            f"{KEY}: {_cap(str(weights.file))} does not fit timm '{timm_name}' ({reason}); give "
            f"a state dict of that architecture, or set {KEY}={NONE}"
        ) from None
    info = weights.info()
    print(f"{timm_name}: initial weights {info['source']} (sha256 {info['sha256']})")
    return model, info


def fetch_timm_weights(name_tag: str, asked: str | None = None) -> Path:
    """The local file of timm's pretrained weights ``<name>.<tag>``: from the hub cache, else
    downloaded into it (see the module docstring for the offline behaviour)."""
    asked = asked or f"{TIMM_PREFIX}{name_tag}"
    cfg = timm.models.get_pretrained_cfg(name_tag)
    if cfg is None or not cfg.hf_hub_id:
        raise ConfigError(
            f"{KEY}={asked}: timm has no hub copy of {name_tag}; download its weights yourself "
            f"and set {KEY}=/path/to/{name_tag}.pth"
        )
    repo_id, revision = hf_split(cfg.hf_hub_id)
    filenames = (
        [cfg.hf_hub_filename] if cfg.hf_hub_filename else [HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME]
    )
    for filename in filenames:
        cached = huggingface_hub.try_to_load_from_cache(repo_id, filename, revision=revision)
        if isinstance(cached, str):
            return Path(cached)
    filename = _reachable_file(repo_id, revision, filenames, name_tag, asked)
    try:
        return Path(huggingface_hub.hf_hub_download(repo_id, filename, revision=revision))
    except Exception as err:  # the network went away mid-download, a full disk, ...
        raise _offline_error(name_tag, asked, _reason(err)) from None


def imagenet_weights(timm_name: str) -> str:
    """What ``imagenet`` means for the timm architecture ``timm_name`` (``"<name>.<tag>"``):
    its :data:`IMAGENET_WEIGHTS` entry, else timm's default tag when it is an ImageNet-1k one.
    A :class:`ConfigError` when there is none (e.g. DINOv2, whose weights are LVD-142M ones)."""
    if timm_name in IMAGENET_WEIGHTS:
        return IMAGENET_WEIGHTS[timm_name]
    tags = pretrained_tags(timm_name)
    if tags and tags[0].endswith("in1k"):
        return tags[0]
    known = ", ".join(f"{TIMM_PREFIX}{t}" for t in tags[:4]) or "none in timm"
    raise ConfigError(
        f"{KEY}={IMAGENET}: '{timm_name}' has no ImageNet-1k weights to start from; name its "
        f"weights ({known}), a local file, or set {KEY}={NONE}"
    )


def pretrained_tags(timm_name: str) -> list[str]:
    """Every timm pretrained ``<name>.<tag>`` of the architecture, timm's default first."""
    default = timm.models.get_pretrained_cfg(timm_name)
    tags = [t for t in timm.list_pretrained(timm_name) if t.partition(".")[0] == timm_name]
    first = f"{timm_name}.{default.tag}" if default is not None and default.tag else None
    return sorted(tags, key=lambda t: t != first)


# --- internals -------------------------------------------------------------------------------


def _parse(pretrained: str | os.PathLike | None) -> str | Path | None:
    """None (random init), ``"imagenet"``, a timm ``"<name>.<tag>"`` or a local path."""
    if pretrained is None:
        return None
    if isinstance(pretrained, os.PathLike):
        return Path(pretrained)
    if not isinstance(pretrained, str):
        raise ConfigError(f"{KEY} must be a string ({CHOICES}), got {type(pretrained).__name__}")
    value = pretrained.strip()
    if value == NONE:
        return None
    if value == IMAGENET:
        return IMAGENET
    if value.startswith(TIMM_PREFIX):
        name_tag = value.removeprefix(TIMM_PREFIX)
        if name_tag.count(".") != 1 or not all(name_tag.split(".")):
            raise ConfigError(
                f"{KEY}={_cap(value)}: write timm weights as {TIMM_PREFIX}<name>.<tag>, e.g. "
                f"{TIMM_PREFIX}tf_efficientnet_lite0.in1k (timm.list_pretrained() lists them)"
            )
        return name_tag
    if any(sep in value for sep in ("/", "\\")) or value.lower().endswith(WEIGHT_SUFFIXES):
        return Path(value)
    close = difflib.get_close_matches(value, [NONE, IMAGENET], n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"{KEY}={_cap(value)} is not one of: {CHOICES}.{hint}")


def _check_tag(name_tag: str, timm_name: str, asked: str) -> None:
    arch = name_tag.partition(".")[0]
    if arch != timm_name:
        raise ConfigError(
            f"{KEY}={_cap(asked)}: those are weights of '{arch}', but this encoder is "
            f"'{timm_name}'; use {TIMM_PREFIX}{timm_name}.<tag>"
        )
    tags = pretrained_tags(timm_name)
    if name_tag not in tags:
        close = difflib.get_close_matches(name_tag, tags, n=1)
        hint = f" Did you mean {TIMM_PREFIX}{close[0]}?" if close else ""
        raise ConfigError(
            f"{KEY}={_cap(asked)}: timm has no pretrained weights {name_tag}.{hint} Known: "
            f"{', '.join(TIMM_PREFIX + t for t in tags[:6]) or 'none'}"
        )


def _reachable_file(
    repo_id: str, revision: str | None, filenames: list[str], name_tag: str, asked: str
) -> str:
    """The first of ``filenames`` the hub has, after one short request each; a
    :class:`ConfigError` with the offline fix when the hub cannot be reached."""
    reason = "HF_HUB_OFFLINE is set"
    if not huggingface_hub.constants.is_offline_mode():
        for filename in filenames:
            url = huggingface_hub.hf_hub_url(repo_id, filename, revision=revision)
            try:
                huggingface_hub.get_hf_file_metadata(url, timeout=HUB_PROBE_TIMEOUT_S)
                return filename
            except LocalEntryNotFoundError as err:  # the client gave up on the connection
                reason = _reason(err)
                break
            except EntryNotFoundError:
                continue
            except HfHubHTTPError as err:
                reason = f"the hub answered {_reason(err)}"
                break
            except Exception as err:  # any transport failure: DNS, refused, timeout, proxy
                reason = _reason(err)
                break
        else:
            reason = f"the hub repository {repo_id} has none of {filenames}"
    raise _offline_error(name_tag, asked, reason)


def _offline_error(name_tag: str, asked: str, reason: str) -> ConfigError:
    cache = huggingface_hub.constants.HF_HUB_CACHE
    return ConfigError(
        f"{KEY}={_cap(asked)}: timm weights {name_tag} are not in the hub cache ({cache}) and "
        f"cannot be fetched ({reason}); point {KEY} at a local weights file "
        f"({KEY}=/path/to/{name_tag}.safetensors) or train from scratch on purpose with "
        f"{KEY}={NONE}"
    )


def _reason(err: BaseException) -> str:
    return _cap(" ".join(f"{type(err).__name__}: {err}".split()))


def _cap(text: str) -> str:
    return text if len(text) <= _MAX_SHOWN else text[: _MAX_SHOWN - 3] + "..."
