"""Optimizers and learning-rate schedules by name (docs/design.md §7).

``OPTIMIZERS`` and ``SCHEDULES`` hold what ``optim.name`` and ``optim.scheduler`` may say;
:func:`check_optim_names` looks both up before the trainer builds anything, so a typo fails
with the known names. A
schedule is the learning-rate multiplier after the shared linear warm-up.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import torch
from timm.optim import create_optimizer_v2

from gp2.config import OptimConfig
from gp2.errors import ConfigError
from gp2.registry import Registry

OptimizerBuilder = Callable[["OptimConfig", "torch.nn.Module | Iterable"], torch.optim.Optimizer]
# factor(step, schedule) -> lr multiplier, for steps at or after the end of warm-up
ScheduleFn = Callable[[int, "LrFactor"], float]

OPTIMIZERS: Registry[OptimizerBuilder] = Registry("optimizer")
SCHEDULES: Registry[ScheduleFn] = Registry("schedule")


def _timm_optimizer(name: str) -> OptimizerBuilder:
    def build(cfg: OptimConfig, model_or_params: torch.nn.Module | Iterable):
        # Given a module, timm leaves biases and norm layers out of the weight decay.
        return create_optimizer_v2(
            model_or_params,
            opt=name,
            lr=cfg.lr,
            weight_decay=cfg.weight_decay,
            momentum=cfg.momentum,
        )

    build.__doc__ = f"timm's {name!r} optimizer (``create_optimizer_v2``)."
    return build


# timm's names: "sgd" is SGD with Nesterov momentum, "lookahead_radam" RAdam in Lookahead
# (k=6, alpha=0.5), the GP² recipe.
for _name in ("sgd", "momentum", "adam", "adamw", "radam", "lookahead_radam", "lookahead_adamw"):
    OPTIMIZERS.register(_name)(_timm_optimizer(_name))


def check_optim_names(cfg: OptimConfig) -> None:
    """``optim.name`` and ``optim.scheduler`` are registered; a :class:`ConfigError` listing the
    known names otherwise."""
    for key, registry, name in (
        ("optim.name", OPTIMIZERS, cfg.name),
        ("optim.scheduler", SCHEDULES, cfg.scheduler),
    ):
        try:
            registry.get(name)
        except KeyError as err:
            raise ConfigError(f"{key}: {err.args[0]}") from None


def build_optimizer(
    cfg: OptimConfig, model_or_params: torch.nn.Module | Iterable
) -> torch.optim.Optimizer:
    """The optimizer ``cfg.name`` over a module's parameters (or an iterable of them)."""
    return OPTIMIZERS.get(cfg.name)(cfg, model_or_params)


@SCHEDULES.register("constant")
def constant_schedule(step: int, schedule: LrFactor) -> float:
    """The peak learning rate throughout."""
    return 1.0


@SCHEDULES.register("multistep")
def multistep_schedule(step: int, schedule: LrFactor) -> float:
    """Multiplied by ``decay`` at each of ``milestones`` (steps)."""
    return schedule.decay ** sum(step >= m for m in schedule.milestones)


@SCHEDULES.register("cosine")
def cosine_schedule(step: int, schedule: LrFactor) -> float:
    """Half a cosine from 1 to ``min_lr_ratio`` between the end of warm-up and ``max_steps``."""
    span = max(1, schedule.max_steps - schedule.warmup_steps)
    progress = min(1.0, (step - schedule.warmup_steps) / span)
    cosine = 0.5 * (1 + math.cos(math.pi * progress))
    return schedule.min_lr_ratio + (1 - schedule.min_lr_ratio) * cosine


class LrFactor:
    """Learning-rate multiplier of step ``t``: linear warm-up, then the named schedule.

    ``LambdaLR`` checkpoints this object's attributes, so they stay plain values (the schedule
    is looked up by name at each call, never stored): checkpoints load with ``weights_only``.
    """

    def __init__(self, cfg: OptimConfig, max_steps: int) -> None:
        SCHEDULES.get(cfg.scheduler)  # an unknown name fails here, not at the first step
        self.scheduler = cfg.scheduler
        self.warmup_steps = cfg.warmup_steps
        self.warmup_start = cfg.warmup_start
        self.milestones = tuple(cfg.milestones)
        self.decay = cfg.decay
        self.min_lr_ratio = cfg.min_lr_ratio
        self.max_steps = max_steps

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return self.warmup_start + (1 - self.warmup_start) * step / self.warmup_steps
        return SCHEDULES.get(self.scheduler)(step, self)


