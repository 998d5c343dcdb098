"""The evaluation's roles: inference size, framing predictions once, row hooks, the
reset/process/evaluate evaluator, prediction files, and where datasets come from."""

import numpy as np
import pytest
import torch
from torch import nn

from gp2 import models
from gp2.data import build_dataset
from gp2.evaluation import (
    DatasetEvaluator,
    PredictionWriter,
    evaluate_predictions,
    file_predictor,
    get_protocol,
    model_predictor,
    open_eval_dataset,
    planarity_row,
    score_prediction,
    scoring,
)
from gp2.evaluation.scoring import Frame, frame_prediction, prepare_sample
from gp2.fileio import orphaned_temp_files
from gp2.models.inference import network_input_size
from gp2.structures import Alignment

SYNTHETIC = {"num": 3, "size": (48, 64), "seed": 0, "kinds": ["indoor"], "preset": "simple"}


def _scene(seed=0, h=40, w=50):
    g = torch.Generator().manual_seed(seed)
    depth = 0.5 + 6 * torch.rand(1, h, w, generator=g)
    return {
        "image": torch.rand(3, h, w, generator=g),
        "target": depth,
        "mask": torch.rand(1, h, w, generator=g) > 0.1,
        "intrinsics": torch.tensor([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]]),
        "target_kind": "depth",
        "id": f"s{seed}",
    }


# --- inference size ------------------------------------------------------------------------------


def test_network_input_size_uses_the_official_rounding():
    assert network_input_size(112, 154) == (384, 512)  # 154 * 384/112 / 32 = 16.5 -> 16 (even)
    assert network_input_size(154, 112) == (512, 384)
    assert network_input_size(48, 70) == (384, 576)  # 17.5 -> 18 (even)
    assert network_input_size(480, 640) == (384, 512)
    assert network_input_size(100, 100, short_side=64) == (64, 64)
    assert network_input_size(10, 2000, short_side=8, multiple=32) == (32, 1600)
    assert models.network_input_size is network_input_size  # predict() and the evaluator share it


class _Recorder(nn.Module):
    output_space = "log_depth"

    def __init__(self):
        super().__init__()
        self.sizes = []

    def forward(self, x):
        self.sizes.append(tuple(x.shape[-2:]))
        return torch.zeros(x.shape[0], 1, *x.shape[-2:])


def test_model_predictor_runs_the_network_at_network_input_size():
    model = _Recorder()
    sample = _scene(h=112, w=154)
    outputs = model_predictor(model, "cpu", 384)([sample])
    assert model.sizes == [(384, 512)] and outputs[0].shape == (1, 384, 512)


# --- one sample ----------------------------------------------------------------------------------


def test_check_runs_once_per_prediction_also_for_served_frame_files(tmp_path, monkeypatch):
    calls = []
    check = scoring.check_prediction
    monkeypatch.setattr(scoring, "check_prediction", lambda *a: calls.append(a[2]) or check(*a))
    samples = [_scene(0), _scene(1)]
    (tmp_path / "nyu").mkdir()
    for s in samples:  # saved at half the served resolution, framing the uncropped image
        depth = torch.nn.functional.interpolate(s["target"][None], size=(20, 25))[0, 0]
        np.save(tmp_path / "nyu" / f"{s['id']}.npy", depth.numpy())
    summary = evaluate_predictions(
        samples, file_predictor(tmp_path, "nyu"), "depth", "nyu", progress=False, return_rows=True
    )
    assert calls == [(40, 50), (40, 50)]  # once each, against the served (uncropped) frame
    assert [r["num_valid"] for r in summary["rows"]] == [
        int(((s["mask"] & (s["target"] < 10))[:, 8:-8, 8:-8]).sum()) for s in samples
    ]


def test_served_frame_map_is_resized_uncropped_then_cropped():
    protocol = get_protocol("nyu")
    sample = prepare_sample(_scene(), protocol)
    low = torch.rand(20, 25) + 1.0
    framed = frame_prediction(low, "depth", sample, Frame.SERVED)
    full = torch.nn.functional.interpolate(low[None, None], size=(40, 50), mode="bilinear")
    assert torch.equal(framed, full[..., 8:-8, 8:-8])
    # The same map taken as framing the cropped sample is another prediction.
    assert not torch.equal(frame_prediction(low, "depth", sample, Frame.SAMPLE), framed)
    # A map at the cropped GT size is used as it is, whatever the frame.
    exact = torch.rand(24, 34) + 1.0
    assert torch.equal(frame_prediction(exact, "depth", sample, Frame.SERVED)[0, 0], exact)


