import math

import pytest
import torch

from gp2.evaluation import metrics
from gp2.registry import METRICS


def _pair():
    # Two images, 2x2 each; image 0 has its last pixel invalid (NaN in the prediction there).
    gt = torch.tensor([[[[1.0, 2.0], [4.0, 8.0]]], [[[1.0, 1.0], [1.0, 1.0]]]])
    pred = torch.tensor([[[[1.0, 3.0], [2.0, float("nan")]]], [[[1.0, 1.0], [1.0, 1.0]]]])
    mask = torch.tensor([[[[True, True], [True, False]]], [[[True, True], [True, True]]]])
    return pred, gt, mask


def test_depth_metrics_match_hand_computed_values():
    pred, gt, mask = _pair()
    values = metrics.depth_metrics(pred, gt, mask)
    # image 0 pixels (pred, gt): (1,1), (3,2), (2,4)
    expected = {
        "rel": (0 + 0.5 + 0.5) / 3,
        "sq_rel": (0 + 1 / 2 + 4 / 4) / 3,
        "rmse": math.sqrt((0 + 1 + 4) / 3),
        "rmse_log": math.sqrt((0 + math.log(1.5) ** 2 + math.log(0.5) ** 2) / 3),
        "log10": (0 + math.log10(1.5) + abs(math.log10(0.5))) / 3,
        "delta1_err": 2 / 3,  # ratios 1, 1.5, 2
        "delta2_err": 1 / 3,  # 1.5625: only the 2
        "delta3_err": 1 / 3,  # 1.953: only the 2
    }
    for name, value in expected.items():
        assert values[name][0].item() == pytest.approx(value, rel=1e-6), name
        assert values[name][1].item() == 0.0, name
    e = torch.tensor([0.0, math.log(1.5), math.log(0.5)])
    assert values["silog"][0].item() == pytest.approx(
        math.sqrt((e**2).mean() - e.mean() ** 2), rel=1e-5
    )


def test_invalid_pixels_never_reach_a_metric():
    pred, gt, mask = _pair()
    dirty_gt = torch.where(mask, gt, torch.tensor(float("inf")))
    for name in metrics.DEPTH_METRICS:
        clean = METRICS.get(name)(pred.nan_to_num(7.0), gt, mask)
        assert torch.equal(METRICS.get(name)(pred, dirty_gt, mask), clean), name
        assert torch.isfinite(clean).all()


def test_delta_threshold_is_strict_and_error_rate():
    gt = torch.ones(1, 1, 1, 4)
    pred = torch.tensor([[[[1.0, 1.24, 1.26, 1 / 1.3]]]])
    mask = torch.ones_like(gt, dtype=torch.bool)
    assert METRICS.get("delta1_err")(pred, gt, mask).item() == pytest.approx(0.5)


def test_silog_is_scale_invariant_and_rel_is_not():
    g = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 1, 5, 6, generator=g) + 0.5
    pred = gt * torch.exp(0.1 * torch.randn(2, 1, 5, 6, generator=g))
    mask = torch.rand(2, 1, 5, 6, generator=g) > 0.2
    silog, rel = METRICS.get("silog"), METRICS.get("rel")
    assert torch.allclose(silog(3 * pred, gt, mask), silog(pred, gt, mask))
    assert not torch.allclose(rel(3 * pred, gt, mask), rel(pred, gt, mask))


def test_point_metrics_known_values():
    points_gt = torch.tensor([[[[3.0, 4.0, 0.0]] * 2]])  # [1,1,2,3]: two points of norm 5
    points_pred = points_gt + torch.tensor([0.0, 0.0, 1.0])
    points_pred[0, 0, 1] = torch.tensor([3.0, 4.0, 3.0])  # offset 3
    mask = torch.ones(1, 1, 1, 2, dtype=torch.bool)
    assert metrics.point_rmse(points_pred, points_gt, mask).item() == pytest.approx(math.sqrt(5))
    assert metrics.point_rel(points_pred, points_gt, mask).item() == pytest.approx((1 + 3) / 10)
    mask[0, 0, 0, 1] = False
    assert metrics.point_rmse(points_pred, points_gt, mask).item() == pytest.approx(1.0)


def test_mean_over_images_skips_images_with_too_few_pixels():
    assert metrics.mean_over_images([1.0, 3.0, 100.0], [11, 50, 10]) == pytest.approx(2.0)
    assert metrics.mean_over_images([1.0], [3]) is None


def test_registry_miss_lists_metrics():
    with pytest.raises(KeyError, match="delta1_err"):
        METRICS.get("delta1")


def test_shared_terms_path_equals_each_registered_metric_and_a_numpy_reference():
    import numpy as np

    g = torch.Generator().manual_seed(1)
    gt = torch.rand(2, 1, 6, 7, generator=g) * 4 + 0.5
    pred = gt * torch.exp(0.3 * torch.randn(2, 1, 6, 7, generator=g))
    mask = torch.rand(2, 1, 6, 7, generator=g) > 0.3
    together = metrics.depth_metrics(pred, gt, mask)
    for name in metrics.DEPTH_METRICS:  # one formula per metric, so equal to the last bit
        registered = METRICS.get(name)
        assert torch.equal(together[name], registered(pred, gt, mask)), name
        assert registered.__name__ == name and "per image" in registered.__doc__, name
    for b in range(2):
        d, t = pred[b][mask[b]].double().numpy(), gt[b][mask[b]].double().numpy()
        ratio = np.maximum(d / t, t / d)
        e = np.log(d) - np.log(t)
        reference = {
            "rel": np.mean(np.abs(d - t) / t),
            "rmse": np.sqrt(np.mean((d - t) ** 2)),
            "log10": np.mean(np.abs(np.log10(d) - np.log10(t))),
            "delta2_err": np.mean(ratio > 1.25**2),
            "silog": np.sqrt(np.mean(e**2) - np.mean(e) ** 2),
        }
        for name, value in reference.items():
            assert together[name][b].item() == pytest.approx(value, rel=1e-4), name
