"""The loss registry entries: every built loss maps a mixed UTS/UTSS batch to per-image terms.

A built loss is called as ``loss(log_depth, target, mask, is_uts, image=None)`` and returns
``(per_image_total [B], {term_name: [B]})``: the total is the weighted sum of the terms, and the
trainer logs each term. ``target`` holds depth on rows where ``is_uts`` and disparity elsewhere.
Depth-space losses (L_UTS, SILog, MegaDepth, ILNR, MSGIL) are defined only on UTS rows and give
exactly 0 on the others; disparity-space losses (L_UTSS, MiDaS) see every row, on ``1/depth``
for UTS rows.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from torch import Tensor

from gp2.geometry import log_depth_to_depth
from gp2.losses import leres
from gp2.losses.core import (
    check_inputs,
    check_is_uts,
    disparity_target,
    gp2_terms,
    on_rows,
    prepare,
    reduce_batch,
)
from gp2.losses.gradient import megadepth_gradient_loss
from gp2.losses.midas import midas_terms
from gp2.losses.silog import silog_loss
from gp2.registry import LOSSES

# terms(log_depth, target, mask, is_uts, image) -> {term: [B]}, computing only weighted terms
TermsFn = Callable[[Tensor, Tensor, Tensor, Tensor, "Tensor | None"], dict[str, Tensor]]


class Loss:
    """A named, weighted set of per-image loss terms with the trainer's calling convention.

    The loss owns ``min_valid``: its terms give exactly 0 on images with fewer valid pixels,
    and :meth:`reduce` averages over the images that have at least that many, so a caller
    states the threshold once, when building the loss.
    """

    def __init__(
        self, name: str, terms: TermsFn, weights: Mapping[str, float], min_valid: int, **options
    ):
        self.name, self.weights = name, {k: float(w) for k, w in weights.items() if w != 0}
        self.min_valid = int(min_valid)
        self._terms = terms
        self.config = {"name": name, **options, "min_valid": self.min_valid}

    def __call__(
        self,
        log_depth: Tensor,
        target: Tensor,
        mask: Tensor,
        is_uts: Tensor,
        image: Tensor | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Per-image total ``[B]`` (float32) and the unweighted terms ``{name: [B]}``."""
        check_inputs(log_depth, target, mask, "target")
        is_uts = check_is_uts(is_uts, log_depth.shape[0]).to(log_depth.device)
        with torch.autocast(device_type=log_depth.device.type, enabled=False):
            terms = self._terms(log_depth, target, mask, is_uts, image)
        total = torch.zeros(log_depth.shape[0], device=log_depth.device)
        for key, weight in self.weights.items():
            total = total + weight * terms[key]
        return total, terms

    def reduce(self, per_image: Tensor, mask: Tensor) -> Tensor:
        """The batch loss: mean of ``per_image`` (the total or one term) over the images with
        at least ``min_valid`` valid pixels in ``mask`` (:func:`reduce_batch`)."""
        return reduce_batch(per_image, mask, self.min_valid)

    def __repr__(self) -> str:
        return f"Loss({self.name!r}, weights={self.weights}, min_valid={self.min_valid})"


# --- GP² and its two halves ---------------------------------------------------------------------


def _gp2(name: str, uts_weight: float, utss_weight: float, min_valid: int, eps: float) -> Loss:
    weights = {"uts": uts_weight, "utss": utss_weight}
    active = tuple(k for k, w in weights.items() if w != 0)

    def terms(log_depth, target, mask, is_uts, image):
        return gp2_terms(log_depth, target, mask, is_uts, min_valid, eps, active)

    return Loss(name, terms, weights, min_valid, eps=eps)


@LOSSES.register("gp2")
def build_gp2(
    uts_weight: float = 1.0, utss_weight: float = 1.0, min_valid: int = 10, eps: float = 1e-6
) -> Loss:
    """GP² mixture ``1[UTS] * L_UTS + L_UTSS`` (terms ``uts``, ``utss``)."""
    return _gp2("gp2", uts_weight, utss_weight, min_valid, eps)


