"""The trainer's step reads nothing back from the device between logs (docs/design.md §7):
host reads are counted on CPU (and CUDA syncs are errors where CUDA exists), the logged
scalars equal the per-step values, a skipped step is a no-op, and a late-noticed abort names
the step it happened at."""

from __future__ import annotations

import math
import traceback
from collections import defaultdict

import pytest
import torch
from torch.utils.tensorboard import SummaryWriter

from gp2.config import OptimConfig, from_dict
from gp2.engine import distributed
from gp2.engine.optim import MaskedStep, build_optimizer
from gp2.engine.precision import Precision
from gp2.engine.trainer import Trainer
from gp2.errors import TrainingError
from gp2.losses import build_loss, depth_loss_names
from tests.test_losses import make_batch
from tests.test_trainer import tiny_tree

SIZE = [32, 32]
HOST_READS = ("item", "tolist", "numpy", "__float__", "__int__", "__bool__", "__index__")
DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA")),
]


def small_tree(tmp_path, max_steps: int, **train) -> dict:
    tree = tiny_tree(tmp_path, max_steps, train=train)
    tree["data"]["crop_size"] = SIZE
    tree["data"]["train"][0]["options"]["size"] = SIZE
    return tree


class HostReads:
    """Counts the Python-level reads of tensor values while ``active``, with their call sites;
    the optimizer's own step counts (kept on the host by torch) are allowed."""

    def __init__(self, monkeypatch, allowed) -> None:
        self.active = False
        self.calls: list[str] = []
        for name in HOST_READS:
            original = getattr(torch.Tensor, name)
            monkeypatch.setattr(torch.Tensor, name, self._counting(name, original, allowed))

    def _counting(self, name, original, allowed):
        def read(tensor, *args, **kwargs):
            if self.active and not any(tensor is t for t in allowed()):
                self.active = False  # the stack formatting below reads nothing of ours
                self.calls.append(f"Tensor.{name}\n" + "".join(traceback.format_stack(limit=6)))
                self.active = True
            return original(tensor, *args, **kwargs)

        return read


class WatchedLoader:
    """Wraps the trainer's loader: turns ``on`` for the steps in ``steps`` (from after their
    batch is fetched to the next fetch, so the whole loop body counts), off while loading."""

    def __init__(self, trainer: Trainer, steps: range, on, off) -> None:
        self.trainer, self.loader, self.steps = trainer, trainer.loader, steps
        self.on, self.off = on, off

    def __iter__(self):
        return self

    def __next__(self):
        self.off()
        batch = next(self.loader)
        if self.trainer.state.step + 1 in self.steps:
            self.on()
        return batch

    def __getattr__(self, name):
        return getattr(self.loader, name)


def _step_counts(trainer: Trainer) -> list[torch.Tensor]:
    optimizer = getattr(trainer.optimizer, "_base_optimizer", trainer.optimizer)
    return [s["step"] for s in optimizer.state.values() if torch.is_tensor(s.get("step"))]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(
    ("optimizer", "precision", "loss"),
    [
        ("lookahead_radam", "fp32", "utss_only"),
        ("adamw", "fp32", "utss_only"),
        ("sgd", "fp32", "utss_only"),
        ("adamw", "fp16", "utss_only"),
        ("lookahead_radam", "fp32", "gp2"),
    ],
)
def test_non_logging_steps_read_nothing_back(
    tmp_path, monkeypatch, device, optimizer, precision, loss
):
    # Step 1 creates the optimizer state and step 6 Lookahead's slow weights (one read each);
    # 7-9 are plain steps, 10 the last (a log step).
    tree = small_tree(tmp_path, 10, log_every=0, device=device, precision=precision)
    tree["optim"] = {"name": optimizer, "grad_clip": 1.0}
    tree["loss"] = {"name": loss}
    trainer = Trainer(from_dict(tree))
    trainer.precision.defer_sync = True  # the CUDA path, also on the CPU
    reads = HostReads(monkeypatch, lambda: _step_counts(trainer))
    sync_mode = torch.cuda.set_sync_debug_mode if device == "cuda" else lambda mode: None

    def on():
        reads.active = True
        sync_mode("error")

    def off():
        sync_mode("default")
        reads.active = False

    trainer.loader = WatchedLoader(trainer, range(7, 10), on, off)
    try:
        summary = trainer.fit()
    finally:
        off()
    assert reads.calls == [], f"{len(reads.calls)} host reads, the first at:\n{reads.calls[0]}"
    assert summary["step"] == 10 and summary["num_nonfinite"] == 0


