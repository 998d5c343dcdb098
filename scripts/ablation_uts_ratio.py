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

from gp2.cli import run
from gp2.experiments.ablation_cli import main

if __name__ == "__main__":
    raise SystemExit(run(main))