@LOSSES.register("uts_only")
def build_uts_only(min_valid: int = 10) -> Loss:
    """L_UTS on UTS rows, 0 on UTSS rows: the UTS-only baseline of the ablation (term ``uts``)."""
    return _gp2("uts_only", 1.0, 0.0, min_valid, 1e-6)


@LOSSES.register("utss_only")
def build_utss_only(min_valid: int = 10, eps: float = 1e-6) -> Loss:
    """L_UTSS on every row, ignoring what UTS rows say about the shift (term ``utss``)."""
    return _gp2("utss_only", 0.0, 1.0, min_valid, eps)


LOSSES.register("uts")(build_uts_only)
LOSSES.register("utss")(build_utss_only)


# --- MiDaS --------------------------------------------------------------------------------------


def _midas(name: str, ssi_weight: float, alpha: float, trim: float, num_scales: int, min_valid):
    def terms(log_depth, target, mask, is_uts, image):
        p = prepare(log_depth, target, mask, is_uts, min_valid)
        scales = num_scales if alpha != 0 else 0
        out = midas_terms(p, disparity_target(p, is_uts), trim, scales)
        return {k: v for k, v in out.items() if (alpha if k == "grad" else ssi_weight) != 0}

    options = {"alpha": alpha, "trim": trim, "num_scales": num_scales}
    return Loss(name, terms, {"ssi": ssi_weight, "grad": alpha}, min_valid, **options)


@LOSSES.register("midas")
def build_midas(alpha: float = 0.5, trim: float = 0.2, num_scales: int = 4, min_valid=10) -> Loss:
    """MiDaS ``L_ssitrim + alpha * L_reg`` in disparity (terms ``ssi``, ``grad``)."""
    return _midas("midas", 1.0, alpha, trim, num_scales, min_valid)


@LOSSES.register("midas_ssi")
def build_midas_ssi(trim: float = 0.2, min_valid: int = 10) -> Loss:
    """MiDaS trimmed SSI alone (term ``ssi``)."""
    return _midas("midas_ssi", 1.0, 0.0, trim, 4, min_valid)


@LOSSES.register("midas_grad")
def build_midas_grad(num_scales: int = 4, min_valid: int = 10) -> Loss:
    """MiDaS gradient matching alone, on median/MAD-normalised disparity (term ``grad``)."""
    return _midas("midas_grad", 0.0, 1.0, 0.2, num_scales, min_valid)


# --- single depth-space losses on UTS rows ------------------------------------------------------


def _uts_rows_loss(name: str, fn: Callable[..., Tensor], options: dict) -> Loss:
    def terms(log_depth, target, mask, is_uts, image):
        return {name: on_rows(fn, is_uts, log_depth, target, mask, **options)}

    return Loss(name, terms, {name: 1.0}, **options)


@LOSSES.register("megadepth_grad")
def build_megadepth_grad(num_scales: int = 4, min_valid: int = 10) -> Loss:
    """MegaDepth multi-scale log-space gradient loss on UTS rows (term ``megadepth_grad``)."""
    options = {"num_scales": num_scales, "min_valid": min_valid}
    return _uts_rows_loss("megadepth_grad", megadepth_gradient_loss, options)


@LOSSES.register("silog")
def build_silog(variance_focus: float = 1.0, min_valid: int = 10) -> Loss:
    """Eigen scale-invariant log loss on UTS rows (term ``silog``); lambda 1 = scale-invariant."""
    options = {"variance_focus": variance_focus, "min_valid": min_valid}
    return _uts_rows_loss("silog", silog_loss, options)


@LOSSES.register("ilnr")
def build_ilnr(trim: float = 0.1, min_valid: int = 10) -> Loss:
    """LeReS ILNR on UTS rows, raw output vs trimmed-normalised depth (term ``ilnr``)."""
    return _uts_rows_loss("ilnr", leres.ilnr_loss, {"trim": trim, "min_valid": min_valid})