@pytest.mark.parametrize("name", depth_loss_names())
def test_every_loss_reads_nothing_back_on_a_mixed_batch(monkeypatch, name):
    l, d, m, _ = make_batch(5, b=4, h=16, w=16)
    u = torch.tensor([True, False, False, True])
    target = torch.where(u.view(-1, 1, 1, 1), d, 0.5 / d - 0.3)  # disparity rows, some <= 0
    loss = build_loss(name, **({"seed": 0} if name in ("leres", "edge_ranking") else {}))
    x = l.clone().requires_grad_(True)
    reads = HostReads(monkeypatch, lambda: ())
    reads.active = True
    per_image, _ = loss(x, target, m, u, image=torch.rand(4, 3, 16, 16))
    loss.reduce(per_image, m).backward()
    reads.active = False
    assert reads.calls == [], f"{len(reads.calls)} host reads, the first at:\n{reads.calls[0]}"
    assert torch.isfinite(x.grad).all()


def _recorded_logs(monkeypatch) -> list[tuple[str, float, int]]:
    logged = []
    add_scalar = SummaryWriter.add_scalar

    def record(writer, key, value, step, *args, **kwargs):
        logged.append((key, value, step))
        return add_scalar(writer, key, value, step, *args, **kwargs)

    monkeypatch.setattr(SummaryWriter, "add_scalar", record)
    return logged


def test_logged_scalars_are_the_means_of_the_per_step_values(tmp_path, monkeypatch):
    """The windows of the old per-step computation: each step's values read on the host at
    once, skipped steps (a non-finite loss at 2-3, a NaN gradient at 5) left out."""
    logged = _recorded_logs(monkeypatch)
    trainer = Trainer(from_dict(small_tree(tmp_path, 8, log_every=3)))
    loss_fn, expected, window, calls = trainer.loss_fn, {}, defaultdict(list), []

    def sometimes_nan(log_depth, target, mask, is_uts, image=None):
        calls.append(1)
        per_image, terms = loss_fn(log_depth, target, mask, is_uts, image=image)
        if len(calls) == 5:
            log_depth.register_hook(lambda grad: grad * math.nan)
        return (per_image * math.nan if len(calls) in (2, 3) else per_image), terms

    trainer.loss_fn = sometimes_nan
    train_step, num_nonfinite = trainer.train_step, [0]

    def per_step_reads(batch):
        result = train_step(batch)
        step = trainer.state.step + 1
        if result["nonfinite"].item():
            num_nonfinite[0] += 1
        else:
            for key, value in result["scalars"].items():
                window[key].append(float(value))
            for name, value in zip(batch["dataset"], result["per_image"].tolist()):
                if math.isfinite(value):
                    window[f"loss_by_dataset/{name}"].append(value)
        if step % 3 == 0 or step == 8:
            expected[step] = {k: sum(v) / len(v) for k, v in window.items() if v}
            expected[step]["train/nonfinite_steps"] = float(num_nonfinite[0])
            window.clear()
        return result

    trainer.train_step = per_step_reads
    summary = trainer.fit()
    assert summary["num_nonfinite"] == 3 and num_nonfinite[0] == 3
    got = defaultdict(dict)
    for key, value, step in logged:
        got[step][key] = value
    assert sorted(got) == [3, 6, 8]
    for step, values in expected.items():
        assert {k: got[step][k] for k in values} == values, step
    assert "grad_norm" in got[3] and "loss/total" in got[6]  # step 4 and 6 were finite


def _infinite(loss_fn):
    return lambda *args, **kwargs: (loss_fn(*args, **kwargs)[0] * math.inf, {})


