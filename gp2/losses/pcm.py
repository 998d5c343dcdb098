"""The point-cloud module's loss: L1 on the two factors a PCM regresses, registered as ``pcm``.

A PCM (``gp2.models.pcm``) maps a normalised depth map and a focal length to ``focal_scale``
(``alpha = f_given / f_true``) and ``shift`` (in normalised-depth units); a training pair
(``gp2.models.pcm.pcm_training_pair``) holds the true factors. Unlike the depth losses, it takes
those ``{name: [B]}`` dicts, not ``[B,1,H,W]`` log-depth maps: ``gp2.losses.NOT_DEPTH_LOSSES``
says so, and the depth contracts skip it.
"""

from __future__ import annotations

from torch import Tensor

from gp2.errors import ConfigError
from gp2.losses.core import reduce_batch
from gp2.registry import LOSSES

FOCAL_LOSS_SPACES = ("linear", "log")


def pcm_loss_terms(
    prediction: dict[str, Tensor], target: dict[str, Tensor], focal_space: str = "linear"
) -> dict[str, Tensor]:
    """Per-sample L1 of each recovered factor, ``{"focal_scale": [B], "shift": [B]}``.

    ``focal_space="linear"`` is the paper's ``|alpha_hat - alpha|``; ``"log"`` is
    ``|log alpha_hat - log alpha|``, which is the relative focal error to first order
    (``f_hat / f = alpha / alpha_hat``): the linear L1 weighs a narrow field of view (small
    ``alpha``) less for the same relative error.
    """
    if focal_space not in FOCAL_LOSS_SPACES:
        raise ValueError(f"focal_space must be one of {FOCAL_LOSS_SPACES}, got {focal_space!r}")
    alpha_hat, alpha = prediction["focal_scale"].float(), target["focal_scale"].float()
    if focal_space == "log":
        alpha_hat, alpha = alpha_hat.log(), alpha.log()
    return {
        "focal_scale": (alpha_hat - alpha).abs(),
        "shift": (prediction["shift"].float() - target["shift"].float()).abs(),
    }


def pcm_loss(
    prediction: dict[str, Tensor], target: dict[str, Tensor], focal_space: str = "linear"
) -> Tensor:
    """Per-sample L1 on both recovered factors, ``[B]`` (the paper's PCM loss by default; see
    :func:`pcm_loss_terms`)."""
    terms = pcm_loss_terms(prediction, target, focal_space)
    return terms["focal_scale"] + terms["shift"]


@LOSSES.register("pcm")
class PcmLoss:
    """``(prediction, pair) -> (per-sample L1 [B], {"focal_scale": [B], "shift": [B]})``, the
    PCM loss split into its two terms (``focal_space``: see :func:`pcm_loss_terms`), with the
    depth losses' batch reduction (samples with fewer than ``min_valid`` valid pixels are left
    out of the mean)."""

    def __init__(self, min_valid: int = 10, focal_space: str = "linear") -> None:
        if focal_space not in FOCAL_LOSS_SPACES:
            raise ConfigError(
                f"loss.options.focal_space: one of {' or '.join(FOCAL_LOSS_SPACES)}, got "
                f"{focal_space!r}"
            )
        self.min_valid = min_valid
        self.focal_space = focal_space

    def __call__(
        self, prediction: dict[str, Tensor], pair: dict[str, Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        terms = pcm_loss_terms(prediction, pair, self.focal_space)
        return terms["focal_scale"] + terms["shift"], terms

    def reduce(self, per_image: Tensor, mask: Tensor) -> Tensor:
        """The mean of ``per_image`` [B] over samples with enough valid pixels in ``mask``."""
        return reduce_batch(per_image, mask, self.min_valid)