def test_row_holds_the_shift_cost_of_an_affine_disparity():
    sample = prepare_sample(_scene(), get_protocol("tum"))
    row = score_prediction(
        3.0 * (1 / sample["target"] + 0.2), "disparity", sample, get_protocol("tum")
    )
    # A shift explains the whole error (E_skt = 0), so the cost is E_sk: the least RMS relative
    # error of a scaled power D^a, here by a fine scan over a of the closed-form scale-only
    # error sqrt(1 - mean(r)^2 / mean(r^2)), r = D^a / D*.
    valid = sample["mask"] & (sample["target"] < 10)
    gt = 1 / sample["target"][valid].double()
    pred = gt + 0.2
    exponents = torch.linspace(0.5, 2.0, 30001, dtype=torch.float64)[:, None]
    ratio = (pred / pred.median()) ** exponents / gt
    expected = float(torch.sqrt(1 - ratio.mean(1) ** 2 / (ratio**2).mean(1)).min())
    assert row["shift_cost"] == pytest.approx(expected, rel=5e-6)  # 9e-7 measured (float32 map)
    assert row["scale_shift_rel"] == pytest.approx(0, abs=1e-5)
    assert row["scale_right_angle_err_deg"] is None  # no plane ids


# --- the evaluator -------------------------------------------------------------------------------


def test_row_hooks_add_columns_and_their_means_reach_the_summary():
    dataset = [_scene(0), _scene(1), _scene(2)]

    def hook(scored):
        return {"valid_share": float(scored.valid.float().mean()), "maybe": None}

    exact = lambda samples: [torch.log(2 * s["target"]) for s in samples]  # noqa: E731
    summary = evaluate_predictions(
        dataset, exact, "log_depth", "tum", progress=False, return_rows=True, row_hooks=[hook]
    )
    shares = [r["valid_share"] for r in summary["rows"]]
    assert summary["extra"]["valid_share"] == pytest.approx(sum(shares) / 3, rel=1e-12)
    assert (
        summary["extra"]["maybe"] is None and summary["extra"]["scale_right_angle_err_deg"] is None
    )
    assert summary["extra"]["shift_cost"] == pytest.approx(0, abs=1e-6)
    assert summary["scale"]["rel"] == pytest.approx(0, abs=1e-6)
    with pytest.raises(ValueError, match="scale_rel"):
        evaluate_predictions(
            dataset,
            exact,
            "log_depth",
            "tum",
            progress=False,
            row_hooks=[lambda s: {"scale_rel": 0}],
        )


def test_dataset_evaluator_reset_process_evaluate():
    protocol = get_protocol("tum")
    evaluator = DatasetEvaluator(protocol, "log_depth")
    sample = prepare_sample(_scene(), protocol)
    framed = frame_prediction(torch.log(sample["target"]), "log_depth", sample)
    evaluator.process(sample, framed)
    evaluator.process(sample, framed)
    summary = evaluator.evaluate()
    assert summary["num_samples"] == 2 and summary["default_alignment"] == Alignment.SCALE
    assert set(summary) >= {"scale", "scale_shift", "extra"}
    evaluator.reset()
    assert evaluator.evaluate()["num_samples"] == 0


def _planes_of(predict):
    dataset = build_dataset("synthetic", None, "test", **SYNTHETIC)
    return evaluate_predictions(
        dataset, predict, "log_depth", "synthetic", progress=False, return_rows=True,
        row_hooks=[planarity_row],
    )  # fmt: skip


def test_the_planarity_columns_measure_geometry_through_the_evaluator():
    """Through the whole evaluator: a prediction right up to scale keeps every true plane
    planar and every angle; a disparity shift keeps planes planar (a projective map) but turns
    them; noise breaks planarity."""

    def scaled(samples):
        return [torch.log(3.0 * s["target"].clamp_min(1e-6)) for s in samples]

    def shifted(samples):
        disparity = [1.0 / s["target"].clamp_min(1e-6) for s in samples]
        return [-torch.log(d + 0.5 * d[s["mask"]].median()) for d, s in zip(disparity, samples)]

    def noisy(samples):
        g = torch.Generator().manual_seed(0)
        return [torch.log(s["target"].clamp_min(1e-6)) + 0.05 * torch.randn(
            s["target"].shape, generator=g) for s in samples]  # fmt: skip

    exact = _planes_of(scaled)
    assert len(exact["rows"]) == 3
    for row in exact["rows"]:
        assert row["scale_planarity"] < 1e-4 and row["scale_normal_err_deg"] < 0.1
        assert row["scale_right_angle_err_deg"] < 0.1
    bent = _planes_of(shifted)
    for row in bent["rows"]:
        assert row["scale_planarity"] < 1e-4  # still planes
        assert row["scale_normal_err_deg"] > 5.0  # but turned: the shift the alignment keeps
    assert bent["extra"]["scale_right_angle_err_deg"] > 5.0
    rough = _planes_of(noisy)
    assert all(row["scale_planarity"] > 1e-3 for row in rough["rows"])
    for summary in (exact, bent, rough):  # the summary is the mean over the rows
        assert summary["extra"]["scale_planarity"] == pytest.approx(
            np.mean([r["scale_planarity"] for r in summary["rows"]]), rel=1e-12
        )
    assert set(exact["extra"]) == {
        "shift_cost", "scale_right_angle_err_deg", "scale_planarity", "scale_normal_err_deg",
    }  # fmt: skip


