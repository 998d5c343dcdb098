"""The training loop: ``Trainer(cfg).fit()`` (docs/design.md §7).

``__init__`` builds everything from the config (model, loss, optimizer, schedule, precision,
data, checkpoints) and resumes; ``fit`` loops ``while step < max_steps`` with named periodic
actions (log, images, validate, save); ``train_step`` does one optimizer step. The same code runs
in one CPU process and under ``torchrun`` (each rank draws its own shard of the mixture).
Optimizers and schedules come from ``gp2.engine.optim``; the image log is drawn by
``gp2.evaluation.report``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import random
import signal
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset
from torch.utils.tensorboard import SummaryWriter
from tqdm.auto import tqdm

from gp2.config import (
    Config,
    dataset_entries,
    resolve_root,
    save_config,
    to_dict,
    with_resolved_roots,
)
from gp2.data import build_dataset
from gp2.data.base import SkipLog
from gp2.data.build import check_dataset_options
from gp2.data.loader import STOP_SIGNALS, build_train_loader, stop_signals_blocked
from gp2.data.transforms import build_train_transform
from gp2.engine import distributed
from gp2.engine.checkpoint import (
    LAST,
    CheckpointManager,
    archive_run,
    capture_rng_state,
    load_checkpoint,
    new_run_id,
    read_run_id,
    restore_rng_state,
    run_files,
    write_run_id,
)
from gp2.engine.optim import build_optimizer, build_schedule, check_optim_names
from gp2.engine.precision import Precision
from gp2.engine.resume import (
    FRESH_OPTIMIZER_KEYS,
    check_training_state,
    config_changes,
    format_changes,
    model_differences,
    stream_changes,
    used_run_dir_message,
)
from gp2.engine.runlock import RunLock
from gp2.engine.tasks import build_task
from gp2.errors import ConfigError, TrainingError, capped
from gp2.evaluation.report import depth_triptych_rows
from gp2.fileio import write_json
from gp2.geometry import disparity_to_depth, log_depth_to_depth
from gp2.structures import Batch, TargetKind

# A dataset's skipped share is only judged once this many reads were attempted from it.
MIN_READS_FOR_SKIP_CHECK = 50
SKIPPED_FILE = "skipped.tsv"
# Steps whose device-side values and flags may wait for a host read when logs are further apart.
MAX_PENDING_STEPS = 1000
# The non-finite flag a step leaves on the device: 0 (finite), else what was not.
NONFINITE = {1: "loss", 2: "gradient"}
RESULTS_FILE = "results.json"


class StopRequested(BaseException):
    """A SIGTERM/SIGINT that arrived while the loop waited for data: the wait is abandoned (a
    BaseException, so that no ``except Exception`` in the code waited on swallows it)."""


@dataclasses.dataclass
class TrainState:
    """The loop's own counters (the rest of the state lives in the modules it drives)."""

    step: int = 0
    num_nonfinite: int = 0
    consecutive_nonfinite: int = 0
    best_metric: float = math.inf
    num_read: dict[str, int] = dataclasses.field(default_factory=dict)
    num_skipped: dict[str, int] = dataclasses.field(default_factory=dict)

    def state_dict(self) -> dict[str, Any]:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in vars(self).items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key, value in state.items():
            setattr(self, key, dict(value) if isinstance(value, dict) else value)


def build_eval_sets(cfg: Config) -> dict[str, Dataset]:
    """``{"<name>_<split>": dataset}`` of ``cfg.eval.sets``: what the trainer validates on."""
    sets = {}
    for i, spec in enumerate(cfg.eval.sets):
        root = resolve_root(cfg.data, spec)
        with _config_key(f"eval.sets.{i}.options ({spec.name})"):
            sets[f"{spec.name}_{spec.split}"] = build_dataset(
                spec.name, root, spec.split, **spec.options
            )
    return sets


