"""Latency of the depth models, as in the paper's table: 384x384, batch 1, after warm-up; the
JSON it writes (``docs/results/latency*.json``) and the tables made of it.

The modes of a model (:data:`MODES`), all (model, mode) pairs timed in ONE round-robin loop
(:func:`gp2.bench.timing.time_round_robin`), so the ratios between modes, between models and
against the official code come from one run:

- ``default``: the model as :func:`gp2.models.build_model` returns it, under
  ``torch.inference_mode``: the default path (``predict``, ``scripts/eval.py``), in the layout
  :func:`gp2.models.inference.inference_layout` picks;
- ``eager``: the same module in NCHW under ``torch.no_grad``: as the official code runs it;
- ``channels_last``: the same module in NHWC under ``torch.no_grad`` (with ``eager``: both
  layouts of the plain module, the evidence for the default's choice);
- ``fast``: ``gp2.models.optimize_for_inference`` under ``torch.inference_mode``;
- ``fast_alt``: the fast path with the other frozen-graph choice (unfrozen where the model asks
  for a frozen graph, frozen where it does not): the measured reason for each model's choice;
- ``official``: the official implementation (:mod:`gp2.bench.official`), with ``official``.

Every mode but the reference (``eager`` when timed, else ``default``) records its largest
output difference from it (``max_abs_diff``). A fast entry's ``build_s`` is what it costs to
build: the ``optimize_for_inference`` copy plus, with a frozen graph, that graph's trace, freeze
and optimisation on its first call (``frozen_graph_build_s``, per input shape). Every entry's
``warmup_ms`` are its untimed first calls (TorchScript profiles a frozen graph on its first run
and optimises it on the second). ``leres_pcm`` uses the PCM's own initialisation unless a
trained PCM is given: its cost depends on the PCM's architecture, not on its weights.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from gp2.bench.machine import header, loadavg, read_machine
from gp2.bench.official import OFFICIAL_FACTORIES, official_models, official_runner, official_source
from gp2.bench.timing import Runner, runner, summarize, time_round_robin
from gp2.models import build_model
from gp2.models.inference import FrozenGraph, frozen_build_seconds, optimize_for_inference
from gp2.models.pcm import LeReSPCM, load_pcm
from gp2.tables import TABLES, fmt, fmt_loadavg, load_results, markdown_table

SCRIPT = "benchmark_latency.py"
DEFAULT_MODELS = ("lite0_lrn", "b5_lrn", "leres_resnext101", "leres_pcm")
MODES = ("default", "eager", "channels_last", "fast", "fast_alt", "official")
DEFAULT_MODES = ("default", "eager", "fast", "fast_alt")
# The paper's GPU ratios (Table 4 of the GP² paper): model a's latency / model b's.
PAPER_RATIOS = {
    ("lite0_lrn", "leres_resnext101"): 0.25,
    ("b5_lrn", "leres_resnext101"): 0.78,
    ("leres_resnext101", "leres_pcm"): 0.22,
}


def build(name: str, device: torch.device, pcm_checkpoint: Path | None = None) -> nn.Module:
    """``build_model(name)`` (seed 0) in eval mode on ``device``; ``leres_pcm`` with the PCM of
    ``pcm_checkpoint`` where given."""
    torch.manual_seed(0)
    model = build_model(name)
    if pcm_checkpoint is not None and isinstance(model, LeReSPCM):
        model.pcm = load_pcm(pcm_checkpoint)
    return model.to(device).eval()


def check_modes(modes: Sequence[str]) -> None:
    """``ValueError`` for an unknown mode or ``fast_alt`` without ``fast``."""
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ValueError(f"unknown --modes {unknown}; choose from {', '.join(MODES)}")
    if "fast_alt" in modes and "fast" not in modes:
        raise ValueError("--modes fast_alt needs fast too (its graph choice is fast's other one)")


def layout_runners(model: nn.Module, image: torch.Tensor, modes: Sequence[str]) -> dict:
    """mode -> runner of the plain module: ``default`` in its own layout, ``eager`` NCHW,
    ``channels_last`` NHWC (a model without the switch runs as it is)."""
    switch = hasattr(model, "channels_last")
    default = model.channels_last if switch else None
    layouts = {"default": (torch.inference_mode, default), "eager": (torch.no_grad, False),
               "channels_last": (torch.no_grad, True)}  # fmt: skip
    return {
        mode: runner(model, image, context, layout if switch else None)
        for mode, (context, layout) in layouts.items()
        if mode in modes
    }


def fast_variants(model: nn.Module, modes: Sequence[str]) -> dict[str, tuple[nn.Module, float]]:
    """``fast`` (the library's choice) and ``fast_alt`` (the other frozen-graph choice), those
    of them in ``modes``, each with the seconds ``optimize_for_inference`` took."""
    out: dict[str, tuple[nn.Module, float]] = {}
    for mode in ("fast", "fast_alt"):
        if mode not in modes:
            continue
        frozen = None if mode == "fast" else not has_frozen_graph(out["fast"][0])
        start = time.perf_counter()
        fast = optimize_for_inference(model, frozen_graph=frozen)
        out[mode] = fast, time.perf_counter() - start
    return out


def has_frozen_graph(model: nn.Module) -> bool:
    """Whether ``model`` runs (part of itself as) a :class:`FrozenGraph`."""
    return any(isinstance(m, FrozenGraph) for m in model.modules())


def _build_cost(fast: nn.Module, prepare_s: float) -> dict[str, Any]:
    """Whether ``fast`` runs a frozen graph, and the seconds it cost before its timed calls."""
    graphs = frozen_build_seconds(fast)
    out = {"frozen_graph": has_frozen_graph(fast), "build_s": prepare_s + sum(graphs.values())}
    if graphs:
        out["frozen_graph_build_s"] = graphs
    return out


def benchmark(
    models: Sequence[str],
    modes: Sequence[str],
    image: torch.Tensor,
    runs: int,
    warmup: int,
    official: Path | None = None,
    pcm_checkpoint: Path | None = None,
) -> dict[str, dict[str, Any]]:
    """model -> mode -> timing stats (ms), build cost and output difference, from one
    round-robin loop over every (model, mode) pair."""
    check_modes(modes)
    package = official_models(official) if official and "official" in modes else None
    fns: dict[tuple[str, str], Runner] = {}
    outputs: dict[tuple[str, str], Runner] = {}
    costs: dict[tuple[str, str], tuple[nn.Module, float]] = {}
    for name in models:
        model = build(name, image.device, pcm_checkpoint)
        if package is not None and name in OFFICIAL_FACTORIES:
            fns[(name, "official")], outputs[(name, "official")] = official_runner(
                package, name, model, image
            )
        for mode, (fast, seconds) in fast_variants(model, modes).items():
            costs[(name, mode)] = fast, seconds
            fns[(name, mode)] = runner(fast, image, torch.inference_mode)
        for mode, run in layout_runners(model, image, modes).items():
            fns[(name, mode)] = run
    warmup_ms: dict[tuple[str, str], list[float]] = {}
    times = time_round_robin(fns, runs, warmup, image.device, warmup_ms)
    reference = "eager" if "eager" in modes else "default"
    results: dict[str, dict[str, Any]] = {name: {} for name in models}
    for (name, mode), fn in fns.items():
        entry = results[name][mode] = summarize(times[(name, mode)])
        entry["warmup_ms"] = [round(t, 2) for t in warmup_ms.get((name, mode), [])]
        if (name, mode) in costs:
            entry.update(_build_cost(*costs[(name, mode)]))
        if mode != reference and (name, reference) in fns:
            output = outputs.get((name, mode), fn)().float()
            diff = (output - fns[(name, reference)]().float()).abs().max().item()
            entry["max_abs_diff"] = diff
    return results


def ratios(results: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Speed-ups between the modes of each model (``speedup_<a>_vs_<b>``: b's time / a's),
    official / gp2 where measured, and the cross-model ratios beside the paper's."""
    med = {(n, m): r[m]["median_ms"] for n, r in results.items() for m in r}
    out: dict[str, Any] = {}
    for a, b in (("fast", "eager"), ("default", "eager"), ("channels_last", "eager"),
                 ("fast", "default")):  # fmt: skip
        speedups = {n: med[n, b] / med[n, a] for n in results if (n, a) in med and (n, b) in med}
        if speedups:
            out[f"speedup_{a}_vs_{b}"] = speedups
    out["cross_model"] = []
    for gp2_mode in ("eager", "default"):
        official = {n: med[n, "official"] / med[n, gp2_mode] for n in results
                    if (n, "official") in med and (n, gp2_mode) in med}  # fmt: skip
        if official:
            out[f"official_over_gp2_{gp2_mode}"] = official
    for (a, b), paper in PAPER_RATIOS.items():
        if a in results and b in results:
            row: dict[str, Any] = {"a": a, "b": b, "paper_gpu": paper}
            for mode in ("eager", "fast", "default"):
                if (a, mode) in med and (b, mode) in med:
                    row[mode] = med[a, mode] / med[b, mode]
            out["cross_model"].append(row)
    return out


def latency_report(
    models: Sequence[str],
    argv: Sequence[str],
    modes: Sequence[str] = DEFAULT_MODES,
    device: str = "cpu",
    size: int = 384,
    runs: int = 10,
    warmup: int = 2,
    official: Path | None = None,
    pcm_checkpoint: Path | None = None,
    previous: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The latency JSON of one run: header (``argv`` as typed), settings, the load average
    before and after, per-model results, ratios; the official checkout's source where it ran,
    and ``previous``'s dated ``official_record`` carried over."""
    modes = [*modes, "official"] if official and "official" not in modes else list(modes)
    load_before = loadavg()
    image = torch.rand(1, 3, size, size, device=device)
    results = benchmark(models, modes, image, runs, warmup, official, pcm_checkpoint)
    report = {
        **header(SCRIPT, argv, device),
        "settings": {"size": size, "batch": 1, "runs": runs, "warmup": warmup, "modes": modes},
        "loadavg_before_after": [load_before, loadavg()],
        "models": results,
        "ratios": ratios(results),
        "pcm_weights": str(pcm_checkpoint) if pcm_checkpoint else "PCM's own init",
    }
    if official:
        report["official_source"] = official_source(official)
    if previous and "official_record" in previous:
        report["official_record"] = previous["official_record"]
    return report


def latency_lines(report: Mapping[str, Any]) -> list[str]:
    """The report as the lines the benchmark prints."""
    machine = read_machine(report)
    lines = [f"{machine['cpu']}, {machine['threads']} thread(s); torch {machine['torch']}; "
             "median ms [IQR]"]  # fmt: skip
    for name, modes in report["models"].items():
        cells = [f"{mode} {r['median_ms']:.1f} [{r['iqr_ms']:.1f}]" for mode, r in modes.items()]
        diffs = [f"{m} max|diff| {r['max_abs_diff']:.1e}" for m, r in modes.items()
                 if "max_abs_diff" in r]  # fmt: skip
        build = [f"{m} build {r['build_s']:.1f} s" for m, r in modes.items() if "build_s" in r]
        lines.append(f"{name:18s} " + ", ".join(cells + diffs + build))
    for key, values in report["ratios"].items():
        if key != "cross_model":
            lines += [f"{key} {name}: {ratio:.2f}x" for name, ratio in values.items()]
    for name, ratio in report.get("guard_ratios", {}).items():
        lines.append(f"guarded ratio {name}: {ratio:.2f}")
    if "official_source" in report:
        lines.append(f"official code: {report['official_source']}")
    for row in report["ratios"]["cross_model"]:
        measured = ", ".join(f"{m} {row[m]:.2f}" for m in ("eager", "fast", "default") if m in row)
        paper = f"(paper, GPU: {row['paper_gpu']:.2f})"
        lines.append(f"ratio {row['a']}/{row['b']}: {measured} {paper}")
    return lines


# --- tables (docs/results/latency*.json) --------------------------------------------------------

LATENCY_LABELS = {
    "lite0_lrn": "Lite0-LRN",
    "b5_lrn": "B5-LRN",
    "leres_resnext101": "LeReS (ResNeXt-101)",
    "leres_pcm": "LeReS + PCM",
    "unet_small": "U-Net (small)",
}


def _label(name: str) -> str:
    return LATENCY_LABELS.get(name, name)


def ms_iqr(stats: Mapping[str, Any] | None) -> str:
    """``median [IQR]`` in whole ms; an en dash when not measured."""
    if not stats:
        return "–"
    return f"{stats['median_ms']:.0f} [{stats['iqr_ms']:.0f}]"


def run_line(data: Mapping[str, Any]) -> str:
    """How a latency-style run was made: command, date, machine, settings, load average."""
    m, s = read_machine(data), data["settings"]
    return (
        f"`{data['command']}` on {data['date'][:10]}: {m['cpu']} ({m['cpu_count']} cores, "
        f"{m['threads']} thread), torch {m['torch']}, {s['size']}×{s['size']}, batch "
        f"{s['batch']}, {s['runs']} interleaved rounds after {s['warmup']} warm-up call(s) each; "
        f"load average before/after {fmt_loadavg(_rounded(data['loadavg_before_after'][0]))} / "
        f"{fmt_loadavg(_rounded(data['loadavg_before_after'][1]))}.\n\n"
    )


def _rounded(values: Sequence[float] | None) -> list[float] | None:
    return None if values is None else [round(v, 2) for v in values]


def _official_cell(name: str, modes: Mapping[str, Any], record: Mapping[str, Any]) -> str:
    if "official" in modes:
        return ms_iqr(modes["official"])
    old = record.get("models", {}).get(name)
    return f"{old['official_eager_ms']:.0f}†" if old else "–"


def _default_cells(modes: Mapping[str, Any]) -> list[str]:
    """The default path's time and its speed-up over eager (NCHW)."""
    default, eager = modes.get("default"), modes["eager"]
    if not default:
        return ["–", "–"]
    return [ms_iqr(default), f"{eager['median_ms'] / default['median_ms']:.2f}×"]


@TABLES.register("latency")
def latency_table(results_dir: Path) -> str:
    """Median ms [IQR] per model and mode from one interleaved run (the default path where the
    run timed it), the fast path's build cost, the official implementation where measured in
    that run (else the dated record, marked †), and the cross-model ratios."""
    data = load_results(results_dir, "latency.json")
    record = data.get("official_record", {})
    with_default = any("default" in modes for modes in data["models"].values())
    rows = []
    for name, modes in data["models"].items():
        eager, fast = modes["eager"], modes["fast"]
        rows.append([
            _label(name),
            ms_iqr(eager),
            *(_default_cells(modes) if with_default else []),
            ms_iqr(fast),
            f"{eager['median_ms'] / fast['median_ms']:.2f}×",
            _build_cell(fast),
            f"{fast['max_abs_diff']:.1e}",
            _other_graph_cell(modes),
            _official_cell(name, modes, record),
        ])  # fmt: skip
    header = ["model", "eager ms [IQR]",
              *(["default ms [IQR]", "default/eager"] if with_default else []),
              "fast ms [IQR]", "fast/eager", "fast build + warm-up calls s",
              "max abs diff (fast)", "other graph choice ms [IQR]",
              "official implementation ms [IQR]"]  # fmt: skip
    lines = [run_line(data), markdown_table(header, rows), "\n"]
    for row in data["ratios"]["cross_model"]:
        default = f", {fmt(row['default'], 2)} default" if "default" in row else ""
        lines.append(f"- {_label(row['a'])} / {_label(row['b'])}: {fmt(row['eager'], 2)} eager, "
                     f"{fmt(row['fast'], 2)} fast{default} "
                     f"(the paper's GPU figure: {fmt(row['paper_gpu'], 2)}).\n")  # fmt: skip
    lines.append(f"- PCM weights: {data['pcm_weights']}.\n")
    measured = {n: m["official"] for n, m in data["models"].items() if "official" in m}
    if measured:
        lines.append(_official_measured_line(measured, data))
    elif record:
        lines.append("\n" + _official_record_line(record))
    return "".join(lines)


def _build_cell(fast: Mapping[str, Any]) -> str:
    if "build_s" not in fast:
        return "–"
    return f"{fast['build_s']:.1f} + {sum(fast.get('warmup_ms', [])) / 1e3:.1f}"


def _other_graph_cell(modes: Mapping[str, Any]) -> str:
    """The fast path with the other frozen-graph choice, which says why the model has its own."""
    alt = modes.get("fast_alt")
    if not alt:
        return "–"
    return f"{'frozen' if alt['frozen_graph'] else 'not frozen'}: {ms_iqr(alt)}"


def _official_measured_line(measured: Mapping[str, Any], data: Mapping[str, Any]) -> str:
    """The official rows' source and their agreement with gp2's eager output."""
    source = data.get("official_source", {})
    deps = ", ".join(f"{k} {v}" for k, v in source.get("dependencies", {}).items())
    commit = source.get("commit") or "an unknown commit"
    speed = "; ".join(
        f"{_label(n)} {data['ratios']['official_over_gp2_eager'][n]:.2f}× gp2 "
        f"eager's time, max abs diff from it {r['max_abs_diff']:.1e}"
        for n, r in measured.items()
    )
    return (
        f"- Official implementation (measured in this run, the same weights): "
        f"SamsungLabs/geometry-preserving-de at {commit[:12]} ({deps}): {speed}.\n"
    )


def _official_record_line(record: Mapping[str, Any]) -> str:
    parts = [
        f"{_label(n)} official {r['official_eager_ms']:.0f} ms vs gp2 eager "
        f"{r['gp2_eager_ms']:.0f} / fast {r['gp2_fast_ms']:.0f} ms "
        f"({r['official_eager_ms'] / r['gp2_eager_ms']:.1f}× faster eager)"
        for n, r in record["models"].items()
    ]
    head = f"† Official implementation, {record['date']}, {record['machine']}, {record['settings']}"
    return f"{head}: " + "; ".join(parts) + f". Source: {record['source']}.\n"


def modes_table(file_name: str) -> Any:
    """A renderer of the run in ``file_name``: each model's time per mode, in :data:`MODES`
    order, then each mode's speed-up over the run's reference mode (``eager`` when timed, else
    ``default``) and its largest output difference from it."""

    def render(results_dir: Path) -> str:
        data = load_results(results_dir, file_name)
        timed = [m for m in MODES if any(m in r for r in data["models"].values())]
        reference = "eager" if "eager" in timed else "default"
        others = [m for m in timed if m != reference]
        rows = []
        for name, modes in data["models"].items():
            ref = modes[reference]["median_ms"]
            rows.append([
                _label(name),
                *(ms_iqr(modes.get(m)) for m in timed),
                *(f"{ref / modes[m]['median_ms']:.2f}×" if m in modes else "–" for m in others),
                *(f"{modes[m]['max_abs_diff']:.1e}" if m in modes else "–" for m in others),
            ])  # fmt: skip
        header = ["model", *(f"{m} ms [IQR]" for m in timed),
                  *(f"{m} vs {reference}" for m in others),
                  *(f"max abs diff {m} vs {reference}" for m in others)]  # fmt: skip
        return run_line(data) + markdown_table(header, rows)

    return render


# The layout measurements behind gp2.models.inference.inference_layout: the LRN presets and the
# U-Net (default NHWC, eager NCHW, fast), and LeReS in both layouts.
TABLES.register("latency_layout")(modes_table("latency_layout.json"))
TABLES.register("latency_layout_leres")(modes_table("latency_layout_leres.json"))
# The timm encoders under the LRN decoder (384 px) and the DINOv2 DPT presets (378 px: 27 patches).
TABLES.register("latency_backbones")(modes_table("latency_backbones.json"))
TABLES.register("latency_backbones_vit")(modes_table("latency_backbones_vit.json"))
