"""``predict``: depth (up to scale) for an image of any size, the GP² inference recipe.

The shorter side is resized to ``short_side`` (384) and both sides rounded to a multiple of 32
(aspect kept as well as the rounding allows), the model runs in inference mode, and its log-depth
is upsampled bilinearly back to the input size in log space, as the official evaluation does.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections import OrderedDict
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gp2.geometry import log_depth_to_depth, unproject
from gp2.models.lrn import input_multiple

# The largest network input (h * w) run without being asked: 2 Mpx (1024 x 2048, 384 x 5461).
# B5-LRN in inference needs ~1 kB per input pixel on top of its 0.8 GB of weights (peak RSS on
# CPU, measured at 0.26 and 0.59 Mpx), so about 3 GB here; an extreme aspect ratio (2 x 3000 ->
# 384 x 576000) would need over 200 GB.
DEFAULT_MAX_PIXELS = 2**21
# Float images are taken as [0, 1]; this much over 1 is rounding, more is a 0..255 image.
FLOAT_RANGE_SLACK = 1e-3


def check_network_size(
    image_size: tuple[int, int], size: tuple[int, int], max_pixels: int | None
) -> None:
    """``ValueError`` when the network input ``size`` of an ``image_size`` image exceeds
    ``max_pixels`` (``None``: no cap)."""
    if max_pixels is not None and size[0] * size[1] > max_pixels:
        raise ValueError(
            f"a {image_size[0]}x{image_size[1]} image needs a {size[0]}x{size[1]} network input "
            f"({size[0] * size[1]} px), above max_pixels={max_pixels}; crop or resize it, use a "
            f"smaller short_side, or raise max_pixels"
        )


def network_input_size(
    height: int, width: int, short_side: int = 384, multiple: int = 32
) -> tuple[int, int]:
    """``(h, w)`` the network sees, the official GP² rounding (docs/design.md §5).

    The shorter side becomes ``short_side``, the other ``short_side / short * long``; then each
    side is ``round(x / multiple) * multiple`` with Python's ``round`` (half to even, as the
    official code: 112x154 -> 384x512) and at least one ``multiple``. Squares become
    ``short_side`` x ``short_side`` (for a ``short_side`` that is a multiple of ``multiple``).
    """
    if min(height, width) <= 0:
        raise ValueError(f"image is empty ({height}x{width}); both sides must be > 0")
    if short_side <= 0 or multiple <= 0:
        raise ValueError(f"short_side ({short_side}) and multiple ({multiple}) must be > 0")
    scale = short_side / min(height, width)
    h, w = (max(multiple, round(s * scale / multiple) * multiple) for s in (height, width))
    return h, w


def predict(
    model: nn.Module,
    image_rgb: np.ndarray | Tensor,
    intrinsics: np.ndarray | Tensor | None = None,
    *,
    short_side: int = 384,
    multiple: int | None = None,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
    too_large: Literal["refuse", "downscale"] = "refuse",
) -> dict[str, Tensor]:
    """Predict depth for one image ``[H,W,3]``/``[3,H,W]`` or a batch ``[B,3,H,W]``, any H, W.

    Args:
        model: a gp2 model (``output_space == "log_depth"``); run on its own device.
        image_rgb: RGB, uint8 in [0,255] or float in [0,1]; numpy ``[H,W,3]`` or a tensor
            ``[3,H,W]`` / ``[B,3,H,W]``.
        intrinsics: ``[3,3]`` (or ``[B,3,3]``) in pixels of *this* image; adds ``points``.
        short_side, multiple: the network resolution (see :func:`network_input_size`);
            ``multiple`` defaults to the model's input stride (``input_multiple``: 32, or a
            ViT's patch size).
        max_pixels: cap on the network input's pixels (``None``: none); above it the image is
            refused (``too_large="refuse"``, a ``ValueError``) or ``"downscale"``: run at the
            largest ``short_side`` that fits, with a warning.

    Returns:
        ``log_depth`` and ``depth`` (up to one unknown scale per image), float32 on CPU, ``[H,W]``
        for one image or ``[B,1,H,W]`` for a batch; with intrinsics, ``points`` ``[H,W,3]`` /
        ``[B,H,W,3]`` (x right, y down, z forward, in the units of ``depth``).
    """
    if getattr(model, "output_space", None) != "log_depth":
        raise ValueError("predict expects a model whose output_space is 'log_depth'")
    image, batched = _as_batch(image_rgb)
    device = next(model.parameters()).device
    height, width = image.shape[-2:]
    multiple = input_multiple(model) if multiple is None else multiple
    size = network_input_size(height, width, short_side, multiple)
    if too_large == "downscale" and max_pixels is not None and size[0] * size[1] > max_pixels:
        fitting = math.sqrt(max_pixels / (size[0] * size[1])) * short_side
        short_side = max(multiple, int(fitting) // multiple * multiple)
        size = network_input_size(height, width, short_side, multiple)
        warnings.warn(
            f"a {height}x{width} image is run at short_side={short_side} ({size[0]}x{size[1]}) "
            f"to stay within max_pixels={max_pixels}",
            stacklevel=2,
        )
    check_network_size((height, width), size, max_pixels)
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            x = F.interpolate(image.to(device), size=size, mode="bilinear", align_corners=False)
            # Bilinear resizing overshoots [0, 1] a little at edges; the range was checked.
            log_depth = model(x.clamp(0.0, 1.0)).float()
            log_depth = F.interpolate(
                log_depth, size=(height, width), mode="bilinear", align_corners=False
            )
    finally:
        model.train(was_training)
    log_depth = log_depth.cpu()
    out = {"log_depth": log_depth, "depth": log_depth_to_depth(log_depth)}
    if intrinsics is not None:
        k = torch.as_tensor(intrinsics, dtype=torch.float32)
        out["points"] = unproject(out["depth"], k if k.ndim == 3 else k.expand(len(image), 3, 3))
    if not batched:
        out = {key: value[0, 0] if key != "points" else value[0] for key, value in out.items()}
    return out


def _as_batch(image_rgb: np.ndarray | Tensor) -> tuple[Tensor, bool]:
    """``[B,3,H,W]`` float32 in [0,1] and whether the input was batched."""
    if isinstance(image_rgb, np.ndarray):
        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
            raise ValueError(f"numpy image must be [H,W,3] RGB, got {image_rgb.shape}")
        image = torch.from_numpy(np.ascontiguousarray(image_rgb)).permute(2, 0, 1)
    elif isinstance(image_rgb, Tensor):
        image = image_rgb
    else:
        raise TypeError(f"image must be a numpy array or a tensor, got {type(image_rgb)}")
    batched = image.ndim == 4
    if not batched:
        image = image[None]
    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image must be [3,H,W] or [B,3,H,W] RGB, got {tuple(image_rgb.shape)}")
    if image.shape[0] == 0 or min(image.shape[-2:]) == 0:
        raise ValueError(f"image is empty: shape {tuple(image_rgb.shape)}")
    if image.dtype == torch.uint8:
        return image.float() / 255.0, batched
    if not image.is_floating_point():
        raise TypeError(f"image dtype must be uint8 or float, got {image.dtype}")
    image = image.float()
    low, high = float(image.min()), float(image.max())
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError("image holds NaN or inf values")
    if low < -FLOAT_RANGE_SLACK or high > 1.0 + FLOAT_RANGE_SLACK:
        raise ValueError(
            f"a float image must be RGB in [0, 1], this one spans [{low:g}, {high:g}]; pass "
            f"uint8 for 0..255 values (or divide by 255)"
        )
    return image, batched


def inference_layout(model: nn.Module) -> bool:
    """Whether ``model`` infers fastest on channels_last (NHWC) activations: yes unless one of
    its modules asks for NCHW with ``fast_layout = "nchw"`` (the LeReS decoder, whose fast path
    runs Winograd convs, NCHW only). The one rule of both inference paths: :func:`build_model`'s
    eager default and :func:`optimize_for_inference`'s layout.

    Measured on the eager module at 384x384, batch 1, 1 CPU thread
    (docs/results/latency_layout.json, latency_layout_leres.json): NHWC is 1.3-2.1x faster for
    Lite0-LRN, B5-LRN and unet_small (depthwise convs, 5x5 max-pools, the U-Net's narrow 3x3
    convs) and no faster for LeReS (0.99x: ResNeXt's grouped convs). GPUs were not measured;
    the same rule applies there.
    """
    return not any(getattr(m, "fast_layout", None) == "nchw" for m in model.modules())


def use_inference_layout(model: nn.Module) -> nn.Module:
    """``model`` with its layout switch (``model.channels_last``, where it has one) set to
    :func:`inference_layout`; returned for chaining. Only the activations' layout changes:
    outputs agree with NCHW to float rounding (max abs diff in docs/results/latency.json)."""
    if hasattr(model, "channels_last"):
        model.channels_last = inference_layout(model)
    return model


def optimize_for_inference(
    model: nn.Module, channels_last: bool | None = None, frozen_graph: bool | None = None
) -> nn.Module:
    """An eval-mode copy of ``model`` for inference only, the library's fast path. Same outputs
    up to float rounding (LeReS: < 1e-4 in log-depth, see below). Do not train the copy.

    - BN is folded into the conv before it, where a ``Conv2d`` child is registered directly before
      a ``BatchNorm2d`` child of the same module (timm EfficientNet/ResNet blocks, gp2
      ``ConvBN``/``ConvBNAct``, the LeReS decoder); timm's ``BatchNormAct2d`` keeps its activation.
    - Layout: ``channels_last`` (NHWC weights and activations) unless ``channels_last=False`` or,
      by default (``None``), :func:`inference_layout` says NCHW (a submodule asks for it with
      ``fast_layout = "nchw"``, as the LeReS decoder does).
    - In NCHW, every dense 3x3 stride-1 conv becomes a :class:`WinogradConv2d`: on CPU maps of at
      least ``WINOGRAD_MIN_PIXELS`` (48x48) it runs NNPACK's Winograd kernels, ~2.5x faster than
      oneDNN's direct convolution for LeReS's 256-channel decoder convs at 1 thread. Winograd rounds
      differently (~5e-5 relative per conv); the LeReS test bounds the end-to-end difference.
    - Graph: ``frozen_graph=True`` wraps the result in a :class:`FrozenGraph` (TorchScript
      freeze + ``optimize_for_inference``, built per input shape on first use); by default
      (``None``) only the innermost depth network (a module with ``output_space``) that has or
      holds a submodule with ``fast_graph = "frozen"`` is wrapped, as the LeReS decoder and the
      Lite0 preset ask (for LeReS + PCM: its depth network, the PCM stays eager).

    The options measured against this one (TorchScript freeze, oneDNN fusion, ``torch.compile``,
    bf16, mkldnn tensors) are in ``docs/results/leres_fast_options.json``.
    """
    fast = copy.deepcopy(model).eval()
    if channels_last is None:
        channels_last = inference_layout(fast)
    with torch.no_grad():
        _fold_batchnorm(fast)
    if channels_last:
        fast = fast.to(memory_format=torch.channels_last)
    else:
        _use_winograd(fast)
    if hasattr(fast, "channels_last"):
        fast.channels_last = channels_last
    if frozen_graph is None:
        return _freeze_where_asked(fast)
    return FrozenGraph(fast) if frozen_graph else fast


# Frozen graphs a FrozenGraph keeps (least recently used dropped first): each holds its own
# prepacked copy of the weights (LeReS: ~0.5 GB).
MAX_FROZEN_GRAPHS = 2


class FrozenGraph(nn.Module):
    """``module`` (inference only) run as a traced, frozen, ``torch.jit.optimize_for_inference``
    TorchScript graph: one graph per input (shape, dtype, device), built on the first call with
    it; ``build_seconds`` records each build (``"1x3x384x384"`` -> s).

    Why per shape: a trace keeps the Python decisions taken on the traced input as constants
    (:class:`WinogradConv2d`'s map-size rule), so a graph traced at one size gives right outputs
    at another (tested) but not necessarily the fast kernels. Attributes of ``module``
    (``output_space``, ``config``, ``mean`` ...) and its parameters read through the wrapper. In
    training mode or with gradients enabled it runs ``module`` itself (a frozen graph has no
    autograd).
    """

    def __init__(self, module: nn.Module, max_graphs: int = MAX_FROZEN_GRAPHS):
        super().__init__()
        if max_graphs < 1:
            raise ValueError(f"max_graphs must be >= 1, got {max_graphs}")
        self.module = module
        self.max_graphs = max_graphs
        self.build_seconds: dict[str, float] = {}
        self._graphs: OrderedDict[tuple, torch.jit.ScriptModule] = OrderedDict()
        self.train(module.training)

    def __getattr__(self, name: str) -> Any:
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(super().__getattr__("module"), name)

    def forward(self, x: Tensor) -> Tensor:
        if self.training or torch.is_grad_enabled():
            return self.module(x)
        key = (tuple(x.shape), x.dtype, x.device)
        if key in self._graphs:
            self._graphs.move_to_end(key)
        else:
            self._graphs[key] = self._build(x)
            while len(self._graphs) > self.max_graphs:
                self._graphs.popitem(last=False)
        return self._graphs[key](x)

    def _build(self, x: Tensor) -> torch.jit.ScriptModule:
        start = time.perf_counter()
        # Tracing needs normal tensors: under inference_mode, trace a normal copy of the input.
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            # TorchScript's deprecation notices, and TracerWarnings for the shape checks and the
            # Winograd rule, which the per-shape graphs make constants on purpose.
            warnings.simplefilter("ignore")
            example = x.clone()
            traced = torch.jit.trace(self.module, example, check_trace=False)
            graph = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
        self.build_seconds["x".join(map(str, x.shape))] = time.perf_counter() - start
        return graph


def frozen_build_seconds(model: nn.Module) -> dict[str, float]:
    """Seconds each :class:`FrozenGraph` in ``model`` spent building graphs, per input shape."""
    out: dict[str, float] = {}
    for module in model.modules():
        if isinstance(module, FrozenGraph):
            out.update(module.build_seconds)
    return out


def _freeze_where_asked(module: nn.Module) -> nn.Module:
    """``module`` with the innermost depth networks that make or hold a ``fast_graph =
    "frozen"`` request wrapped in :class:`FrozenGraph`."""
    wrapped = False
    for name, child in list(module.named_children()):
        new = _freeze_where_asked(child)
        if new is not child:
            setattr(module, name, new)
        wrapped = wrapped or any(isinstance(m, FrozenGraph) for m in new.modules())
    asks = any(getattr(m, "fast_graph", None) == "frozen" for m in module.modules())
    if not wrapped and asks and hasattr(module, "output_space"):
        return FrozenGraph(module)
    return module


def _fold_batchnorm(module: nn.Module) -> None:
    previous = None
    for name, child in list(module.named_children()):
        if _foldable(previous, child):
            _fold_into(previous, child)
            setattr(module, name, _activation_of(child))
        else:
            _fold_batchnorm(child)
        previous = getattr(module, name)


def _foldable(conv: nn.Module | None, bn: nn.Module) -> bool:
    return (
        isinstance(conv, nn.Conv2d)
        and isinstance(bn, nn.BatchNorm2d)
        and bn.track_running_stats
        and bn.num_features == conv.out_channels
    )


def _fold_into(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> None:
    """``bn(conv(x)) == conv'(x)`` with ``w' = w * g / sqrt(v + eps)``, ``b' = (b - m) * g /
    sqrt(v + eps) + beta``."""
    gain = bn.running_var.add(bn.eps).rsqrt()
    if bn.affine:
        gain = gain * bn.weight
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    new_bias = (bias - bn.running_mean) * gain + (bn.bias if bn.affine else 0.0)
    conv.weight.mul_(gain.view(-1, 1, 1, 1).to(conv.weight.dtype))
    conv.bias = nn.Parameter(new_bias.to(conv.weight.dtype))


def _activation_of(bn: nn.Module) -> nn.Module:
    """What is left of a BN module once its affine part is folded: timm's BatchNormAct2d keeps
    its (drop, act) tail, a plain BN becomes the identity."""
    act, drop = getattr(bn, "act", None), getattr(bn, "drop", None)
    if act is None:
        return nn.Identity()
    return nn.Sequential(drop, act) if drop is not None else act


# Where NNPACK's Winograd 3x3 conv beats oneDNN's direct one on CPU at 1 thread (LeReS decoder
# shapes, CPU time): 2.3-2.8x on 48x48 to 192x192 maps; 0.9-1.2x at 24x24; 0.5-0.6x at 12x12, where
# the per-call kernel transform dominates; 0.7x for the 128 -> 1 head conv (one output channel).
WINOGRAD_MIN_PIXELS = 48 * 48
WINOGRAD_MIN_OUT_CHANNELS = 16


class WinogradConv2d(nn.Module):
    """A dense 3x3 stride-1 ``Conv2d`` (same weights) run by NNPACK's Winograd kernels on CPU
    maps of at least ``min_pixels`` and by ``conv`` itself otherwise (small maps, GPU, no NNPACK).
    Inference only: the NNPACK call has no autograd path worth training through."""

    def __init__(self, conv: nn.Conv2d, min_pixels: int = WINOGRAD_MIN_PIXELS):
        super().__init__()
        if not winograd_applies(conv):
            raise ValueError(f"WinogradConv2d needs a dense 3x3 stride-1 conv, got {conv}")
        self.conv = conv
        self.min_pixels = min_pixels

    def forward(self, x: Tensor) -> Tensor:
        # is_available() also initialises NNPACK, without which its conv call fails.
        small = x.shape[-2] * x.shape[-1] < self.min_pixels
        if small or x.device.type != "cpu" or not torch.backends.nnpack.is_available():
            return self.conv(x)
        padding = list(self.conv.padding)
        return torch._nnpack_spatial_convolution(
            x.contiguous(), self.conv.weight, self.conv.bias, padding, [1, 1]
        )


def winograd_applies(conv: nn.Module) -> bool:
    """Whether ``conv`` is a conv NNPACK's Winograd path computes and speeds up: dense, 3x3,
    stride 1, no dilation, zero padding below the kernel size, float32, ``>= 16`` outputs."""
    return (
        isinstance(conv, nn.Conv2d)
        and conv.kernel_size == (3, 3)
        and conv.stride == (1, 1)
        and conv.dilation == (1, 1)
        and conv.groups == 1
        and conv.out_channels >= WINOGRAD_MIN_OUT_CHANNELS
        and conv.padding_mode == "zeros"
        and isinstance(conv.padding, tuple)
        and max(conv.padding) < 3
        and conv.weight.dtype == torch.float32
    )


def _use_winograd(module: nn.Module) -> None:
    if not torch.backends.nnpack.is_available():
        return
    for name, child in list(module.named_children()):
        if winograd_applies(child):
            setattr(module, name, WinogradConv2d(child))
        else:
            _use_winograd(child)
