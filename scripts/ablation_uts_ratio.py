"""The paper's UTS-ratio ablation, on synthetic scenes with exact geometry (or on NYU raw).

    python scripts/ablation_uts_ratio.py --quick          # < 10 min on a 2-core CPU
    python scripts/ablation_uts_ratio.py                  # the full run, < 90 min
    python scripts/ablation_uts_ratio.py --train-dataset nyu_raw --train-root DIR \\
        --test-dataset nyu --test-root DIR                # the paper's exact setting

What it does and every option: ``gp2/experiments/ablation_cli.py`` (its docstring, and ``--help``).
"""

from __future__ import annotations

from gp2.cli import run
from gp2.experiments.ablation_cli import main

if __name__ == "__main__":
    raise SystemExit(run(main))