def build_schedule(
    cfg: OptimConfig, optimizer: torch.optim.Optimizer, max_steps: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """``optimizer``'s learning rate over ``max_steps`` steps: warm-up, then ``cfg.scheduler``."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, LrFactor(cfg, max_steps))


class MaskedStep:
    """``optimizer.step()`` that the device undoes where a flag says so, without the host ever
    reading the flag: the trainer's skip of a non-finite step (docs/design.md §7).

    Before the step every tensor on the device that the optimizer may change (the parameters
    with a gradient and their state: moments, momentum, Lookahead's slow weights, and on CPU
    torch's ``step`` counts) is copied aside; after it, each is put back where ``skip`` holds
    (``torch.where``, so NaNs the bad step wrote do not leak). The counts kept on the host
    still advance on a skipped step, as the LR schedule does: Lookahead's ``lookahead_step``,
    and torch's bias-correction ``step`` when training on CUDA (there it is a CPU tensor). A
    step that creates state (the first one; Lookahead's first sync) has nothing to put back,
    so there the host reads ``skip`` once and, when set, undoes the step exactly (removing
    what it created, restoring the counts).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, defer: bool = True) -> None:
        self.optimizer = optimizer
        # With defer False the host reads ``skip`` and steps or not: on the CPU a read stalls
        # nothing, and the copy-aside costs about as much as the AdamW step itself.
        self.defer = defer
        self._held: list[torch.Tensor] = []
        self._saved: list[torch.Tensor] = []

    @torch.no_grad()
    def __call__(self, skip: torch.Tensor) -> None:
        """Step; undone on the device where ``skip`` (a 0-dim bool tensor) is True (without
        ``defer``: not taken)."""
        if not self.defer:
            if not bool(skip):
                self.optimizer.step()
            return
        held = self._held_tensors(skip.device)
        if len(held) != len(self._held) or any(a is not b for a, b in zip(held, self._held)):
            self._held, self._saved = held, [torch.empty_like(t) for t in held]
        if held:
            torch._foreach_copy_(self._saved, held)
        keys_before = self._state_keys()
        groups_before = [dict(group) for group in self.optimizer.param_groups]
        self.optimizer.step()
        if self._state_keys() != keys_before:
            if bool(skip):  # the one host read: the state did not exist before this step
                self._remove_state_created_since(keys_before)
                torch._foreach_copy_(held, self._saved)
                for group, before in zip(self.optimizer.param_groups, groups_before):
                    group.update(before)  # the host-side counts too
            return
        for live, saved in zip(held, self._saved):
            torch.where(skip, saved, live, out=live)

    def _state(self) -> dict:
        # timm's Lookahead keeps the per-parameter state in the optimizer it wraps.
        return getattr(self.optimizer, "_base_optimizer", self.optimizer).state

    def _params(self) -> list[torch.Tensor]:
        groups = self.optimizer.param_groups
        return [p for group in groups for p in group["params"] if p.grad is not None]

    def _held_tensors(self, device: torch.device) -> list[torch.Tensor]:
        state = self._state()
        held = []
        for param in self._params():
            held.append(param)
            values = state.get(param, {}).values()
            held.extend(v for v in values if torch.is_tensor(v) and v.device == device)
        return held

    def _state_keys(self) -> list[tuple[str, ...]]:
        state = self._state()
        return [tuple(state.get(param, ())) for param in self._params()]

    def _remove_state_created_since(self, keys_before: list[tuple[str, ...]]) -> None:
        state = self._state()
        for param, before in zip(self._params(), keys_before, strict=True):
            entries = state.get(param)
            for key in [k for k in entries or () if k not in before]:
                del entries[key]
            if entries is not None and not entries:
                del state[param]
