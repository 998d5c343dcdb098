"""Optimizer and schedule registries: names, known learning-rate factors, checkpointable state."""

from __future__ import annotations

import io
import math

import pytest
import torch
from timm.optim import Lookahead

from gp2.config import OptimConfig
from gp2.engine.optim import (
    OPTIMIZERS,
    SCHEDULES,
    LrFactor,
    build_optimizer,
    build_schedule,
)


def test_the_recipes_names_are_registered():
    assert {"lookahead_radam", "sgd", "adamw"} <= set(OPTIMIZERS)
    assert set(SCHEDULES) == {"constant", "cosine", "multistep"}


def test_a_misspelt_name_lists_the_known_ones():
    with pytest.raises(KeyError, match="Did you mean 'cosine'.*constant, cosine, multistep"):
        LrFactor(OptimConfig(scheduler="cosin"), 10)
    with pytest.raises(KeyError, match="unknown optimizer 'radm'. Did you mean 'radam'"):
        build_optimizer(OptimConfig(name="radm"), torch.nn.Linear(2, 1))


def test_warmup_then_multistep_factors():
    cfg = OptimConfig(
        scheduler="multistep", warmup_steps=4, warmup_start=0.2, milestones=(6, 8), decay=0.5
    )
    factors = [LrFactor(cfg, 10)(t) for t in range(10)]
    assert factors == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 0.5, 0.5, 0.25, 0.25])


def test_cosine_runs_from_one_to_the_floor_after_warmup():
    factor = LrFactor(OptimConfig(scheduler="cosine", warmup_steps=2, min_lr_ratio=0.1), 12)
    assert factor(2) == pytest.approx(1.0)
    assert factor(7) == pytest.approx(0.1 + 0.9 * 0.5)  # half-way: cos(pi/2) = 0
    assert factor(12) == pytest.approx(0.1) and factor(50) == pytest.approx(0.1)
    assert LrFactor(OptimConfig(), 5)(3) == 1.0  # constant


def test_schedule_state_round_trips_through_a_weights_only_checkpoint():
    model = torch.nn.Linear(3, 1)
    cfg = OptimConfig(name="sgd", lr=0.1, scheduler="cosine", warmup_steps=1)
    optimizer = build_optimizer(cfg, model)
    schedule = build_schedule(cfg, optimizer, 10)
    for _ in range(4):
        optimizer.step()
        schedule.step()
    buffer = io.BytesIO()
    torch.save(schedule.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    fresh = build_schedule(cfg, build_optimizer(cfg, torch.nn.Linear(3, 1)), 10)
    fresh.load_state_dict(state)
    assert fresh.get_last_lr() == schedule.get_last_lr()
    assert math.isclose(schedule.get_last_lr()[0], 0.1 * schedule.lr_lambdas[0](4))


def test_timm_names_keep_their_meaning():
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    recipe = build_optimizer(OptimConfig(name="lookahead_radam", weight_decay=0.01), model)
    assert isinstance(recipe, Lookahead)
    assert (recipe.defaults["lookahead_k"], recipe.defaults["lookahead_alpha"]) == (6, 0.5)
    assert "decoupled_weight_decay" in recipe.defaults  # RAdam's own option
    # given the module, biases and norm weights get no weight decay
    decays = sorted(group["weight_decay"] for group in recipe.param_groups)
    assert decays == [0.0, 0.01]
    sgd = build_optimizer(OptimConfig(name="sgd", momentum=0.8), model)
    assert sgd.param_groups[0]["nesterov"] and sgd.param_groups[0]["momentum"] == 0.8
