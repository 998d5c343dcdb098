"""Training tasks: what one training step optimises and how a run is validated (docs/design.md §7).

The :class:`~gp2.engine.trainer.Trainer` owns everything a run shares whatever it learns: the
data stream, the optimizer and schedule, precision, checkpoints, exact resume, logging. A task,
chosen by ``task.name`` in the config (:data:`TASKS`), owns the rest:

- ``build_model()`` and ``build_loss()`` (the loss has ``reduce(per_image, mask)``, the batch
  mean over the images with enough valid pixels);
- ``forward(model, loss_fn, batch, image, target, mask, is_uts, autocast)`` -> ``(per_image [B],
  {term: [B]}, outputs)``: the network under ``autocast`` and the loss in float32. Keys a task
  needs beyond the four tensors (intrinsics) it reads from ``batch`` itself;
- ``validate(model, eval_sets, device)`` -> ``{set: {section: {metric: value}}}``, the shape
  ``eval.best_metric = "<section>/<metric>"`` reads, and ``check_config()`` for the keys only it
  understands.

``depth`` is the depth network trained by the depth losses (§3). ``pcm`` trains the LeReS
point-cloud module (§5) on clouds unprojected from true depth with a perturbed focal and shift
(``gp2.models.pcm.pcm_training_pair``), validated by ``gp2.evaluation.pcm_eval``.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn
from torch.utils.data import Dataset

from gp2.errors import ConfigError, TrainingError, capped
from gp2.evaluation import evaluate_model
from gp2.evaluation.metrics import DEPTH_METRICS, POINT_METRICS
from gp2.evaluation.pcm_eval import PCM_EVAL_SEED, evaluate_pcm_on_dataset
from gp2.evaluation.protocols import get_protocol
from gp2.losses import build_loss
from gp2.models import build_model
from gp2.models.pcm import PCM_NAME, build_pcm, pcm_training_pair
from gp2.models.pretrained import wants_weights
from gp2.registry import Registry
from gp2.structures import Alignment, Batch, TargetKind

if TYPE_CHECKING:
    from gp2.config import Config

TASKS: Registry[type[Task]] = Registry("task")
Autocast = Callable[[], AbstractContextManager]


class Task:
    """The interface (see the module docstring); ``cfg`` is the whole run's config."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.options = dict(cfg.task.options)

    def check_config(self) -> None:
        raise NotImplementedError

    def build_model(self) -> nn.Module:
        raise NotImplementedError

    def build_loss(self) -> Any:
        raise NotImplementedError

    def forward(
        self, model: nn.Module, loss_fn: Any, batch: Batch, image: Tensor, target: Tensor,
        mask: Tensor, is_uts: Tensor, autocast: Autocast,
    ) -> tuple[Tensor, dict[str, Tensor], dict[str, Tensor]]:  # fmt: skip
        raise NotImplementedError

    def validate(
        self, model: nn.Module, eval_sets: dict[str, Dataset], device: torch.device
    ) -> dict[str, Any]:
        raise NotImplementedError

    def eval_sections(self, result: dict[str, Any]) -> list[str]:
        """The names of the sections of one eval set's result whose ``{metric: value}`` the
        logs show (as ``eval/<set>/<section>/<metric>``)."""
        return [section for section, values in result.items() if isinstance(values, dict)]


@TASKS.register("depth")
class DepthTask(Task):
    """A depth network ``image -> log_depth`` trained by a registered depth loss (§3)."""

    def check_config(self) -> None:
        if self.options:
            raise ConfigError(
                f"task.options: the depth task takes none, got {capped(self.options)}"
            )
        cfg, points = self.cfg, False
        alignment, _, metric = cfg.eval.best_metric.partition("/")
        if alignment not in {a.value for a in Alignment} or not metric:
            raise ConfigError(
                f"eval.best_metric {cfg.eval.best_metric!r} must be scale/<metric> or "
                f"scale_shift/<metric>"
            )
        for i, spec in enumerate(cfg.eval.sets):
            try:
                points |= get_protocol(spec.protocol or spec.name).points
            except KeyError as err:
                raise ConfigError(f"eval.sets.{i}.protocol: {err.args[0]}") from None
        known = DEPTH_METRICS + (POINT_METRICS if points else ())
        if cfg.eval.sets and metric not in known:
            close = difflib.get_close_matches(metric, known, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"eval.best_metric {cfg.eval.best_metric!r}: no eval set reports {metric!r}."
                f"{hint} Known: {', '.join(known)}"
            )

    def build_model(self) -> nn.Module:
        model = self.cfg.model
        return build_model(model.name, pretrained=model.pretrained, **model.options)

    def build_loss(self) -> Any:
        loss = self.cfg.loss
        return build_loss(loss.name, **{"min_valid": loss.min_valid, **loss.options})

    def forward(self, model, loss_fn, batch, image, target, mask, is_uts, autocast):
        with autocast():
            log_depth = model(image)
        # Losses run in fp32: log-depth residuals are small next to the values themselves.
        # The image guides the edge-aware terms (LeReS ranking); the others ignore it.
        per_image, terms = loss_fn(log_depth.float(), target, mask, is_uts, image=image)
        return per_image, terms, {"log_depth": log_depth}

    def validate(self, model, eval_sets, device):
        cfg = self.cfg.eval
        return {
            name: evaluate_model(
                model,
                dataset,
                spec.protocol,
                device=str(device),
                batch_size=cfg.batch_size,
                progress=False,
                max_samples=spec.max_samples,
                short_side=cfg.short_side,
            )  # fmt: skip
            for spec, (name, dataset) in zip(cfg.sets, eval_sets.items())
        }

    def eval_sections(self, result: dict[str, Any]) -> list[str]:
        return [Alignment.SCALE.value, Alignment.SCALE_SHIFT.value]


