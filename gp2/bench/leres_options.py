"""The fast-path candidates for LeReS, each built, warmed up and timed in one interleaved run
(``docs/results/leres_fast_options.json``) and its table: TorchScript freeze and
``optimize_for_inference``, oneDNN fusion, mkldnn tensors, bf16, ``torch.compile``, with the
time each takes to build and warm up, and its largest output difference from eager.
"""

from __future__ import annotations

import copy
import signal
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from gp2.bench.latency import SCRIPT, build, ms_iqr, run_line
from gp2.bench.machine import header, loadavg, read_machine
from gp2.bench.timing import Runner, runner, summarize, time_round_robin
from gp2.models.inference import WinogradConv2d, optimize_for_inference
from gp2.tables import TABLES, load_results, markdown_table

MODEL = "leres_resnext101"
Candidate = tuple[Runner | None, dict[str, Any]]


def _traced(model: nn.Module, image: Tensor, optimize: bool) -> nn.Module:
    with torch.no_grad():
        graph = torch.jit.freeze(torch.jit.trace(model, image, check_trace=False).eval())
        return torch.jit.optimize_for_inference(graph) if optimize else graph


class _Mkldnn(nn.Module):
    """The encoder on mkldnn (blocked-layout) tensors with prepacked weights; the decoder's
    upsampling has no mkldnn kernel, so its input comes back dense."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        import torch.utils.mkldnn

        self.backbone = torch.utils.mkldnn.to_mkldnn(backbone)

    def forward(self, x: Tensor) -> list[Tensor]:
        return [f.to_dense() for f in self.backbone(x.to_mkldnn())]


def leres_options(
    model: nn.Module, image: Tensor, compile_timeout_s: float, skip: Sequence[str] = ()
) -> dict[str, Candidate]:
    """name -> (runner or None when it failed, notes incl. build + warm-up seconds)."""
    eager = model.eval()  # as the official code runs it: NCHW (LeReS's default too)
    if hasattr(eager, "channels_last"):
        eager.channels_last = False
    folded_nchw = optimize_for_inference(model, channels_last=False, frozen_graph=False)
    builders: dict[str, Callable[[], tuple[Callable, Callable]]] = {
        "eager": lambda: (eager, torch.no_grad),
        "library_fast_path": lambda: (optimize_for_inference(model), torch.inference_mode),
        "bn_fold_channels_last": lambda: (
            optimize_for_inference(model, channels_last=True, frozen_graph=False),
            torch.inference_mode),
        "bn_fold_nchw_no_winograd": lambda: (_no_winograd(model), torch.inference_mode),
        "jit_freeze": lambda: (_traced(copy.deepcopy(eager), image, False), torch.no_grad),
        "jit_freeze_optimize_for_inference": lambda: (
            _traced(copy.deepcopy(eager), image, True), torch.no_grad),
        "jit_optimize_on_fast_path": lambda: (
            _traced(folded_nchw, image, True), torch.no_grad),
        "mkldnn_encoder": lambda: (_with_mkldnn_encoder(model), torch.no_grad),
        "bf16_autocast": lambda: (_bf16(_no_winograd(model)), torch.inference_mode),
    }  # fmt: skip
    out = {name: _build_timed(make, image) for name, make in builders.items() if name not in skip}
    if "onednn_fusion" not in skip:
        out["onednn_fusion"] = _onednn_fusion(eager, image)
    if "torch_compile" not in skip:
        out["torch_compile"] = _compile_timed(
            optimize_for_inference(model, frozen_graph=False), image, compile_timeout_s
        )
    return out


def _no_winograd(model: nn.Module) -> nn.Module:
    fast = optimize_for_inference(model, channels_last=False, frozen_graph=False)
    for module in list(fast.modules()):
        for name, child in list(module.named_children()):
            if isinstance(child, WinogradConv2d):
                setattr(module, name, child.conv)
    return fast


def _with_mkldnn_encoder(model: nn.Module) -> nn.Module:
    fast = _no_winograd(model)
    fast.backbone = _Mkldnn(fast.backbone)
    return fast


def _bf16(module: nn.Module) -> Callable[[Tensor], Tensor]:
    def run(x: Tensor) -> Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return module(x).float()

    return run


def _build_timed(make: Callable, image: Tensor, warm_calls: int = 2) -> Candidate:
    """Build one candidate and run it ``warm_calls`` times; the seconds both take."""
    start = time.perf_counter()
    try:
        module, context = make()
        run = runner(module, image, context)
        for _ in range(warm_calls):
            run()
    except Exception as error:  # a candidate that does not build is a result, not a crash
        return None, {"error": f"{type(error).__name__}: {error}"[:300]}
    return run, {"build_and_warmup_s": time.perf_counter() - start}


def _onednn_fusion(eager: nn.Module, image: Tensor) -> Candidate:
    """oneDNN Graph fusion: a frozen trace run with the fuser on; it rewrites the graph on the
    first (profiling) calls, so those count as warm-up."""
    torch.jit.enable_onednn_fusion(True)
    try:
        return _build_timed(lambda: (_traced(copy.deepcopy(eager), image, False), torch.no_grad),
                            image, warm_calls=3)  # fmt: skip
    finally:
        torch.jit.enable_onednn_fusion(False)


def _compile_timed(model: nn.Module, image: Tensor, timeout_s: float) -> Candidate:
    """``torch.compile`` (inductor), its first calls timed as its compile time, stopped at
    ``timeout_s`` by SIGALRM (the compile runs in this thread). The alarm repeats every few
    seconds, in case a compile step catches one; a build that ran past the limit counts as
    failed even if it returns."""
    import torch._inductor.config

    # Compile in this process: no worker pool left compiling (and stealing CPU from the timed
    # loop) after a timeout.
    torch._inductor.config.compile_threads = 1

    def give_up(*_: Any) -> None:
        raise TimeoutError(f"torch.compile still compiling after {timeout_s:.0f} s")

    previous = signal.signal(signal.SIGALRM, give_up)
    signal.setitimer(signal.ITIMER_REAL, timeout_s, 5.0)
    try:
        run, notes = _build_timed(lambda: (torch.compile(model), torch.inference_mode), image)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    if notes.get("build_and_warmup_s", 0.0) > timeout_s:
        return None, {"error": f"TimeoutError: past the {timeout_s:.0f} s limit", **notes}
    return run, notes


def options_report(
    argv: Sequence[str],
    device: str = "cpu",
    size: int = 384,
    runs: int = 10,
    warmup: int = 2,
    compile_timeout_s: float = 300.0,
    skip: Sequence[str] = (),
) -> dict[str, Any]:
    """The LeReS options JSON: header, settings, load average, each candidate's timing stats,
    speed-up over eager and largest output difference, or why it failed."""
    image = torch.rand(1, 3, size, size, device=device)
    model = build(MODEL, image.device)
    load_before = loadavg()
    built = leres_options(model, image, compile_timeout_s, skip)
    fns = {name: fn for name, (fn, _) in built.items() if fn is not None}
    times = time_round_robin(fns, runs, warmup, image.device)
    reference = fns["eager"]()
    options = {}
    for name, (fn, notes) in built.items():
        options[name] = dict(notes)
        if fn is not None:
            options[name].update(summarize(times[name]))
            options[name]["speedup_vs_eager"] = (
                statistics.median(times["eager"]) / options[name]["median_ms"]
            )
            options[name]["max_abs_diff"] = (fn().float() - reference).abs().max().item()
    return {
        **header(SCRIPT, argv, device),
        "settings": {"size": size, "batch": 1, "runs": runs, "warmup": warmup},
        "model": MODEL,
        "loadavg_before_after": [load_before, loadavg()],
        "options": options,
    }


def options_lines(report: Mapping[str, Any]) -> list[str]:
    """The report as the lines the benchmark prints."""
    machine = read_machine(report)
    lines = [f"LeReS fast-path options; {machine['cpu']}, {machine['threads']} thread(s); "
             "median ms [IQR]"]  # fmt: skip
    for name, r in report["options"].items():
        if "median_ms" not in r:
            lines.append(f"{name:36s} failed: {r.get('error')}")
            continue
        lines.append(f"{name:36s} {r['median_ms']:9.1f} [{r['iqr_ms']:.1f}]  "
                     f"{r['speedup_vs_eager']:.2f}x  max|diff| {r['max_abs_diff']:.1e}  "
                     f"build+warm-up {r['build_and_warmup_s']:.1f} s")  # fmt: skip
    return lines


def cpu_features(machine: Mapping[str, Any]) -> str:
    """The CPU features that decide bf16 and Winograd speed, as ``name value`` pairs."""
    features = dict(machine.get("cpu_flags", {}))
    features.update({k: machine[k] for k in ("torch_cpu_capability", "nnpack") if k in machine})
    return ", ".join(f"{k} {v}" for k, v in features.items())


@TABLES.register("leres_fast_options")
def leres_fast_options_table(results_dir: Path) -> str:
    """Each LeReS fast-path candidate from one interleaved run: speed-up, build + warm-up time,
    and its largest output difference from eager."""
    data = load_results(results_dir, "leres_fast_options.json")
    rows = []
    for name, r in data["options"].items():
        if "median_ms" not in r:
            rows.append([f"`{name}`", "failed", "–", "–", "–", r.get("error", "–")])
            continue
        rows.append([
            f"`{name}`",
            ms_iqr(r),
            f"{r['speedup_vs_eager']:.2f}×",
            f"{r['max_abs_diff']:.1e}",
            f"{r['build_and_warmup_s']:.1f}",
            "",
        ])  # fmt: skip
    header_ = ["option", "ms [IQR]", "vs eager", "max abs diff", "build + warm-up s", "note"]
    features = cpu_features(read_machine(data))
    return run_line(data) + f"CPU features: {features}.\n\n" + markdown_table(header_, rows)
