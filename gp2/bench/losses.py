"""Forward+backward time of every registered loss, batched vs a per-image Python loop.

Both are measured side by side in one run on the same inputs, so the ratio is meaningful even
on a busy machine (the absolute times are not). The loop baseline is, for the losses over a
pixel set (L_UTS, L_UTSS, GP², MiDaS SSI, SILog, ILNR), plain torch ops on each image's valid
pixels; for the others (gradients, ranking) it is the same loss called on one image at a time.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Iterator, Sequence

import torch

from gp2.losses import build_loss


def _std_norm(x: torch.Tensor) -> torch.Tensor:
    return (x - x.mean()) / torch.sqrt(x.var(unbiased=False) + 1e-12)


def _mad_norm(x: torch.Tensor) -> torch.Tensor:
    med = x.median()
    return (x - med) / (x - med).abs().mean().clamp(min=1e-6)


def _uts(l, d):
    r = l - torch.log(d)
    return (r - r.median()).abs().mean()


def _utss(l, disp):
    return (_std_norm(torch.exp(-l)) - _std_norm(disp)).abs().mean()


def _midas_ssi(l, disp):
    res = (_mad_norm(torch.exp(-l)) - _mad_norm(disp)).abs()
    return res.sort().values[: math.floor(0.8 * res.numel())].sum() / (2 * res.numel())


def _silog(l, d):
    g = l - torch.log(d)
    return (g**2).mean() - g.mean() ** 2


def _ilnr(p, g):
    s = g.sort().values
    k = math.floor(0.1 * s.numel())
    kept = s[k : s.numel() - k]
    gh = (g - kept.mean()) / (kept.std(unbiased=False) + 1e-8)
    return (gh - p).abs().mean() + (torch.tanh(gh / 100) - torch.tanh(p / 100)).abs().mean()


def _on_pixels(name: str):
    """Per-image plain-op reference on valid pixels ``(l, target, is_uts) -> scalar``, if any."""
    disparity = lambda t, uts: 1.0 / t if uts else t  # noqa: E731
    table = {
        "gp2": lambda l, t, u: (_uts(l, t) if u else 0.0) + _utss(l, disparity(t, u)),
        "uts_only": lambda l, t, u: _uts(l, t) if u else l.sum() * 0,
        "utss_only": lambda l, t, u: _utss(l, disparity(t, u)),
        "midas_ssi": lambda l, t, u: _midas_ssi(l, disparity(t, u)),
        "silog": lambda l, t, u: _silog(l, t) if u else l.sum() * 0,
        "ilnr": lambda l, t, u: _ilnr(l, t) if u else l.sum() * 0,
    }
    table["uts"], table["utss"] = table["uts_only"], table["utss_only"]
    return table.get(name)


def loop_baseline(name: str) -> tuple[str, Callable]:
    """``(kind, fn)`` computing the batch mean by a Python loop over images."""
    reference = _on_pixels(name)
    if reference is not None:

        def plain(l, t, m, u):
            return sum(reference(l[i][m[i]], t[i][m[i]], bool(u[i])) for i in range(l.shape[0]))

        return "plain ops", plain
    loss = build_loss(name, seed=0) if name in ("leres", "edge_ranking") else build_loss(name)

    def one_by_one(l, t, m, u):
        b = l.shape[0]
        return sum(
            loss(l[i : i + 1], t[i : i + 1], m[i : i + 1], u[i : i + 1])[0] for i in range(b)
        )

    return "B=1 calls", one_by_one


def make_inputs(batch: int, size: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(batch, 1, size // 16, size // 16, generator=g)
    depth = 1 + 9 * torch.nn.functional.interpolate(coarse, size=(size, size), mode="bilinear")
    log_depth = torch.log(depth) + 0.2 * torch.randn(batch, 1, size, size, generator=g)
    mask = torch.rand(batch, 1, size, size, generator=g) < 0.8
    is_uts = torch.arange(batch) % 2 == 0
    return log_depth, depth, mask, is_uts


def time_fwd_bwd(fn: Callable, inputs, repeats: int) -> tuple[float, float]:
    """Median seconds of ``fn(...)`` forward + backward (after one warm-up call), and its value."""
    log_depth, target, mask, is_uts = inputs
    times = []
    for i in range(repeats + 1):
        l = log_depth.clone().requires_grad_(True)
        start = time.perf_counter()
        value = fn(l, target, mask, is_uts)
        value.backward()
        if i:
            times.append(time.perf_counter() - start)
    return statistics.median(times), value.item()


def compare_losses(
    names: Sequence[str], inputs, repeats: int
) -> Iterator[tuple[str, float, float, bool, str]]:
    """Per loss, as it is measured: (name, batched s, loop s, same value, loop kind), each a
    median of ``repeats``. Sampling losses draw other pairs per call, so only the deterministic
    ones must agree."""
    batch = inputs[0].shape[0]
    for name in names:
        seeded = {"seed": 0} if name in ("leres", "edge_ranking") else {}
        loss = build_loss(name, **seeded)
        batched = lambda l, t, m, u, loss=loss: loss.reduce(loss(l, t, m, u)[0], m)  # noqa: E731
        kind, loop = loop_baseline(name)
        t_batched, v_batched = time_fwd_bwd(batched, inputs, repeats)
        t_loop, v_loop = time_fwd_bwd(loop, inputs, repeats)
        same = math.isclose(v_loop / batch, v_batched, rel_tol=1e-3, abs_tol=1e-6)
        yield name, t_batched, t_loop, same, kind