@TASKS.register("pcm")
class PcmTask(Task):
    """The LeReS point-cloud module (``model.name: pcm``, options of ``gp2.models.pcm.PCM``)
    trained on true depth with known intrinsics (any adapter whose samples carry them).

    ``task.options``: ``shift_range`` and ``scale_range`` of :func:`pcm_training_pair` (the
    perturbations drawn per sample; the official ranges by default) and ``eval_seed``, the seed
    of the perturbations the held-out scenes are scored with.
    """

    OPTIONS = ("shift_range", "scale_range", "eval_seed")
    METRIC_SECTIONS = ("pcm", "fixed_60deg", "true_intrinsics", "no_recovery")

    def check_config(self) -> None:
        cfg = self.cfg
        unknown = sorted(set(self.options) - set(self.OPTIONS))
        if unknown:
            raise ConfigError(
                f"task.options: the pcm task takes no {unknown}; options: {', '.join(self.OPTIONS)}"
            )
        if cfg.model.name != PCM_NAME or cfg.loss.name != PCM_NAME:
            raise ConfigError(
                f"task.name=pcm trains model.name=pcm with loss.name=pcm, got model.name="
                f"{cfg.model.name!r}, loss.name={cfg.loss.name!r}"
            )
        if cfg.model.channels_last or wants_weights(cfg.model.pretrained):
            raise ConfigError(
                "the PCM is no image network: set model.channels_last=false, model.pretrained=none"
            )
        if cfg.train.image_every:
            raise ConfigError("the pcm task logs no images; set train.image_every=0")
        section, _, metric = cfg.eval.best_metric.partition("/")
        from gp2.evaluation.pcm_eval import PCM_METRICS

        if cfg.eval.sets and (section not in self.METRIC_SECTIONS or metric not in PCM_METRICS):
            raise ConfigError(
                f"eval.best_metric {cfg.eval.best_metric!r}: the pcm task reports "
                f"<{'|'.join(self.METRIC_SECTIONS)}>/<{'|'.join(PCM_METRICS)}>, "
                f"e.g. pcm/focal_rel_err"
            )

    def _pair_options(self) -> dict[str, Any]:
        return {
            k: tuple(self.options[k]) for k in ("shift_range", "scale_range") if k in self.options
        }

    def build_model(self) -> nn.Module:
        return build_pcm(**self.cfg.model.options)

    def build_loss(self) -> Any:
        options = dict(self.cfg.loss.options)
        unknown = sorted(set(options) - {"focal_space"})
        if unknown:
            raise ConfigError(
                f"loss.options: the pcm loss takes only focal_space, got {capped(unknown)}"
            )
        return build_loss(PCM_NAME, min_valid=self.cfg.loss.min_valid, **options)

    def forward(self, model, loss_fn, batch, image, target, mask, is_uts, autocast):
        intrinsics = _batch_intrinsics(batch).to(target.device)
        # An image too sparse to normalise still flows through (as a flat wall), but its loss
        # is left out of the batch mean by the reduction, which counts the true mask.
        usable = (mask.flatten(1).sum(1) >= 2).view(-1, 1, 1, 1)
        depth = torch.where(usable, target, 1.0)
        pair = pcm_training_pair(depth, intrinsics[:, 0, 0], mask | ~usable, **self._pair_options())
        with autocast():
            prediction = model(pair["depth_norm"], pair["focal_px"], intrinsics[:, :2, 2])
        per_image, terms = loss_fn(prediction, pair)
        return per_image, terms, prediction

    def validate(self, model, eval_sets, device):
        seed = int(self.options.get("eval_seed", PCM_EVAL_SEED))
        results = {}
        for spec, (name, dataset) in zip(self.cfg.eval.sets, eval_sets.items()):
            summary = evaluate_pcm_on_dataset(
                model, dataset, device=device, seed=seed, max_samples=spec.max_samples,
                batch_size=self.cfg.eval.batch_size, **self._pair_options(),
            )  # fmt: skip
            results[name] = summary["mean"]
        return results


def _batch_intrinsics(batch: Batch) -> Tensor:
    """The batch's ``intrinsics`` ``[B,3,3]``; a clear error when its samples carry none or
    its targets are disparities (the PCM learns from true depth)."""
    kinds = [TargetKind(kind) for kind in batch["target_kind"]]
    if any(kind != TargetKind.DEPTH for kind in kinds):
        names = sorted({n for n, k in zip(batch["dataset"], kinds) if k != TargetKind.DEPTH})
        raise TrainingError(
            f"the pcm task learns from depth, but {names} served disparity (UTSS) targets; "
            f"train it on metric or UTS data (options.supervision: metric)"
        )
    if "intrinsics" not in batch:
        raise TrainingError(
            f"the pcm task needs intrinsics, and a batch from {sorted(set(batch['dataset']))} "
            f"has none; train it on adapters whose samples carry them (synthetic, nyu_raw, "
            f"taskonomy, kenburns3d)"
        )
    return batch["intrinsics"].float()


def build_task(cfg: Config) -> Task:
    """The task ``cfg.task.name`` names, its config checked."""
    try:
        task = TASKS.get(cfg.task.name)(cfg)
    except KeyError as err:
        raise ConfigError(f"task.name: {err.args[0]}") from None
    task.check_config()
    return task