def test_an_abort_noticed_at_the_next_log_names_the_step_it_happened_at(tmp_path):
    messages = []
    for log_every in (1, 5):
        tree = small_tree(tmp_path / str(log_every), 10, log_every=log_every)
        tree["train"]["max_consecutive_nonfinite"] = 3
        trainer = Trainer(from_dict(tree))
        trainer.loss_fn = _infinite(trainer.loss_fn)
        with pytest.raises(TrainingError, match="3 consecutive steps") as err:
            trainer.fit()
        messages.append(str(err.value))
        assert trainer.state.step == {1: 3, 5: 5}[log_every]  # noticed at the next log
        assert trainer.state.num_nonfinite == 3
    assert messages[0] == messages[1].replace("/5/", "/1/")
    assert "non-finite loss (step 3, 3 in all)" in messages[0]


def _copy(optimizer: torch.optim.Optimizer) -> list[torch.Tensor]:
    inner = getattr(optimizer, "_base_optimizer", optimizer)
    params = [p.detach().clone() for g in optimizer.param_groups for p in g["params"]]
    state = [v.clone() for s in inner.state.values() for v in s.values() if torch.is_tensor(v)]
    return params + state


def _model_and_optimizer(name: str, seed: int = 0):
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.BatchNorm1d(3))
    return model, build_optimizer(OptimConfig(name=name, weight_decay=0.01), model)


def _set_grads(model, seed: int, nan: bool = False) -> None:
    generator = torch.Generator().manual_seed(seed)
    for p in model.parameters():
        p.grad = torch.randn(p.shape, generator=generator) * (math.nan if nan else 1.0)


@pytest.mark.parametrize("name", ["adamw", "lookahead_radam", "sgd"])
@pytest.mark.parametrize("defer", [True, False])
def test_a_masked_step_is_the_plain_step_or_nothing(name, defer):
    plain, plain_opt = _model_and_optimizer(name)
    masked, masked_opt = _model_and_optimizer(name)
    step = MaskedStep(masked_opt, defer=defer)
    _set_grads(masked, 99, nan=True)
    step(torch.tensor(True))  # a skipped first step leaves no state behind
    assert not masked_opt.state and not getattr(masked_opt, "_base_optimizer", masked_opt).state
    assert all(torch.equal(a, b) for a, b in zip(masked.parameters(), plain.parameters()))
    for i in range(8):  # across Lookahead's sync at its 6th step
        _set_grads(plain, i), _set_grads(masked, i)
        plain_opt.step()
        step(torch.tensor(False))
        assert all(torch.equal(a, b) for a, b in zip(_copy(masked_opt), _copy(plain_opt)))
    before = _copy(masked_opt)
    _set_grads(masked, 123, nan=True)
    step(torch.tensor(True))
    assert all(torch.equal(a, b) for a, b in zip(_copy(masked_opt), before))


@pytest.mark.parametrize("defer", [True, False])
def test_fp16_keeps_its_scale_on_a_skipped_loss_and_lowers_it_on_inf_gradients(defer):
    model, optimizer = _model_and_optimizer("adamw")
    precision = Precision("fp16", "cpu")
    precision.defer_sync = defer
    loss = model(torch.ones(2, 4)).sum()
    precision.backward(loss * math.nan)
    precision.unscale_(optimizer)
    precision.step(optimizer, skip=torch.tensor(True))
    assert precision.scaler.get_scale() == 65536.0  # as if the step had not been tried
    weights = [p.detach().clone() for p in model.parameters()]
    precision.backward(model(torch.ones(2, 4)).sum() * 1e35)  # overflows once scaled
    precision.unscale_(optimizer)
    precision.step(optimizer, skip=torch.tensor(False))
    assert precision.scaler.get_scale() == 32768.0
    assert all(torch.equal(a, b) for a, b in zip(model.parameters(), weights))


def test_ddp_ranks_agree_on_a_stop_only_every_k_steps(tmp_path, monkeypatch):
    trainer = Trainer(from_dict(small_tree(tmp_path, 1, stop_check_every=4)))
    checked = []
    monkeypatch.setattr(distributed, "any_true", lambda flag, device: checked.append(flag))
    trainer._stop_signal = 15
    assert trainer._stop_requested()  # one process: its own flag, every step, no collective
    trainer.dist = distributed.DistInfo(rank=0, world_size=2)
    for step in range(1, 10):
        trainer.state.step = step
        trainer._stop_requested()
    assert checked == [True, True] and not trainer.loader.dataloader.pin_memory
