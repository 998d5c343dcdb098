"""Latency of the depth models (gp2.bench.latency): every (model, mode) in one round-robin loop.

python scripts/benchmark_latency.py [--models ...] [--modes default eager fast fast_alt]
    [--runs 10] [--warmup 2] [--threads 1] [--official PATH] [--json FILE]
python scripts/benchmark_latency.py --guard          # exit 1 if a ratio dropped > 15 %
python scripts/benchmark_latency.py --make-baseline  # writes docs/results/latency_baseline.json
python scripts/benchmark_latency.py --leres-options [--compile-timeout 300] [--json FILE]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from gp2.bench import guard
from gp2.bench.latency import DEFAULT_MODELS, DEFAULT_MODES, MODES, latency_lines, latency_report
from gp2.bench.leres_options import options_lines, options_report
from gp2.cli import run
from gp2.fileio import write_json
from gp2.tables import load_results

BASELINE = Path(__file__).resolve().parents[1] / "docs" / "results" / guard.BASELINE_FILE


def parse(argv: list[str]) -> argparse.Namespace:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=formatter)
    add = parser.add_argument
    add("--models", nargs="+", help=f"default: {' '.join(DEFAULT_MODELS)}; --guard: the baseline's")
    add("--modes", nargs="+", default=list(DEFAULT_MODES), choices=MODES)
    add("--device", default="cpu")
    add("--runs", type=int, help="timed rounds (default 10; --guard: the baseline's)")
    add("--warmup", type=int, help="untimed calls per entry (default 2; --guard: the baseline's)")
    add("--threads", type=int, help="CPU threads (default torch's; --guard: the baseline's)")
    add("--size", type=int, help="input side, pixels (default 384; --guard: the baseline's)")
    add("--official", type=Path, help="geometry-preserving-de checkout (--guard: or the env)")
    add("--pcm-checkpoint", type=Path, help="trained PCM for leres_pcm (default: its own init)")
    add("--json", type=Path, help="write the figures here")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--guard", action="store_true", help="rerun --baseline; fail on a drop")
    what.add_argument("--make-baseline", action="store_true", help="write --baseline anew")
    what.add_argument("--leres-options", action="store_true", help="LeReS fast-path candidates")
    add("--baseline", type=Path, default=BASELINE, help="the guard's baseline")
    add("--compile-timeout", type=float, default=300.0, help="torch.compile's limit, seconds")
    add("--skip-options", nargs="*", default=[], help="--leres-options candidates not to build")
    return parser.parse_args(argv)


def main(argv: list[str]) -> int:
    args = parse(argv)
    baseline = load_results(args.baseline.parent, args.baseline.name) if args.guard else None
    for key, value in guard.run_defaults(baseline, args.make_baseline).items():
        setattr(args, key, value if getattr(args, key) is None else getattr(args, key))
    if args.threads:  # before the first conv: NNPACK sizes its thread pool once, from this
        torch.set_num_threads(args.threads)
    common = {"size": args.size, "runs": args.runs, "warmup": args.warmup}
    if args.guard or args.make_baseline:
        report = guard.guard_run(argv, args.models, official=args.official, **common)
        print("\n".join(latency_lines(report)))
        if args.make_baseline:
            write_json(args.baseline, report)
            print(f"wrote {args.baseline}")
            return 0
        lines, passed = guard.check(baseline, report)
        print("\n".join(lines))
        return 0 if passed else 1
    if args.leres_options:
        report = options_report(
            argv, args.device, compile_timeout_s=args.compile_timeout, skip=args.skip_options,
            **common,
        )  # fmt: skip
        print("\n".join(options_lines(report)))
    else:
        old = args.json and args.json.is_file()
        previous = load_results(args.json.parent, args.json.name) if old else {}
        report = latency_report(
            args.models, argv, args.modes, args.device, official=args.official,
            pcm_checkpoint=args.pcm_checkpoint, previous=previous, **common,
        )  # fmt: skip
        print("\n".join(latency_lines(report)))
    if args.json:
        write_json(args.json, report)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
