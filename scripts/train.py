"""Train a gp2 model: ``python scripts/train.py --config NAME [key=value ...]``.

NAME is ``configs/NAME(.yaml)`` or a path; overrides are dotted keys typed by the schema
(``train.max_steps=200 train.run_dir=runs/x``); ``--debug`` shows the traceback of an error.
Under ``torchrun`` each process is one rank. The run writes ``run_dir/results.json`` and prints
its summary. Re-running the same command resumes from ``last.pt`` (and says so); a finished run
says so and changes nothing. A config with a ``demo:`` section also trains the baselines its
``demo.compare`` lists, with only the loss changed, and prints a table comparing them.
A run stopped by SIGTERM / SIGINT saves ``last.pt`` and exits 143 / 130 (128 + the signal), so
``train && eval`` does not go on.
"""

from __future__ import annotations

import argparse
import sys

from gp2.cli import run
from gp2.engine import distributed
from gp2.engine.summary import format_summary
from gp2.engine.trainer import Trainer
from gp2.experiments.demo import format_summary as format_demo
from gp2.experiments.demo import load_experiment, run_experiment


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--config", required=True, help="configs/NAME(.yaml) or a path")
    parser.add_argument("overrides", nargs="*", help="dotted key=value, e.g. train.max_steps=200")
    args = parser.parse_args(argv)
    try:
        cfg, demo = load_experiment(args.config, args.overrides)
        if demo is None:
            results = {cfg.loss.name: Trainer(cfg).fit()}
        else:
            results = run_experiment(cfg, demo)
    finally:
        distributed.cleanup()
    signals = [r["signal"] for r in results.values() if r.get("signal")]
    if signals:
        return 128 + signals[0]
    if distributed.is_main_process():
        print(format_summary(results) if demo is None else format_demo(results, cfg, demo))
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