@LOSSES.register("msgil")
def build_msgil(num_scales: int = 4, min_valid: int = 10) -> Loss:
    """LeReS MSGIL on UTS rows (term ``msgil``)."""
    options = {"num_scales": num_scales, "min_valid": min_valid}
    return _uts_rows_loss("msgil", leres.msgil_loss, options)


# --- LeReS --------------------------------------------------------------------------------------


def _raw_prediction(log_depth: Tensor, prediction: str) -> Tensor:
    if prediction == "raw":
        return log_depth.float()
    if prediction == "depth":
        return log_depth_to_depth(log_depth.float())
    raise ValueError(f"prediction must be 'raw' or 'depth', got {prediction!r}")


def _leres(
    name: str,
    weights: dict[str, float],
    prediction: str,
    sigma: float,
    num_anchors: int,
    seed: int | None,
    min_valid: int,
) -> Loss:
    _raw_prediction(torch.zeros(()), prediction)  # a bad choice fails when the loss is built
    generators: dict[torch.device, torch.Generator] = {}  # one seeded stream per device

    def generator_for(device: torch.device) -> torch.Generator | None:
        if seed is None:
            return None
        if device not in generators:
            generators[device] = torch.Generator(device).manual_seed(seed)
        return generators[device]

    def terms(log_depth, target, mask, is_uts, image):
        p = _raw_prediction(log_depth, prediction)
        out = {}
        if weights["ilnr"]:
            out["ilnr"] = on_rows(leres.ilnr_loss, is_uts, p, target, mask, min_valid=min_valid)
        if weights["msgil"]:
            out["msgil"] = on_rows(leres.msgil_loss, is_uts, p, target, mask, min_valid=min_valid)
        if weights["ranking"]:
            # Disparity rows rank -p against the disparity: the same depth order.
            signed = torch.where(is_uts.view(-1, 1, 1, 1), p, -p)
            out["ranking"] = leres.edge_ranking_loss(
                signed, target, mask, image, sigma, num_anchors, generator_for(p.device), min_valid
            )
        return out

    options = {"prediction": prediction, "sigma": sigma, "num_anchors": num_anchors, "seed": seed}
    return Loss(name, terms, weights, min_valid, **options)


@LOSSES.register("leres")
def build_leres(
    ilnr_weight: float = 1.0,
    ranking_weight: float = 1.0,
    msgil_weight: float = 0.0,
    prediction: str = "raw",
    sigma: float = 0.03,
    num_anchors: int = 2048,
    seed: int | None = None,
    min_valid: int = 10,
) -> Loss:
    """LeReS depth-branch recipe: ILNR on UTS rows + edge-guided ranking on every row.

    As in LeReS, the depth-regression losses (ILNR, and MSGIL at weight 0.5 in the released
    script, off by default here) apply only to samples with depth and the ranking loss to all.
    ``prediction="raw"`` feeds the model's output itself to the losses (as LeReS: the network
    then emits affine-normalised depth, *not* a log-depth, so evaluate it with the UTSS
    protocol); ``"depth"`` feeds ``exp(log_depth)``. LeReS's auxiliary disparity head (weight
    0.5) needs a second output and is not part of this single-output recipe. Pass the batch's
    ``image`` to the call for RGB-guided edges (else edges come from the log target).
    """
    weights = {"ilnr": ilnr_weight, "ranking": ranking_weight, "msgil": msgil_weight}
    return _leres("leres", weights, prediction, sigma, num_anchors, seed, min_valid)


@LOSSES.register("edge_ranking")
def build_edge_ranking(
    sigma: float = 0.03, num_anchors: int = 2048, seed: int | None = None, min_valid: int = 10
) -> Loss:
    """LeReS edge-guided ranking alone on every row (term ``ranking``), raw output."""
    weights = {"ilnr": 0.0, "ranking": 1.0, "msgil": 0.0}
    return _leres("edge_ranking", weights, "raw", sigma, num_anchors, seed, min_valid)
