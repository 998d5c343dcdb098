"""The researcher's path, end to end, for every shipped config, as the README describes it.

For each ``configs/*.yaml``: fixtures of every dataset it names, written in their distributed
layouts under one ``$GP2_DATA_ROOT`` -> ``make_manifest.py`` for each -> ``train.py`` (exit 0, the
final summary printed) -> the same command again (it says the run is finished, exit 0, nothing
rewritten) -> ``eval.py`` on the checkpoint over the six benchmarks of the paper's table (exit 0,
provenance recorded) -> ``predict.py`` on a folder with one corrupt image (the good ones written,
the bad one named) -> ``compare.py``. A PCM recipe is scored by ``eval_pcm.py`` on a few val
scenes instead. One recipe also trains under ``torchrun --nproc_per_node 2``.

Only run length and size are overridden (a few steps, 32-64 px, one loader process); every other
setting is the recipe's. Commands run as typed, through :mod:`tests.fixtures.commands`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from gp2.config import CONFIG_DIR
from gp2.experiments.demo import load_experiment
from gp2.models.pretrained import IMAGENET, imagenet_weights
from gp2.models.zoo import OFFICIAL_ENCODERS
from tests.fixtures import eval_datasets, train_datasets
from tests.fixtures.commands import REPO, CommandRunner
from tests.fixtures.weights import cache_random_weights

CONFIGS = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
if os.environ.get("GP2_REHEARSE"):  # a comma-separated subset, to rerun the failing ones
    CONFIGS = os.environ["GP2_REHEARSE"].split(",")
BENCHMARKS = ("tum", "nyu", "sintel", "diw", "eth3d", "ibims1")
STEPS = 2
SIZE = 64
PARALLEL = 2  # recipes rehearsed at once, one command server each


# --- the data: one $GP2_DATA_ROOT with every dataset any recipe or benchmark names -----------


def _datasets(config: str) -> set[str]:
    cfg, _ = load_experiment(config)
    return {spec.name for spec in cfg.data.train + cfg.eval.sets} - {"synthetic"}


def _timm_encoder(config: str) -> str | None:
    """The timm architecture whose ImageNet weights the recipe starts from, if any."""
    cfg, _ = load_experiment(config)
    if cfg.model.pretrained != IMAGENET:
        return None
    if cfg.model.name in OFFICIAL_ENCODERS:
        return OFFICIAL_ENCODERS[cfg.model.name].timm_name
    return {"leres_resnext101": "resnext101_32x8d"}[cfg.model.name]


def _write_dataset(name: str, root: Path) -> str:
    """Write dataset ``name`` at ``root`` as distributed; returns the split to list."""
    if name in eval_datasets.WRITERS:
        return eval_datasets.write_fixture(name, root, num=2)["split"]
    if name == "diw":
        return eval_datasets.write_diw(root, num=2)["split"]
    if name == "nyu_raw":
        return train_datasets.write_nyu_raw(root, num=2)["split"]
    if name == "holopix50k":
        return train_datasets.write_holopix50k(root, num=2)["split"]
    if name == "taskonomy":
        # The recipes read the full-size split list; the fixture's buildings are its rows.
        root.mkdir(parents=True)
        (root / "train_val_test_full.csv").write_text(train_datasets.TASKONOMY_CSV)
        return train_datasets.write_taskonomy(root, num=2, split="train")["split"]
    return train_datasets.write_train_fixture(name, root)["split"]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """``(data root, command runners, env)``: every dataset written and listed by
    ``make_manifest.py`` exactly as the README's Data section says."""
    base = tmp_path_factory.mktemp("rehearsal")
    data = base / "data"
    names = sorted(set().union(*map(_datasets, CONFIGS)) | set(BENCHMARKS))
    env = {
        "GP2_DATA_ROOT": str(data), "GP2_CACHE": str(base / "cache"), "OMP_NUM_THREADS": "1",
        # The recipes' ImageNet encoders, as a first online run leaves them in timm's hub cache.
        "HF_HUB_CACHE": str(base / "hub"), "HF_HUB_OFFLINE": "1",
    }  # fmt: skip
    for timm_name in sorted({_timm_encoder(config) for config in CONFIGS} - {None}):
        cache_random_weights(base / "hub", imagenet_weights(timm_name))
    runners = [CommandRunner(base / f"logs{i}", env) for i in range(PARALLEL)]
    splits = {name: _write_dataset(name, data / name) for name in names}
    for name, split in splits.items():
        shutil.rmtree(data / name / "data_manifests", ignore_errors=True)  # the writers' own
        listed = runners[0].run(
            ["scripts/make_manifest.py", name, "--root", str(data / name), "--split", split],
            cwd=base,
        )  # fmt: skip
        assert listed.returncode == 0, listed.describe()
    yield data, runners, env
    for runner in runners:
        runner.close()


# --- one recipe's path -----------------------------------------------------------------------


def _overrides(config: str, run_dir: Path) -> list[str]:
    """Run length and size only: a few steps at 32-64 px, one loader process, CPU."""
    cfg, demo = load_experiment(config)
    out = [
        f"train.max_steps={STEPS}", "train.batch_size=2", f"train.run_dir={run_dir}",
        "train.device=cpu", "train.save_every=1", "train.log_every=1", "data.num_workers=0",
        "eval.every=0",
    ]  # fmt: skip
    crop = [min(side, SIZE) for side in cfg.data.crop_size]
    out += [f"data.crop_size=[{crop[0]},{crop[1]}]", f"eval.short_side={min(crop)}"]
    if "resize_shorter" in cfg.data.transform:
        out.append(f"data.transform.resize_shorter={min(crop)}")
    for key, specs in (("data.train", cfg.data.train), ("eval.sets", cfg.eval.sets)):
        for i, spec in enumerate(specs):
            if spec.name == "synthetic" and "num" in spec.options:
                out.append(f"{key}.{i}.options.num={8 if key == 'data.train' else 2}")
    if demo is not None:
        out.append("demo.parallel=false")  # its spawned pair is rehearsed by tests/test_demo.py
    return out


