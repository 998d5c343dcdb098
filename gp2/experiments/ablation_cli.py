"""The paper's UTS-ratio ablation, on synthetic scenes with exact geometry (or on NYU raw).

    python scripts/ablation_uts_ratio.py --quick          # < 10 min on a 2-core CPU
    python scripts/ablation_uts_ratio.py                  # the full run, < 90 min
    python scripts/ablation_uts_ratio.py --train-dataset nyu_raw --train-root DIR \\
        --test-dataset nyu --test-root DIR                # the paper's exact setting

For each UTS ratio r it trains (a) GP² on the whole training set with a share r served as UTS and
the rest as UTSS, (b) UTS-only on that UTS share alone, and once (c) UTSS-only on everything;
same model, steps and seeds. A domain-shift variant trains GP² with a UTS part of indoor scenes
only and a UTSS part of indoor and outdoor scenes, against UTS-only on the indoor part. Every
run is scored on held-out scenes: scale-only delta1.25 error and rel, point-cloud RMSE with the
true intrinsics after scale alignment, and planarity (relative RMS plane-fit residual of each
true plane). Writes ``OUT/results.json``, ``OUT/uts_ratio.png`` (the paper's figure layout),
point-cloud pictures and PLY files, and prints the paper's claims as PASS/FAIL checks. A run
whose ``result.json`` exists is not retrained; an interrupted one resumes from its last.pt.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from gp2.experiments.ablation import (
    FULL,
    QUICK,
    Budget,
    dataset_data,
    run_ablation,
    synthetic_data,
)
from gp2.experiments.sealed import DEVELOPMENT_SPLIT, SEALED_SPLIT


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("runs/ablation_uts_ratio"))
    parser.add_argument("--quick", action="store_true", help="the < 10 min budget")
    parser.add_argument("--ratios", type=float, nargs="+", help="UTS ratios (default: budget's)")
    parser.add_argument("--steps", type=int, help="training steps per run")
    parser.add_argument("--num-train", type=int, help="training scenes")
    parser.add_argument("--num-test", type=int, help="test scenes per kind (indoor, outdoor)")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"))
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--preset", help="scene diversity preset (default, hard)")
    parser.add_argument("--model", default="unet_small")
    parser.add_argument("--seeds", help="training seeds per cell, comma-separated (0,1,2)")
    parser.add_argument("--workers", type=int, help="runs trained at once (one process each)")
    parser.add_argument("--no-domain-shift", action="store_true")
    parser.add_argument("--pictures", type=int, default=3, help="scenes to render as clouds")
    parser.add_argument("--rescore", action="store_true", help="re-score finished runs")
    parser.add_argument("--claim", default="ablation",
                        help="the claim's record in docs/results/sealed_splits.json")  # fmt: skip
    parser.add_argument(
        "--split",
        choices=(DEVELOPMENT_SPLIT, SEALED_SPLIT),
        help="synthetic scenes to score on: val (development) or the sealed test splits of "
        "docs/results/sealed_splits.json (final claims; the default budget only). Default: "
        "test for the default budget (--workers aside), val for any other",
    )
    parser.add_argument("--train-dataset", default="synthetic")
    parser.add_argument("--train-root", help="root of --train-dataset (not for synthetic)")
    parser.add_argument("--test-dataset", help="evaluation dataset (default: synthetic test)")
    parser.add_argument("--test-root")
    parser.add_argument("overrides", nargs="*", help="config overrides for every run")
    return parser.parse_args(argv)


def budget_from_args(args: argparse.Namespace) -> Budget:
    budget = QUICK if args.quick else FULL
    changes = {
        "ratios": tuple(args.ratios) if args.ratios else None,
        "steps": args.steps,
        "num_train": args.num_train,
        "num_test": args.num_test,
        "size": tuple(args.size) if args.size else None,
        "batch_size": args.batch_size,
        "preset": args.preset,
        "seeds": tuple(int(v) for v in args.seeds.split(",")) if args.seeds else None,
        "workers": args.workers,
    }
    budget = dataclasses.replace(budget, **{k: v for k, v in changes.items() if v is not None})
    if args.no_domain_shift or args.train_dataset != "synthetic":
        budget = dataclasses.replace(budget, domain_shift=False)
    return budget


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    budget = budget_from_args(args)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.train_dataset == "synthetic":
        default = dataclasses.replace(budget, workers=FULL.workers) == FULL
        split = args.split or (SEALED_SPLIT if default else DEVELOPMENT_SPLIT)
        data = synthetic_data(budget, split)
    else:
        data = dataset_data(args.train_dataset, args.train_root, args.test_dataset, args.test_root)
    report = run_ablation(
        args.out, budget, data, args.model, pictures=args.pictures, claim=args.claim,
        overrides=args.overrides, rescore=args.rescore,
    )  # fmt: skip
    print(report)
    return 0