def test_saved_predictions_reproduce_the_run(tmp_path):
    torch.manual_seed(0)
    model = models.build_model("tiny_lrn").eval()
    dataset = [_scene(0, 40, 50), _scene(1, 40, 50)]
    writer = PredictionWriter(tmp_path, "nyu")
    first = evaluate_predictions(
        dataset, model_predictor(model, "cpu", 64), "log_depth", "nyu", progress=False,
        return_rows=True, consumers=[writer],
    )  # fmt: skip
    assert writer.evaluate() == {"num_saved": 2}
    with np.load(tmp_path / "nyu" / "s0.npz") as saved:
        assert sorted(saved.files) == ["disparity", "prediction"]
        for array in (saved["prediction"], saved["disparity"]):
            assert array.shape == (24, 34) and array.dtype == np.float32  # the cropped GT size
        # The disparity was resized in disparity, not derived from the resized log depth.
        assert not np.allclose(saved["disparity"], np.exp(-saved["prediction"]), rtol=1e-4)
    assert (
        orphaned_temp_files(tmp_path / "nyu") == [] and len(list((tmp_path / "nyu").iterdir())) == 2
    )
    again = evaluate_predictions(
        dataset, file_predictor(tmp_path, "nyu"), "log_depth", "nyu", progress=False,
        return_rows=True,
    )  # fmt: skip

    # Every column replays exactly: the scale-and-shift ones and the disparity-shift error from
    # the saved disparity (the network's, resized in disparity), the others from the log depth.
    assert again["rows"] == first["rows"]
    assert {k: v for k, v in again.items() if k != "rows"} == {
        k: v for k, v in first.items() if k != "rows"
    }

    # A file of the older format (the log depth alone, .npy) still loads, with one warning: its
    # scale columns replay exactly, its scale-and-shift ones come from exp(-log depth).
    for path in sorted((tmp_path / "nyu").glob("*.npz")):
        with np.load(path) as saved:
            np.save(path.with_suffix(".npy"), saved["prediction"])
        path.unlink()
    with pytest.warns(UserWarning, match="one map and no disparity") as caught:
        old = evaluate_predictions(
            dataset, file_predictor(tmp_path, "nyu"), "log_depth", "nyu", progress=False,
            return_rows=True,
        )  # fmt: skip
    assert len(caught) == 1
    for row, first_row in zip(old["rows"], first["rows"], strict=True):
        scale = [k for k in row if k.startswith("scale_") and not k.startswith("scale_shift_")]
        assert scale and all(row[k] == first_row[k] for k in scale)
        assert row["scale_shift_rel"] != first_row["scale_shift_rel"]
        assert row["scale_shift_rel"] == pytest.approx(first_row["scale_shift_rel"], rel=0.05)


def test_coarser_gt_keeps_the_image_and_moves_the_intrinsics_to_the_gt_grid():
    sample = _scene(0, 10, 12)
    sample["image"] = torch.rand(3, 40, 48)  # 4x the GT
    sample["intrinsics"] = torch.tensor([[80.0, 0, 23.5], [0, 60.0, 19.5], [0, 0, 1]])
    sample["gt_scale"] = 4
    prepared = prepare_sample(sample, get_protocol("eth3d"))
    assert prepared["image"] is sample["image"]
    # f / 4; the centre of the 48x40 image, (23.5, 19.5), is the centre of the 12x10 GT.
    expected = torch.tensor([[20.0, 0, 5.5], [0, 15.0, 4.5], [0, 0, 1]])
    torch.testing.assert_close(prepared["intrinsics"], expected, rtol=0, atol=1e-6)
    assert torch.equal(sample["intrinsics"][0, 0], torch.tensor(80.0))  # the caller's sample
    with pytest.raises(ValueError, match="crops a border.*gt_scale 4"):
        prepare_sample(sample, get_protocol("nyu"))


# --- datasets ------------------------------------------------------------------------------------


def test_open_eval_dataset_renders_procedural_sets_and_asks_for_other_roots():
    opened = open_eval_dataset("synthetic", None, num=2, size=(16, 16))
    dataset = opened.dataset
    assert opened.report is None and opened.partial() is None and opened.num_official == 2
    assert len(dataset) == 2 and dataset[0]["target"].shape == (1, 16, 16)
    assert opened.partial(max_samples=1) == "first 1 of 2 samples"
    assert not get_protocol("synthetic").needs_root and get_protocol("nyu").needs_root
    with pytest.raises(ValueError, match="--root nyu=DIR"):
        open_eval_dataset("nyu", None)