def _images(folder: Path) -> Path:
    """Three photos, one of them a truncated JPEG."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for k, (height, width) in enumerate([(40, 56), (48, 64)]):
        image = (rng.random((height, width, 3)) * 255).astype(np.uint8)
        cv2.imwrite(str(folder / f"photo{k}.png"), image)
    ok, jpeg = cv2.imencode(".jpg", (rng.random((48, 64, 3)) * 255).astype(np.uint8))
    (folder / "broken.jpg").write_bytes(jpeg.tobytes()[:200])
    return folder


def rehearse(config: str, runner: CommandRunner, data: Path, env: dict, out: Path) -> list:
    """Every step of the README's path for ``config``; returns ``(step, problem)`` pairs."""
    problems = []

    def step(name: str, argv: list[str], ok=lambda r: r.returncode == 0):
        result = runner.run(argv, cwd=out)
        if not ok(result):
            problems.append((name, result.describe()))
        return result

    run_dir = out / "run"
    train = ["scripts/train.py", "--config", config, *_overrides(config, run_dir)]
    first = step("train", train)
    if first.returncode:
        return problems
    _, demo = load_experiment(config)
    # The demo prints its comparison table (a row per run); any other config its run summary.
    summary_line = "run " if demo is not None else f"finished at step {STEPS} of {STEPS}"
    if summary_line not in first.stdout:
        problems.append(("train summary", f"no {summary_line!r} line\n{first.describe()}"))
    before = (run_dir / "config.yaml").read_bytes()
    step("train again", train, lambda r: r.returncode == 0 and "already finished" in r.stdout)
    if (run_dir / "config.yaml").read_bytes() != before:
        problems.append(("train again", "config.yaml was rewritten by the finished run's rerun"))
    checkpoint = run_dir / "last.pt"
    cfg, _ = load_experiment(config)
    if cfg.task.name == "pcm":
        # The sealed split is fixed at 200 scenes: a rehearsal scores a few val scenes.
        score = ["scripts/eval_pcm.py", "--run", f"final={checkpoint}", "--split", "val",
                 "--num", "2", "--out", str(out / "pcm.json")]  # fmt: skip
        step("eval_pcm", score)
        return problems
    evaluation = out / "eval"
    # The fixtures hold a few images of each official split: --allow-partial, as a user must.
    step("eval", ["scripts/eval.py", "--datasets", *BENCHMARKS, "--checkpoint", str(checkpoint),
                  "--out", str(evaluation), "--short-side", str(SIZE),
                  "--allow-partial"])  # fmt: skip
    summary = evaluation / "summary.json"
    if summary.is_file():
        recorded = json.loads(summary.read_text())
        if "provenance" not in recorded:
            problems.append(("eval provenance", f"no provenance in {summary}"))
        missing = [name for name in BENCHMARKS if name not in recorded.get("datasets", {})]
        if missing:
            problems.append(("eval", f"{summary} lacks {missing}"))
    photos = _images(out / "photos")
    predictions = out / "pred"
    predicted = step(
        "predict",
        ["scripts/predict.py", "--checkpoint", str(checkpoint), "--input", str(photos),
         "--out", str(predictions)],
        lambda r: r.returncode != 0 and "broken.jpg" in r.stderr,
    )  # fmt: skip
    written = sorted(p.name for p in predictions.rglob("*.npy")) if predictions.is_dir() else []
    if len(written) != 2:
        problems.append(("predict outputs", f"{written} for 2 good photos\n{predicted.describe()}"))
    step("compare", ["scripts/compare.py", f"{config}={evaluation}"])
    return problems


def test_every_shipped_recipe_walks_the_readme_path(workspace, tmp_path):
    data, runners, env = workspace

    def one(index_config):
        index, config = index_config
        out = tmp_path / config
        out.mkdir()
        return config, rehearse(config, runners[index % PARALLEL], data, env, out)

    with ThreadPoolExecutor(PARALLEL) as pool:
        outcomes = dict(pool.map(one, enumerate(CONFIGS)))
    timings = sorted(
        (result.seconds, " ".join(result.argv[1:4])) for runner in runners for result in runner.done
    )
    print("slowest commands:", *(f"{s:6.1f} s  {what}" for s, what in timings[-12:]), sep="\n")
    failed = {config: problems for config, problems in outcomes.items() if problems}
    report = "\n\n".join(
        f"== {config}: {name}\n{text}" for config, problems in failed.items()
        for name, text in problems
    )  # fmt: skip
    assert not failed, f"{len(failed)} of {len(CONFIGS)} recipes failed:\n{report}"


def test_a_recipe_trains_under_torchrun_with_two_processes(workspace, tmp_path):
    data, _, env = workspace
    run_dir = tmp_path / "ddp"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
        "--standalone", str(REPO / "scripts" / "train.py"), "--config", "mix_midas_lite0",
        *_overrides("mix_midas_lite0", run_dir), "train.batch_size=4",
    ]  # fmt: skip
    full_env = {**os.environ, **env}
    done = subprocess.run(
        command, cwd=tmp_path, env=full_env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "finished at step 2 of 2" in done.stdout
    assert "Grad strides do not match" not in done.stderr
    assert (run_dir / "last.pt").is_file()
