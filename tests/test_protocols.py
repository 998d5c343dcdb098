import math
import re

import pytest
import torch
import torch.nn.functional as F

from gp2 import geometry
from gp2.evaluation import PROTOCOLS, get_protocol, score_prediction
from gp2.evaluation.protocols import crop_border_sample, valid_mask
from gp2.evaluation.scoring import log_median_shift, prepare_sample
from gp2.registry import Registry


def _scene(seed=0, h=24, w=32, cap=10.0):
    g = torch.Generator().manual_seed(seed)
    depth = 0.5 + 6 * torch.rand(1, h, w, generator=g)
    depth[0, :3] = cap + 5  # beyond the cap: invalid under the protocol
    mask = torch.rand(1, h, w, generator=g) > 0.1
    intrinsics = torch.tensor([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]])
    return {
        "image": torch.rand(3, h, w, generator=g),
        "target": depth,
        "mask": mask,
        "intrinsics": intrinsics,
        "target_kind": "depth",
        "id": f"s{seed}",
    }


def _score(prediction, space, protocol="tum", seed=0):
    sample = prepare_sample(_scene(seed), get_protocol(protocol))
    return score_prediction(prediction, space, sample, get_protocol(protocol))


def test_table_has_the_paper_settings():
    nyu, tum = get_protocol("nyu"), get_protocol("tum")
    assert nyu.border_crop == 8 and nyu.depth_cap == 10
    assert nyu.headline == tum.headline == "delta1_err"
    for name in ("sintel", "eth3d"):
        assert get_protocol(name).depth_cap == 72 and get_protocol(name).headline == "rel"
    assert get_protocol("ibims1").headline == "rel" and get_protocol("synthetic").depth_cap == 80
    assert isinstance(PROTOCOLS, Registry) and all(PROTOCOLS.get(n).name == n for n in PROTOCOLS)
    with pytest.raises(KeyError, match=re.escape("protocol 'ibims'. Did you mean 'ibims1'?")):
        get_protocol("ibims")


def test_exact_scale_of_gt_scores_zero_under_scale_alignment():
    depth = _scene()["target"]
    row = _score(torch.log(3.7 * depth), "log_depth")
    assert row["scale_rel"] == pytest.approx(0, abs=1e-6)
    assert row["scale_delta1_err"] == 0 and row["scale_rmse"] == pytest.approx(0, abs=1e-5)


def test_exact_affine_disparity_scores_zero_under_scale_shift_and_badly_under_scale():
    depth = _scene()["target"]
    disparity = 2.0 / depth + 0.8  # a shift no scale can undo
    row = _score(disparity, "disparity")
    assert row["scale_shift_rel"] == pytest.approx(0, abs=1e-5)
    assert row["scale_shift_delta1_err"] == 0
    assert row["scale_rel"] > 0.2 and row["scale_delta1_err"] > 0.2


def test_spaces_describe_the_same_prediction():
    depth = _scene()["target"] * torch.exp(0.2 * torch.randn(1, 24, 32))
    rows = [
        _score(torch.log(depth), "log_depth"),
        _score(depth, "depth"),
        _score(1 / depth, "disparity"),
        _score(-torch.log(depth), "log_disparity"),
    ]
    assert rows[0]["scale_right_angle_err_deg"] is None  # no plane ids in this scene
    for key in rows[0]:
        if key != "id" and rows[0][key] is not None:
            assert all(r[key] == pytest.approx(rows[0][key], rel=1e-4, abs=1e-6) for r in rows), key


def test_cap_and_mask_define_the_scored_pixels():
    sample = _scene()
    valid = valid_mask(sample["target"][None], sample["mask"][None], get_protocol("tum"))
    assert not valid[0, 0, :3].any()
    row = _score(torch.log(sample["target"]), "log_depth")
    assert row["num_valid"] == int(valid.sum())
    assert int(valid.sum()) == int((sample["mask"][:, 3:]).sum())


