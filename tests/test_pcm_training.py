"""Training the PCM with the Trainer: exact resume, config checks, recovery metrics, learning."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gp2.config import from_dict, load_config, to_dict
from gp2.data import build_dataset
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError, TrainingError
from gp2.evaluation.pcm_eval import (
    ConstantBaseline,
    best_constant,
    evaluate_pcm_on_dataset,
    focal_relative_error,
    paired_difference,
    scale_aligned_point_rmse,
    with_focal,
)
from gp2.geometry import unproject
from gp2.losses.pcm import pcm_loss
from gp2.models.pcm import (
    PCM,
    build_pcm,
    fov_focal_px,
    load_pcm,
    pcm_training_pair,
    sample_voxels,
    voxel_representatives,
)
from tests.test_trainer import fit

REPO = Path(__file__).resolve().parents[1]
SIZE = [32, 32]
TINY_PCM = {"num_points": 128, "width": 4, "grid": 8}
SCENES = {"size": SIZE, "geometry": False}


def run_script(name: str, argv: list[str]) -> subprocess.CompletedProcess:
    """``python scripts/<name>.py ARGV`` as a user runs it."""
    command = [sys.executable, str(REPO / "scripts" / f"{name}.py"), *argv]
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def pcm_tree(run_dir, max_steps: int, **sections) -> dict:
    """A tiny PCM run on procedural synthetic scenes (true depth, known intrinsics)."""
    tree = {
        "task": {"name": "pcm"},
        "data": {
            "train": [{"name": "synthetic", "options": {"num": 12, **SCENES}}],
            "roots": {"synthetic": None},
            "crop_size": SIZE,
        },
        "model": {"name": "pcm", "channels_last": False, "options": TINY_PCM},
        "loss": {"name": "pcm"},
        "optim": {"name": "adamw", "lr": 3e-3},
        "train": {
            "max_steps": max_steps, "run_dir": str(run_dir), "batch_size": 4, "device": "cpu",
            "log_every": 1, "image_every": 0, "save_every": 0, "progress": False,
        },
    }  # fmt: skip
    for section, values in sections.items():
        tree.setdefault(section, {}).update(values)
    return tree


def test_pcm_training_resumes_exactly(tmp_path):
    straight = fit(pcm_tree(tmp_path / "straight", 8))
    first = fit(pcm_tree(tmp_path / "resumed", 4))
    # A longer run is an explicit change: resume_changes=allow extends it from last.pt.
    second = fit(pcm_tree(tmp_path / "resumed", 8, train={"resume_changes": "allow"}))
    assert len(straight.losses) == 8 and first.losses + second.losses == straight.losses
    assert len(set(straight.losses)) == len(straight.losses)  # the batches really differ
    expected = straight.model.state_dict()
    for key, value in second.model.state_dict().items():
        assert torch.equal(value, expected[key]), key
    for key, value in load_pcm(tmp_path / "resumed" / "last.pt").state_dict().items():
        assert torch.equal(value, expected[key]), key
    straight_opt = straight.optimizer.state_dict()["state"]
    for index, state in second.optimizer.state_dict()["state"].items():
        assert all(torch.equal(v, straight_opt[index][k]) for k, v in state.items()), index


@pytest.mark.parametrize(
    ("section", "values", "match"),
    [
        ("model", {"name": "tiny_lrn"}, "model.name=pcm"),
        ("model", {"channels_last": True}, "channels_last=false"),
        ("train", {"image_every": 10}, "image_every=0"),
        ("task", {"options": {"scale_rnge": [0.5, 2]}}, "scale_rnge"),
        ("loss", {"options": {"focal_space": "sqrt"}}, "focal_space"),
        ("task", {"name": "pmc"}, "Did you mean 'pcm'"),
        ("eval", {"best_metric": "scale/delta1_err", "sets": [{"name": "synthetic"}]}, "pcm/"),
    ],
)
def test_pcm_config_errors_name_the_key(tmp_path, section, values, match):
    with pytest.raises(ConfigError, match=match):
        Trainer(from_dict(pcm_tree(tmp_path, 1, **{section: values})))


def test_pcm_task_refuses_disparity_targets(tmp_path):
    data = {
        "train": [{"name": "synthetic", "options": {"num": 4, "size": SIZE, "supervision": "utss"}}]
    }
    trainer = Trainer(from_dict(pcm_tree(tmp_path, 1, data=data)))
    with pytest.raises(TrainingError, match="learns from depth"):
        trainer.fit()


def test_pcm_trains_on_a_real_adapter_with_intrinsics(tmp_path):
    from tests.fixtures.train_datasets import write_nyu_raw

    root = write_nyu_raw(tmp_path / "nyu_raw", num=2)["root"]
    data = {
        "train": [{"name": "nyu_raw", "root": str(root), "options": {"supervision": "uts"}}],
        "transform": {"resize_shorter": 32, "scale_jitter": [1.0, 1.0]},
    }
    summary = Trainer(from_dict(pcm_tree(tmp_path / "run", 2, data=data))).fit()
    assert summary["step"] == 2 and summary["num_nonfinite"] == 0


def test_point_rmse_known_values():
    depth = torch.rand(2, 1, 6, 8) + 1.0
    k = torch.tensor([[20.0, 0, 4], [0, 20.0, 3], [0, 0, 1]]).expand(2, 3, 3)
    mask = torch.ones_like(depth, dtype=torch.bool)
    truth = unproject(depth, k)
    # Any scale of the true cloud is recovered exactly; a wrong focal is not.
    assert scale_aligned_point_rmse(3.0 * truth, truth, mask).max() < 1e-6
    wrong = scale_aligned_point_rmse(
        unproject(depth, with_focal(k, torch.full((2,), 10.0))), truth, mask
    )
    assert (wrong > 0.05).all() and (wrong < 1).all()
    # Orthogonal clouds: the best scale is 0, the relative RMSE 1 (its upper bound).
    flat = torch.zeros(1, 1, 2, 3)
    a, b = flat.clone(), flat.clone()
    a[..., 0], b[..., 1] = 1.0, 1.0
    assert scale_aligned_point_rmse(
        a, b, torch.ones(1, 1, 1, 2, dtype=torch.bool)
    ).item() == pytest.approx(1.0)


def test_paired_difference():
    out = paired_difference([1.0, 2.0, 3.0], [0.0, 2.0, 2.0])
    assert out["mean"] == pytest.approx(2 / 3) and out["n"] == 3
    assert out["se"] == pytest.approx(math.sqrt(1 / 3) / math.sqrt(3))
    assert not out["significant"]


def test_voxel_sampling_keeps_one_point_per_voxel():
    xyz = torch.tensor([[0.0, 0, 1], [0.001, 0, 1], [0.5, 0, 1], [0.5, 0.002, 1.001]])
    assert voxel_representatives(xyz, 0.01).tolist() == [0, 2]
    valid = torch.tensor([[True, True, True, False]])
    picked = sample_voxels(xyz[None], valid, 4, 0.01, torch.Generator().manual_seed(0))
    assert set(picked.flatten().tolist()) <= {0, 2}
    pcm = PCM(**TINY_PCM, sampling="voxels").train()
    out = pcm(torch.rand(2, 1, 16, 16) + 0.5, torch.full((2,), 20.0))
    assert out["focal_scale"].shape == (2,)


def test_untrained_pcm_scores_as_the_60_degree_guess_and_a_true_constant_as_the_truth():
    dataset = build_dataset("synthetic", None, "test", num=4, size=SIZE, seed=0, geometry=False)
    focals = [float(dataset[i]["intrinsics"][0, 0]) for i in range(4)]
    # Scene 0's own focal as the constant: exact on scene 0, off on the others.
    constant = ConstantBaseline(focal_over_height=focals[0] / SIZE[0], shift=0.3)
    result = evaluate_pcm_on_dataset(
        build_pcm(**TINY_PCM), dataset, batch_size=2, constant=constant
    )
    per_scene, mean = result["per_scene"], result["mean"]
    # The identity PCM keeps the 60-degree start and no shift: both baselines exactly.
    assert per_scene["pcm"]["focal_rel_err"] == per_scene["fixed_60deg"]["focal_rel_err"]
    assert per_scene["pcm"]["shift_err"] == per_scene["no_recovery"]["shift_err"]
    f60 = fov_focal_px(SIZE[0])
    assert per_scene["fixed_60deg"]["focal_rel_err"] == pytest.approx(
        [abs(f60 - f) / f for f in focals], rel=1e-6
    )
    constant_rows = per_scene["best_constant_focal"]
    assert constant_rows["focal_rel_err"][0] == pytest.approx(0.0, abs=1e-6)
    assert constant_rows["focal_rel_err"][1:] == pytest.approx(
        [abs(focals[0] - f) / f for f in focals[1:]], rel=1e-5
    )
    # The true focal with the PCM's depth: the true-intrinsics row's cloud on scene 0.
    assert constant_rows["point_rmse"][0] == pytest.approx(
        per_scene["true_intrinsics"]["point_rmse"][0], rel=1e-5
    )
    # The identity's shift is 0, so its error is |Delta*|; the constant's is |0.3 - Delta*|.
    for truth, error in zip(per_scene["no_recovery"]["shift_err"],
                            per_scene["constant_focal_and_shift"]["shift_err"]):  # fmt: skip
        assert min(abs(abs(0.3 - sign * truth) - error) for sign in (1, -1)) < 1e-6
    assert mean["best_constant_focal"]["focal_rel_err"] == pytest.approx(
        np.mean([abs(focals[0] - f) / f for f in focals]), rel=1e-5
    )


def test_the_best_constant_minimises_the_mean_relative_error():
    rng = np.random.default_rng(0)
    values = rng.uniform(30.0, 90.0, size=41)
    best = best_constant(values, relative=True)
    grid = np.linspace(20.0, 100.0, 80001)
    costs = np.abs(grid[:, None] - values[None]) / values[None]
    assert np.mean(np.abs(best - values) / values) <= costs.mean(1).min() + 1e-12
    # 1/v weights pull it below the plain median; without them it is the median.
    assert best < np.median(values)
    assert best_constant(values, relative=False) == np.median(values)
    assert best_constant([2.0, 4.0], relative=True) == 2.0  # weights 1/2 > 1/4
    with pytest.raises(ValueError):
        best_constant([1.0, -1.0], relative=True)


def _scenes(split: str, num: int):
    dataset = build_dataset("synthetic", None, split, num=num, size=SIZE, seed=0, geometry=False)
    samples = [dataset[i] for i in range(num)]
    depth = torch.stack([s["target"] for s in samples])
    mask = torch.stack([s["mask"] for s in samples])
    return depth, mask, torch.stack([s["intrinsics"][0, 0] for s in samples]).float()


def _seed(value: int) -> torch.Generator:
    return torch.Generator().manual_seed(value)


def test_a_trained_pcm_recovers_held_out_focals_better_than_any_constant():
    """Fresh perturbations of 32 training scenes each step; scored on 32 held-out val scenes
    against the identity (the given focal) and the best constant ``1 / alpha`` of the training
    perturbations. Measured (AMD EPYC): identity 0.185, constant 0.193, trained 0.133 on one
    thread and 0.139 on two (400 steps at 3e-3; 200 steps at 1e-2 gave 0.148 and 0.174, a result
    that hung on the thread count)."""
    torch.manual_seed(0)
    depth, mask, focal = _scenes("train", 32)
    held_depth, held_mask, held_focal = _scenes("val", 32)
    test_pair = pcm_training_pair(held_depth, held_focal, held_mask, generator=_seed(1))
    pcm = PCM(**TINY_PCM, seed=0)
    optimiser = torch.optim.Adam(pcm.parameters(), lr=3e-3)

    def focal_error() -> float:
        pcm.eval()
        with torch.no_grad():
            scale = pcm.focal_scale(test_pair["depth_norm"], test_pair["focal_px"])
        pcm.train()
        return float(focal_relative_error(test_pair["focal_px"] / scale, held_focal).mean())

    given = [pcm_training_pair(depth, focal, mask, generator=_seed(5 + i)) for i in range(10)]
    ratios = torch.cat([focal / p["focal_px"] for p in given])  # recovered = f_given * c
    constant = best_constant(ratios.tolist(), relative=False)
    constant_error = float(
        focal_relative_error(test_pair["focal_px"] * constant, held_focal).mean()
    )
    identity_error = focal_error()
    generator = _seed(0)
    for _ in range(400):
        pick = torch.randint(0, 32, (8,), generator=generator)
        pair = pcm_training_pair(depth[pick], focal[pick], mask[pick], generator=generator)
        loss = pcm_loss(pcm(pair["depth_norm"], pair["focal_px"]), pair).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    after = focal_error()
    print(f"\nheld-out focal error: identity {identity_error:.3f}, constant "
          f"{constant_error:.3f}, trained {after:.3f}")  # fmt: skip
    assert after < 0.8 * min(identity_error, constant_error)


def test_predict_focal_auto_writes_the_pcm_focal(tmp_path):
    import json

    import numpy as np

    from gp2.data.io import write_image_rgb
    from gp2.evaluation.pointcloud import read_ply
    from gp2.models import build_model, predict, save_model

    torch.manual_seed(0)
    model = build_model("tiny_lrn").eval()
    checkpoint = save_model(tmp_path / "tiny.pt", model)
    pcm = build_pcm(**TINY_PCM)
    with torch.no_grad():
        pcm.focal_model.head[-1].bias.fill_(math.log(0.8))  # a known, non-identity estimate
    pcm_path = save_model(tmp_path / "pcm.pt", pcm)
    image = np.random.default_rng(0).integers(0, 255, (40, 56, 3), dtype=np.uint8)
    write_image_rgb(tmp_path / "img.png", image)
    argv = ["--checkpoint", str(checkpoint), "--input", str(tmp_path / "img.png"), "--out"]
    argv += [str(tmp_path / "out"), "--focal", "auto", "--no-progress", "--device", "cpu"]
    assert run_script("predict", argv).returncode == 2  # argparse: no --pcm-checkpoint
    done = run_script("predict", [*argv, "--pcm-checkpoint", str(pcm_path)])
    assert done.returncode == 0, done.stderr[-2000:]
    entry = json.loads((tmp_path / "out" / "index.json").read_text())["images"]["img.png"]
    depth = predict(model, image)["depth"][None, None]
    with torch.no_grad():
        expected = load_pcm(pcm_path).recover(depth)
    assert entry["focal_source"] == "pcm"
    assert entry["focal_px"] == pytest.approx(float(expected["focal_px"][0]), rel=1e-5)
    assert entry["shift"] == pytest.approx(float(expected["shift"][0]), rel=1e-5, abs=1e-7)
    # Two steps of alpha = 0.8 from the 60-degree start: f = f60 / 0.8^2.
    assert entry["focal_px"] == pytest.approx(fov_focal_px(40) / 0.64, rel=1e-5)
    points, _ = read_ply(tmp_path / "out" / "img.png.ply")
    u = points[:, 0] / points[:, 2] * entry["focal_px"] + 27.5  # columns; cx = (W - 1) / 2
    assert u.min() == pytest.approx(0.0, abs=1e-3) and u.max() == pytest.approx(55.0, abs=1e-3)


def test_a_pcm_run_prints_its_metrics_and_writes_no_depth_table(tmp_path):
    from gp2.engine.summary import format_summary

    eval_sets = {"sets": [{"name": "synthetic", "split": "test", "options": {"num": 4, **SCENES}}]}
    cfg = from_dict(pcm_tree(tmp_path, 2, eval={**eval_sets, "best_metric": "pcm/focal_rel_err"}))
    results = {"pcm": Trainer(cfg).fit()}
    text = format_summary(results)
    got = results["pcm"]["metrics"]["synthetic_test"]["pcm"]["focal_rel_err"]
    assert f"focal_rel_err {got:.4f}" in text and "nan" not in text
    assert text.count("synthetic_test") == 4  # one line per section
    assert not (tmp_path / "demo_results.json").exists()


# pcm_synthetic's recorded config with 4 training scenes: what the constant is fitted on.
TINY_TRAINING = to_dict(
    load_config(
        "pcm_synthetic", ["data.train.0.options.num=4", f"data.train.0.options.size={SIZE}"]
    )
)


def test_eval_pcm_reports_the_named_headline_by_metric_and_row(tmp_path):
    import json

    from gp2.models import save_model

    paths = {}
    for label, alpha in (("identity", 1.0), ("shrunk", 0.8)):
        pcm = build_pcm(**TINY_PCM, normals=True)
        with torch.no_grad():
            pcm.focal_model.head[-1].bias.fill_(math.log(alpha))
        # As a training run saves it: the weights and the config its constant is fitted from.
        paths[label] = save_model(tmp_path / f"{label}.pt", pcm, config=TINY_TRAINING)
    out = tmp_path / "pcm.json"
    argv = ["--split", "val", "--num", "3", "--size", *map(str, SIZE), "--out", str(out)]
    argv += ["--compare"]
    argv += ["identity", "shrunk", "--headline", "shrunk"]
    argv += [a for label, path in paths.items() for a in ("--run", f"{label}={path}")]
    done = run_script("eval_pcm", argv)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    runs = result["runs"]
    assert result["headline_run"] == "shrunk"  # named, whatever the scores
    assert result["focal_rel_err"]["pcm"] == runs["shrunk"]["mean"]["pcm"]["focal_rel_err"]
    # The untrained PCM is the 60-degree guess: its focal error is the guess's.
    identity = runs["identity"]["mean"]
    assert identity["pcm"]["focal_rel_err"] == pytest.approx(
        identity["fixed_60deg"]["focal_rel_err"], rel=1e-6
    )
    rows = {"pcm", "best_constant_focal", "constant_focal_and_shift", "fixed_60deg",
            "true_intrinsics", "no_recovery"}  # fmt: skip
    assert set(result["point_rmse"]) == rows
    assert result["constant_baseline"]["fitted_on"]["num"] == 4  # the recorded training scenes
    compared = [c["compared"] for c in result["comparisons"]]
    assert compared == [
        ["shrunk:pcm", "shrunk:best_constant_focal"],
        ["identity:pcm", "shrunk:pcm"],
    ]
    assert run_script("eval_pcm", [*argv, "--headline", "nobody"]).returncode == 2  # argparse