class Trainer:
    """Trains ``cfg.model`` on ``cfg.data`` with ``cfg.loss``; see the module docstring."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        check_names(cfg)  # every name and root first, so a typo fails before any building
        cfg = self.cfg = with_resolved_roots(cfg)
        self.task = build_task(cfg)  # checks the eval sets and best_metric the task reads
        self.dist = distributed.setup(cfg.train.device)
        self.run_dir = Path(cfg.train.run_dir)
        self.lock = RunLock(self.run_dir)
        if self.dist.is_main:
            self.lock.acquire()
        try:
            self._build(cfg)
        except BaseException:
            self.lock.release()
            raise

    def _build(self, cfg: Config) -> None:
        if cfg.train.num_threads > 0:
            torch.set_num_threads(cfg.train.num_threads)
        self.device = self.dist.device
        self.skip_log = SkipLog(self.run_dir / SKIPPED_FILE)
        self.batch_size = distributed.per_rank_batch_size(
            cfg.train.batch_size, self.dist.world_size
        )
        _seed_everything(cfg.train.seed)  # same init on every rank
        with _config_key("model.name"):
            self.model = self.task.build_model()
        self.model.to(self.device)
        self._set_layout(cfg.model.channels_last)
        with _config_key("loss.name"):
            self.loss_fn = self.task.build_loss()
        # The built loss owns min_valid: images it switched off do not count in the batch mean.
        self._reduce = self.loss_fn.reduce
        self.optimizer = build_optimizer(cfg.optim, self.model)
        self.scheduler = build_schedule(cfg.optim, self.optimizer, cfg.train.max_steps)
        self.precision = Precision(cfg.train.precision, self.device.type)
        self.loader = self._build_loader()
        self.state = TrainState()
        self._saved_step: int | None = None
        self.run_id: str | None = None  # set by _resume: a new run's, or the resumed run's
        self.checkpoints = CheckpointManager(self.run_dir, cfg.train.keep_last)
        if self.dist.is_main:
            for orphan in self.checkpoints.remove_orphaned_temp_files():
                print(f"removed {orphan}, left by a process killed while writing it")
        _seed_everything(cfg.train.seed + self.dist.rank)
        self._resume()
        self.ddp_model = self._wrap_ddp()
        # Built now so that a typo in an eval set fails before step 1, not after the last.
        self.eval_sets: dict[str, Dataset] | None = (
            self._build_eval_sets() if self.dist.is_main and cfg.eval.sets else None
        )
        self.writer: SummaryWriter | None = None
        self.last_metrics: dict[str, Any] = {}
        self.timings: list[tuple[float, float]] = []  # (data wait s, whole step s) per step
        self._stop_signal: int | None = None
        self._waiting = False  # in a wait a stop signal may abandon (see _next_batch)
        self._window: dict[str, list[float]] = defaultdict(list)
        # Steps not yet read on the host: (step, dataset names, scalar names, device values).
        self._pending: list[tuple[int, list[str], tuple[str, ...], torch.Tensor]] = []

    # --- building --------------------------------------------------------------------------

    def _set_layout(self, channels_last: bool) -> None:
        # The config owns the training layout; every gp2 model has this runtime switch.
        if not hasattr(self.model, "channels_last"):
            if channels_last:
                raise ConfigError(
                    f"model.channels_last=true but {type(self.model).__name__} has no layout "
                    f"switch; set model.channels_last=false"
                )
            return
        self.model.channels_last = channels_last

    def _build_loader(self):
        data = self.cfg.data
        datasets = []
        for i, spec in enumerate(data.train):
            with _config_key(f"data.train.{i}.options ({spec.name})"):
                dataset = build_dataset(
                    spec.name,
                    resolve_root(data, spec),
                    spec.split,
                    on_error=data.on_error,
                    **spec.options,
                )
            for inner in _wrapped(dataset):
                inner.skip_log = self.skip_log
            datasets.append(dataset)
        transform = build_train_transform(
            crop_size=data.crop_size, hflip=data.hflip, **data.transform
        )
        return build_train_loader(
            datasets,
            batch_size=self.batch_size,
            weights=[spec.weight for spec in data.train],
            transform=transform,
            num_workers=data.num_workers,
            seed=self.cfg.train.seed,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
            pin_memory=self.device.type == "cuda",  # for the non_blocking copies of _to_device
            timeout_s=data.loader_timeout_s,
        )

    def _build_eval_sets(self) -> dict[str, Dataset]:
        return build_eval_sets(self.cfg)

    def _wrap_ddp(self) -> torch.nn.Module:
        # Wrapped after the checkpoint is loaded, so every rank starts from the same weights.
        if not self.dist.enabled:
            return self.model
        if self.cfg.model.sync_bn:
            if self.device.type != "cuda":
                raise ConfigError("model.sync_bn=true needs CUDA devices; set model.sync_bn=false")
            # Reuses the Parameter objects, so the optimizer built above still holds them.
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        return distributed.wrap_model(self.model, self.device)

    # --- the loop --------------------------------------------------------------------------

    def fit(self) -> dict[str, Any]:
        """Train until ``train.max_steps`` (or a SIGTERM/SIGINT); returns a summary dict
        (``signal`` set when a signal stopped it) and writes it to ``run_dir/results.json``.
        A run already at ``max_steps`` says so and changes nothing. Releases the run
        directory's lock."""
        start = time.perf_counter()
        try:
            if self.state.step >= self.cfg.train.max_steps:
                return self._already_finished()
            summary = self._fit()
        finally:
            self.lock.release()
        summary["seconds"] = time.perf_counter() - start
        if self.dist.is_main:
            write_json(self.run_dir / RESULTS_FILE, summary)
        return summary

    def _fit(self) -> dict[str, Any]:
        cfg = self.cfg.train
        if self.dist.is_main:
            write_run_id(self.run_dir, self.run_id)
            save_config(self.cfg, self.run_dir / "config.yaml", [self._weights_note()])
            self.writer = SummaryWriter(log_dir=str(self.run_dir))
        iterator = iter(self.loader)
        bar = tqdm(
            total=cfg.max_steps,
            initial=self.state.step,
            desc=f"train {self.run_dir.name}",
            disable=not (cfg.progress and self.dist.is_main),
            dynamic_ncols=True,
        )
        with self._catch_signals(), bar:
            while self.state.step < cfg.max_steps:
                start = time.perf_counter()
                batch = self._next_batch(iterator)
                if batch is None:
                    return self._interrupted()
                data_wait = time.perf_counter() - start
                result = self.train_step(batch)
                self.state.step += 1
                self._account(batch, result)
                if self._is_log_step() or len(self._pending) >= MAX_PENDING_STEPS:
                    self._flush()  # waits for the device, so inside this step's time
                self.timings.append((data_wait, time.perf_counter() - start))
                self._periodic(batch, result, bar)
                if self._stop_requested():
                    return self._interrupted()
        self.save(periodic=False)  # first: a failing validation must not lose the last steps
        if self.cfg.eval.sets and not self._should(self.cfg.eval.every):
            self.validate()  # the last step's model is always evaluated
        return self._summary(interrupted=False)

    def _next_batch(self, iterator) -> Batch | None:
        """The next batch, or None when a SIGTERM/SIGINT came first or during the wait for it
        (in one process a stop abandons the wait: a stalled read or a stopped worker must not
        keep the run from saving; under DDP the ranks stop together at an agreed step)."""
        taken = self.loader.num_batches
        try:
            try:
                self._waiting = not self.dist.enabled
                if self._stop_signal is not None and not self.dist.enabled:
                    raise StopRequested
                return next(iterator)
            finally:
                self._waiting = False
        except StopRequested:
            pass
        except Exception:
            if self._stop_signal is None:  # a loader worker lost to the signal, or a real error
                raise
        self.loader.disarm()  # the stop may have cut the loader's own clean-up short
        self.loader.rewind(taken)  # a batch handed out as the signal landed was never used
        return None

    def _weights_note(self) -> str:
        """Which initial weights the model loaded (``pretrained_info``, set by
        ``build_model``: source and sha256), for the saved config and the log."""
        info = getattr(self.model, "pretrained_info", None)
        if not info:
            return f"initial weights: random (model.pretrained={self.cfg.model.pretrained})"
        return "initial weights: " + ", ".join(f"{k} {v}" for k, v in info.items())

    def _already_finished(self) -> dict[str, Any]:
        """The recorded summary of a run that has reached ``max_steps``; nothing is written."""
        step, max_steps = self.state.step, self.cfg.train.max_steps
        if self.dist.is_main:
            print(
                f"{self.run_dir}: already finished (step {step}, train.max_steps={max_steps}); "
                f"nothing to do. To train on, raise train.max_steps and add "
                f"train.resume_changes=allow (the schedule is rebuilt for the new length)"
            )
        recorded = self.run_dir / RESULTS_FILE
        summary = json.loads(recorded.read_text()) if recorded.is_file() else {}
        return {**self._summary(interrupted=False), **summary, "finished_before": True}

    def train_step(self, batch: Batch) -> dict[str, Any]:
        """One optimizer step on ``batch``, queued on the device without reading anything back:
        ``scalars``, ``per_image`` and ``log_depth`` are device tensors, ``nonfinite`` a 0-dim
        one (see ``NONFINITE``); on a non-finite step the update is a no-op on the device."""
        image, target, mask, is_uts = self._to_device(batch)
        # Under DDP the gradients stay views of its buckets (distributed.wrap_model): zeroed.
        self.optimizer.zero_grad(set_to_none=not self.dist.enabled)
        per_image, terms, outputs = self.task.forward(
            self.ddp_model, self.loss_fn, batch, image, target, mask, is_uts,
            self.precision.autocast,
        )  # fmt: skip
        loss = self._batch_mean(per_image, mask)
        loss_finite = distributed.all_true_on_device(torch.isfinite(loss.detach()))
        self.precision.backward(loss)
        self.precision.unscale_(self.optimizer)
        grad_norm = self._clip_gradients()
        # Under fp16 the scaler skips inf/NaN gradients itself, a normal part of loss scaling.
        grad_finite = torch.isfinite(grad_norm) | self.precision.uses_scaler
        nonfinite = torch.where(loss_finite, torch.where(grad_finite, 0, 2), 1)
        self.precision.step(self.optimizer, skip=nonfinite != 0)
        self.scheduler.step()  # the schedule follows the step counter, taken or not
        values = {"loss/total": loss.detach(), "grad_norm": grad_norm}
        for name, per_term in terms.items():
            values[f"loss/{name}"] = self._batch_mean(per_term.detach().float(), mask)
        outputs = {key: value.detach() for key, value in outputs.items()}  # log_depth, ...
        return {
            "scalars": values,
            "per_image": per_image.detach(),
            **outputs,
            "nonfinite": nonfinite,
        }

    def _batch_mean(self, per_image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self._reduce(per_image, mask)

    def _to_device(self, batch: Batch) -> tuple[torch.Tensor, ...]:
        image = batch["image"].to(self.device, non_blocking=True)
        target = batch["target"].to(self.device, non_blocking=True)
        mask = batch["mask"].to(self.device, non_blocking=True)
        is_uts = batch["is_uts"].to(self.device, non_blocking=True)
        return image, target, mask, is_uts

    def _clip_gradients(self) -> torch.Tensor:
        """The gradients' total norm (a device tensor, inf/NaN on a bad step), clipped to
        ``optim.grad_clip``; the foreach kernels where the device has them, no host read."""
        params = [p for p in self.model.parameters() if p.grad is not None]
        max_norm = self.cfg.optim.grad_clip if self.cfg.optim.grad_clip > 0 else math.inf
        return torch.nn.utils.clip_grad_norm_(params, max_norm, error_if_nonfinite=False)

    def _count_nonfinite(self, step: int, what: str) -> None:
        self.state.num_nonfinite += 1
        self.state.consecutive_nonfinite += 1
        limit = self.cfg.train.max_consecutive_nonfinite
        if self.state.consecutive_nonfinite >= limit:
            raise TrainingError(
                f"{limit} consecutive steps with a non-finite {what} (step {step}, "
                f"{self.state.num_nonfinite} in all): lower optim.lr, set optim.grad_clip, "
                f"use train.precision=fp32, or check the data; last good checkpoint: "
                f"{self.checkpoints.last}"
            )

    def _should(self, every: int) -> bool:
        return every > 0 and self.state.step % every == 0

    def _is_log_step(self) -> bool:
        return self._should(self.cfg.train.log_every) or self.state.step == self.cfg.train.max_steps

    def _stop_requested(self) -> bool:
        """A SIGTERM/SIGINT reached this process (every step) or, under DDP, some rank (every
        ``train.stop_check_every`` steps, an all-reduce the host waits for)."""
        if not self.dist.enabled:
            return self._stop_signal is not None
        if self.state.step % self.cfg.train.stop_check_every:
            return False
        return distributed.any_true(self._stop_signal is not None, self.device)

    def _periodic(self, batch: Batch, result: dict[str, Any] | None, bar: tqdm) -> None:
        cfg = self.cfg.train
        bar.update(1)
        if self._is_log_step():
            self._log_scalars(bar)
        # Not of a skipped step; an image step reads the device anyway.
        images = self._should(cfg.image_every) and self.writer is not None
        if images and "log_depth" in result and not int(result["nonfinite"]):
            self._log_images(batch, result["log_depth"])
        if self.cfg.eval.sets and self._should(self.cfg.eval.every):
            self.validate()
        if self._should(cfg.save_every) and self.state.step < cfg.max_steps:
            self.save(periodic=True)

    # --- bookkeeping and logs --------------------------------------------------------------

    def _account(self, batch: Batch, result: dict[str, Any] | None) -> None:
        # Each sample was one read plus the unreadable files it replaced (collate counts them).
        names = batch["dataset"]
        for name, skipped in zip(names, batch["num_skipped_per_sample"], strict=True):
            self.state.num_read[name] = self.state.num_read.get(name, 0) + 1 + skipped
            self.state.num_skipped[name] = self.state.num_skipped.get(name, 0) + skipped
        self._check_skips()
        if result is None:
            return
        # Queued on the device, one row per step, read by _flush: [flag, scalars, per image].
        flag = result["nonfinite"]
        parts = [flag, *result["scalars"].values(), result["per_image"]]
        row = torch.cat([t.detach().reshape(-1).to(flag.device, torch.float64) for t in parts])
        self._pending.append((self.state.step, list(names), tuple(result["scalars"]), row))

    def _flush(self) -> None:
        """Read the pending steps' values in one transfer and account for them in step order,
        as each step did before when it read its own: the window of logged scalars, the
        non-finite counts and the abort (with the step it happened at)."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        values = torch.cat([row for *_, row in pending]).tolist()
        start = 0
        for step, names, keys, row in pending:
            flag, *rest = values[start : start + row.numel()]
            start += row.numel()
            if flag:
                self._count_nonfinite(step, NONFINITE[int(flag)])
                continue
            self.state.consecutive_nonfinite = 0
            for key, value in zip(keys, rest):
                self._window[key].append(value)
            for name, value in zip(names, rest[len(keys) :], strict=True):
                if math.isfinite(value):
                    self._window[f"loss_by_dataset/{name}"].append(value)

    def _check_skips(self) -> None:
        limit = self.cfg.data.max_skip_fraction
        for name, num_read in self.state.num_read.items():
            skipped = self.state.num_skipped.get(name, 0)
            if num_read >= MIN_READS_FOR_SKIP_CHECK and skipped > limit * num_read:
                raise TrainingError(
                    f"dataset {name!r}: {skipped} of {num_read} samples ({skipped / num_read:.1%}) "
                    f"could not be read, above data.max_skip_fraction={limit}; fix or re-download "
                    f"the files named in {self.skip_log.path}, re-run make_manifest.py, or "
                    f"raise the limit"
                )

    def _log_scalars(self, bar: tqdm) -> None:
        self._flush()
        window = {k: sum(v) / len(v) for k, v in self._window.items() if v}
        recent = self.timings[-max(1, self.cfg.train.log_every) :]
        step_s = sum(t for _, t in recent)
        window["throughput/samples_per_s"] = (
            self.cfg.train.batch_size * len(recent) / max(step_s, 1e-9)
        )
        window["throughput/data_wait_share"] = sum(d for d, _ in recent) / max(step_s, 1e-9)
        window["lr"] = self.optimizer.param_groups[0]["lr"]
        window["data/skipped_samples"] = float(sum(self.state.num_skipped.values()))
        window["train/nonfinite_steps"] = float(self.state.num_nonfinite)
        window = distributed.reduce_mean(window, self.device)
        self._window.clear()
        if self.writer is not None:
            for key, value in window.items():
                self.writer.add_scalar(key, value, self.state.step)
        if "loss/total" in window:
            bar.set_postfix(
                loss=f"{window['loss/total']:.4f}", sps=f"{window['throughput/samples_per_s']:.1f}"
            )

    def _log_images(self, batch: Batch, log_depth: torch.Tensor, num: int = 4) -> None:
        count = min(num, log_depth.shape[0])
        mask = batch["mask"][:count]
        target = batch["target"][:count]
        # UTSS targets are disparity up to scale and shift: shown as its inverse, whose
        # structure the per-panel normalisation keeps.
        is_disparity = torch.tensor(
            [kind == TargetKind.DISPARITY for kind in batch["target_kind"][:count]]
        ).view(-1, 1, 1, 1)
        target_depth = torch.where(
            is_disparity, disparity_to_depth(target, mask), torch.where(mask, target, 0.0)
        )
        pred_depth = log_depth_to_depth(log_depth[:count].float()).cpu()
        grid = depth_triptych_rows(
            batch["image"][:count].permute(0, 2, 3, 1).numpy(),
            target_depth[:, 0].numpy(),
            mask[:, 0].numpy(),
            pred_depth[:, 0].numpy(),
        )
        self.writer.add_image(
            "train/rgb_target_prediction", grid, self.state.step, dataformats="HWC"
        )

    # --- validation ------------------------------------------------------------------------

    def validate(self) -> dict[str, Any]:
        """Evaluate on each of ``eval.sets`` (rank 0); keep ``best.pt`` by ``eval.best_metric``."""
        improved = False
        if self.dist.is_main:
            if self.eval_sets is None:
                self.eval_sets = self._build_eval_sets()
            results = self.task.validate(self.model, self.eval_sets, self.device)
            self.model.train()
            self.last_metrics = results
            self._log_eval(results)
            score = _mean_metric(results, self.cfg.eval.best_metric)
            improved = score < self.state.best_metric
            if improved:
                self.state.best_metric = score
        distributed.barrier()
        if distributed.any_true(improved, self.device):
            if self._saved_step != self.state.step:
                self.save(periodic=False)
            if self.dist.is_main:
                self.checkpoints.save_best()
        return self.last_metrics

    def _log_eval(self, results: dict[str, Any]) -> None:
        for set_name, result in results.items():
            for section in self.task.eval_sections(result):
                for metric, value in result.get(section, {}).items():
                    if self.writer is not None:
                        self.writer.add_scalar(
                            f"eval/{set_name}/{section}/{metric}", value, self.state.step
                        )

    # --- checkpoints -----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly; a collective call under DDP."""
        return {
            "model_config": dict(self.model.config),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.precision.state_dict(),
            "trainer": self.state.state_dict(),
            "loader": distributed.all_gather_objects(self.loader.state_dict()),
            "rng": distributed.all_gather_objects(capture_rng_state()),
            "world_size": self.dist.world_size,
            "run_id": self.run_id,
            "config": to_dict(self.cfg),
            # What inference should feed the network by default: the size it was trained and
            # validated at (``gp2.models.io`` reads it).
            "input_size": {
                "crop_size": list(self.cfg.data.crop_size),
                "short_side": self.cfg.eval.short_side,
            },
        }

    def load_state_dict(
        self,
        state: dict[str, Any],
        source: str = "checkpoint",
        *,
        optimizer: bool = True,
        same_stream: bool = True,
    ) -> None:
        """Inverse of :meth:`state_dict`, for this rank. ``optimizer=False`` keeps the freshly
        built optimizer's state (its moments would not fit a changed optimizer);
        ``same_stream=False`` continues the data stream at the recorded position only (its
        seed or dataset sizes changed)."""
        self._check_loadable(state, source)
        self.model.load_state_dict(state["model"])
        if optimizer:
            self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.precision.load_state_dict(state["scaler"])
        self.state.load_state_dict(state["trainer"])
        self.loader.load_state_dict(state["loader"][self.dist.rank], same_stream=same_stream)
        restore_rng_state(state["rng"][self.dist.rank])

    def _check_loadable(self, state: dict[str, Any], source: str) -> None:
        """What no ``train.resume_changes`` can apply: another network, another world size."""
        recorded, built = dict(state["model_config"]), dict(self.model.config)
        if recorded != built:
            keys = ", ".join(model_differences(recorded, built))
            raise ConfigError(
                f"{source} holds model {capped(recorded)} but model.* builds {capped(built)}: "
                f"a resume cannot apply {keys} (they change the network's weights); use a new "
                f"train.run_dir or train.resume=archive"
            )
        if state["world_size"] != self.dist.world_size:
            raise ConfigError(
                f"{source} was written by {state['world_size']} ranks, this run has "
                f"{self.dist.world_size}; resume with the same number of processes"
            )

    def save(self, periodic: bool) -> Path:
        """Write ``last.pt`` (rank 0); ``periodic`` also keeps a ``step_*.pt`` copy."""
        self._flush()  # the counters it holds include every step taken
        state = self.state_dict()
        if self.dist.is_main:
            self.checkpoints.save(state, self.state.step, periodic=periodic)
        self._saved_step = self.state.step
        return self.checkpoints.last

    def _resume(self) -> None:
        """Continue the checkpoint ``train.resume`` names, or start a new run (see
        :meth:`_checkpoint_to_resume`); a changed config is refused or applied (§7)."""
        state, path = self._checkpoint_to_resume()
        if state is None:
            self.run_id = self.checkpoints.run_id or new_run_id()
            self.checkpoints.run_id = self.run_id
            return
        check_training_state(state, path)
        self.run_id = self.checkpoints.run_id = state.get("run_id")
        changed = self._resume_changes(state)
        finished = state["trainer"]["step"] >= self.cfg.train.max_steps
        self._check_loadable(state, str(path))
        if changed and not finished and self.cfg.train.resume_changes != "allow":
            action = "extend the run" if "train.max_steps" in changed else "apply the change"
            raise ConfigError(
                f"{path} was trained with another config ({format_changes(changed)}); resume "
                f"with train.resume_changes=allow to {action}, or start a new run "
                f"(train.resume=archive or a new train.run_dir)"
            )
        fresh = self._fresh_optimizer_reason(state, changed)
        same_stream = not any(key.startswith(("data.train", "train.seed")) for key in changed)
        self.load_state_dict(
            state, source=str(path), optimizer=fresh is None, same_stream=same_stream
        )
        if finished:
            return  # fit() says so and changes nothing, whatever else differs
        if changed:
            self._apply_optim_config()
        if self.dist.is_main:
            print(f"resuming from step {self.state.step} of {self.cfg.train.max_steps} ({path})")
            if changed:
                print(f"  with the changed config: {format_changes(changed)}")
            if fresh is not None:
                print(f"  the optimizer starts with a fresh state: {fresh}")

    def _checkpoint_to_resume(self) -> tuple[dict[str, Any] | None, Path | None]:
        """``train.resume``'s checkpoint and its path, or ``(None, None)`` for a new run. A run
        directory holds one run's history: ``never`` refuses one that holds a run, ``archive``
        first moves its run files to ``archive/<time>/``, ``auto`` continues that run (falling
        back from an unreadable ``last.pt`` to its newest readable ``step_*.pt``), a path
        continues that checkpoint's run, refused where the folder holds another."""
        resume, files = self.cfg.train.resume, run_files(self.run_dir)
        if resume in ("never", "archive"):
            if files and resume == "never":
                raise ConfigError(used_run_dir_message(self.run_dir, files))
            if files and self.dist.is_main:
                print(f"moved the previous run's {len(files)} files to {archive_run(self.run_dir)}")
            return None, None
        self.checkpoints.run_id = read_run_id(self.run_dir)
        if resume == "auto":
            if not any(f.name == LAST or f.name.startswith("step_") for f in files):
                return None, None  # a new run (or one stopped before its first save)
            # On CPU first: RNG states must stay CPU tensors; load_state_dict moves the rest.
            state, path = self.checkpoints.load_resumable(map_location="cpu")
        else:
            path = Path(resume)
            if not path.is_file():
                raise ConfigError(
                    f"train.resume={capped(resume, quoted=False)}: no such checkpoint file"
                )
            state = load_checkpoint(path, map_location="cpu")
        owner = self.checkpoints.run_id
        if files and owner != state.get("run_id"):
            raise ConfigError(
                f"{path} is of run {state.get('run_id')}, but train.run_dir {self.run_dir} holds "
                f"run {owner} (run.json); continuing there would mix two runs: use "
                f"train.resume=archive or a new train.run_dir"
            )
        return state, path

    def _resume_changes(self, state: dict[str, Any]) -> dict[str, tuple]:
        """Every changed key: the config's (where the checkpoint records one; other tools'
        do not) and the mixture's dataset sizes and seed."""
        changed = config_changes(state["config"], to_dict(self.cfg)) if "config" in state else {}
        loaders = state["loader"]
        if self.dist.rank < len(loaders):  # another world size is refused by _check_loadable
            names = [spec.name for spec in self.cfg.data.train]
            recorded, current = loaders[self.dist.rank]["sampler"], self.loader.sampler.state_dict()
            for key, values in stream_changes(recorded, current, names).items():
                if not (key.startswith("train.seed") and "train.seed" in changed):
                    changed[key] = values
        return changed

    def _fresh_optimizer_reason(self, state: dict[str, Any], changed: dict) -> str | None:
        """Why the recorded optimizer state cannot be loaded into this optimizer (None: it
        can): another optimizer, or parameter groups of another layout (e.g. weight decay
        switched on, which splits off the biases and norm layers)."""
        keys = [key for key in FRESH_OPTIMIZER_KEYS if key in changed]
        if keys:
            return f"{', '.join(keys)} changed ({format_changes({k: changed[k] for k in keys})})"
        recorded = [len(group["params"]) for group in state["optimizer"].get("param_groups", [])]
        built = [len(group["params"]) for group in self.optimizer.param_groups]
        if recorded != built:
            return f"its parameter groups changed (sizes {recorded} -> {built})"
        return None

    def _apply_optim_config(self) -> None:
        """Put this config's optimizer settings and schedule into the resumed optimizer (its
        moments stay): a rebuilt pair gives the hyper-parameters, the step count is kept."""
        fresh = build_optimizer(self.cfg.optim, self.model)
        fresh_schedule = build_schedule(self.cfg.optim, fresh, self.cfg.train.max_steps)
        self.scheduler.base_lrs = list(fresh_schedule.base_lrs)
        self.scheduler.lr_lambdas = list(fresh_schedule.lr_lambdas)
        step = self.scheduler.last_epoch
        for group, new, base_lr, factor in zip(
            self.optimizer.param_groups,
            fresh.param_groups,
            self.scheduler.base_lrs,
            self.scheduler.lr_lambdas,
            strict=True,
        ):
            for key in ("weight_decay", "momentum"):
                if key in group and key in new:
                    group[key] = new[key]
            group["initial_lr"] = base_lr
            group["lr"] = base_lr * factor(step)
        self.scheduler._last_lr = [group["lr"] for group in self.optimizer.param_groups]

    # --- signals and summary ---------------------------------------------------------------

    @contextlib.contextmanager
    def _catch_signals(self):
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def request_stop(signum, frame):
            self._stop_signal = signum
            if self._waiting:  # abandon the wait for data (_next_batch); once per wait
                self._waiting = False
                raise StopRequested

        previous = {s: signal.signal(s, request_stop) for s in STOP_SIGNALS}
        try:
            with self._nudging_waits():
                yield
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    @contextlib.contextmanager
    def _nudging_waits(self):
        """A stop signal that lands just before the loop enters a blocking call (after the
        interpreter's last look at its signals, before the system call) is only handled once
        the call returns, which for a stalled read is never. The interpreter writes each
        signal's number to a wakeup fd; a helper thread reading it sends the signal again to
        the main thread every 50 ms while the loop still waits for data: one of these lands
        inside the call and interrupts it."""
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        previous = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
        main, done = threading.main_thread().ident, threading.Event()

        def nudge() -> None:
            # Loader workers forked meanwhile hold the pipe too: no EOF ends this loop, `done`
            # and a wake-up byte do.
            while not done.is_set():
                for signum in set(os.read(read_fd, 64)) & set(STOP_SIGNALS):
                    while self._waiting and not done.is_set():
                        signal.pthread_kill(main, signum)
                        time.sleep(0.05)

        with stop_signals_blocked():  # the helper itself never takes them
            helper = threading.Thread(target=nudge, name="gp2-stop-nudge", daemon=True)
            helper.start()
        try:
            yield
        finally:
            signal.set_wakeup_fd(previous)
            done.set()
            with contextlib.suppress(BlockingIOError):
                os.write(write_fd, b"\0")  # 0 is no signal: it only wakes the helper
            helper.join()
            os.close(write_fd)
            os.close(read_fd)

    def _interrupted(self) -> dict[str, Any]:
        path = self.save(periodic=False)
        if self.dist.is_main:
            name = signal.Signals(self._stop_signal).name if self._stop_signal else "a signal"
            print(
                f"\n{name} at step {self.state.step}: saved {path}; run the same command to resume"
            )
        return self._summary(interrupted=True)

    def _report_skips(self) -> None:
        entries = self.skip_log.entries() if self.dist.is_main else []
        if entries:
            files = {path for _, path, _ in entries}
            print(
                f"skipped {len(entries)} unreadable samples ({len(files)} files), named with "
                f"their reasons in {self.skip_log.path}"
            )

    def _summary(self, interrupted: bool) -> dict[str, Any]:
        if self.writer is not None:
            self.writer.close()
        self._report_skips()
        timed = self.timings[1:] or self.timings  # the first step pays for warm-up
        step_s = sum(t for _, t in timed)
        return {
            "run_dir": str(self.run_dir),
            "step": self.state.step,
            "max_steps": self.cfg.train.max_steps,
            "checkpoint": str(self.checkpoints.last),
            "interrupted": interrupted,
            "signal": self._stop_signal if interrupted else None,
            "num_nonfinite": self.state.num_nonfinite,
            "num_skipped": dict(self.state.num_skipped),
            "samples_per_s": self.cfg.train.batch_size * len(timed) / max(step_s, 1e-9),
            "data_wait_share": sum(d for d, _ in timed) / max(step_s, 1e-9),
            "metrics": self.last_metrics,
        }


# --- helpers ---------------------------------------------------------------------------------


@contextlib.contextmanager
def _config_key(key: str):
    """Registry misses (KeyError) and unknown keyword options (TypeError) become config errors
    naming ``key``."""
    try:
        yield
    except (KeyError, TypeError) as err:
        raise ConfigError(f"{key}: {err.args[0] if err.args else err}") from None


def check_names(cfg: Config) -> None:
    """Every registry name and data root the config holds, looked up beside the builders that
    use them (the schema checks types and ranges only)."""
    check_optim_names(cfg.optim)
    for key, spec in dataset_entries(cfg):
        check_dataset_options(key, spec.name, spec.options)
    for key, spec in dataset_entries(cfg):
        resolve_root(cfg.data, spec, key)


def _wrapped(dataset: Any) -> list[Any]:
    """``dataset`` and the datasets it wraps (``UtsRatioSplit.dataset``), outermost first."""
    chain = [dataset]
    while hasattr(chain[-1], "dataset"):
        chain.append(chain[-1].dataset)
    return chain


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _mean_metric(results: dict[str, Any], key: str) -> float:
    section, _, metric = key.partition("/")
    values = [float(r[section][metric]) for r in results.values() if metric in r.get(section, {})]
    return sum(values) / len(values) if values else math.inf