def test_border_crop_cuts_maps_and_moves_the_principal_point():
    sample = _scene(h=40, w=50)
    cropped = crop_border_sample(sample, 8)
    assert cropped["image"].shape == (3, 24, 34) and cropped["target"].shape == (1, 24, 34)
    assert torch.equal(cropped["target"], sample["target"][:, 8:-8, 8:-8])
    assert cropped["intrinsics"][0, 2] == 25 - 8 and sample["intrinsics"][0, 2] == 25
    nyu = prepare_sample(sample, get_protocol("nyu"))
    assert nyu["uncropped_size"] == (40, 50) and nyu["mask"].shape == (1, 24, 34)


def test_low_resolution_log_depth_is_upsampled_bilinearly_in_log_space():
    low = torch.log(torch.rand(1, 6, 8) + 1.0)
    up = F.interpolate(low[None], size=(24, 32), mode="bilinear", align_corners=False)
    row_low, row_up = _score(low, "log_depth"), _score(up[0], "log_depth")
    scale = [k for k in row_low if k.startswith("scale_") and not k.startswith("scale_shift_")]
    assert scale and {k: row_low[k] for k in scale} == {k: row_up[k] for k in scale}
    # The scale-and-shift metrics upsample in disparity, as the official code's pred.exp().
    disparity = torch.exp(-low)[None]
    up_disparity = F.interpolate(disparity, size=(24, 32), mode="bilinear", align_corners=False)
    assert row_low["scale_shift_rel"] == _score(up_disparity[0], "disparity")["scale_shift_rel"]
    # Upsampling the same prediction in depth space is a different (arithmetic) mean.
    assert (
        _score(torch.exp(low), "depth")["scale_shift_rel"]
        != _score(up[0], "log_depth")["scale_shift_rel"]
    )


@pytest.mark.parametrize(
    "prediction, space, message",
    [
        (torch.ones(192, 64), "depth", "aspect"),
        (-torch.ones(24, 32), "depth", "> 0"),
        (torch.full((24, 32), float("nan")), "log_depth", "NaN"),
        (torch.ones(2, 24, 32), "log_depth", "one map"),
    ],
)
def test_bad_predictions_name_the_sample(prediction, space, message):
    with pytest.raises(ValueError, match=f"s0.*{message}|{message}.*s0"):
        _score(prediction, space)


def test_point_metrics_under_synthetic_protocol():
    depth = _scene()["target"]
    row = _score(torch.log(2 * depth), "log_depth", protocol="synthetic")
    assert row["scale_point_rmse"] == pytest.approx(0, abs=1e-4)
    row = _score(torch.log(depth) + 0.1 * torch.randn(1, 24, 32), "log_depth", "synthetic")
    assert row["scale_point_rmse"] > 0.01 and row["scale_point_rel"] > 0.01


def test_log_median_shift_equals_geometry_align_log_median():
    g = torch.Generator().manual_seed(3)
    log_pred = torch.randn(3, 1, 9, 11, generator=g)
    depth = torch.rand(3, 1, 9, 11, generator=g) + 0.1
    valid = torch.rand(3, 1, 9, 11, generator=g) > 0.4
    valid[2] = False  # an image without valid pixels
    got = log_median_shift(log_pred, depth, valid)
    assert torch.equal(got, geometry.align_log_median(log_pred, depth, valid))


def test_affine_disparity_with_non_positive_far_pixels_is_scored_under_scale_shift():
    disparity = 2.0 / _scene()["target"] - 0.3  # a negative shift: far pixels fall below 0
    assert (disparity <= 0).any() and (disparity > 0).float().mean() > 0.5
    row = _score(disparity, "disparity")
    assert row["scale_shift_rel"] == pytest.approx(0, abs=1e-5)
    assert math.isfinite(row["scale_rel"]) and row["scale_rel"] > 0.05
    with pytest.raises(ValueError, match="s0.*> 0 at most pixels"):
        _score(-disparity, "disparity")
