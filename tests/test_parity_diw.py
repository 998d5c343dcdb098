"""DIW and WHDR as the official GP² eval computes them, on a csv with known orderings."""

from __future__ import annotations

import pytest
import torch

from gp2.data.build import build_dataset
from gp2.evaluation import get_protocol
from gp2.evaluation.evaluator import OrdinalEvaluator, run_on_dataset
from gp2.evaluation.metrics import ordinal_errors, whdr
from gp2.evaluation.predictions import Predictor
from gp2.evaluation.scoring import Frame, frame_prediction, prepare_sample
from gp2.registry import DATASETS
from tests.fixtures.eval_datasets import DIW_SIZES, write_diw


@pytest.fixture
def diw(tmp_path):
    truth = write_diw(tmp_path / "diw")
    return build_dataset("diw", truth["root"], truth["split"]), truth


def test_pairs_are_one_based_clipped_and_floored(diw):
    dataset, truth = diw
    assert [dataset[i]["id"] for i in range(len(dataset))] == truth["ids"]
    for i, sample_id in enumerate(truth["ids"]):
        sample = dataset[i]
        assert sample["ordinal"].tolist() == [truth["pairs"][sample_id]]
        assert tuple(sample["image"].shape[-2:]) == DIW_SIZES[i]  # served at its own size


def test_the_target_orders_the_two_points_only(diw):
    dataset, truth = diw
    sample = dataset[0]
    ya, xa, yb, xb, rel = truth["pairs"][sample["id"]]
    assert int(sample["mask"].sum()) == 2
    farther, nearer = ((ya, xa), (yb, xb)) if rel > 0 else ((yb, xb), (ya, xa))
    assert sample["target"][0][farther] == 2.0 and sample["target"][0][nearer] == 1.0


def test_ordinal_error_is_the_official_rule():
    log_disparity = torch.tensor([[0.0, 1.0], [1.0, 1.0]])
    pairs = torch.tensor([
        [0, 0, 0, 1, 1],  # B nearer (1 > 0), A farther: right
        [0, 0, 0, 1, -1],  # claimed A nearer: wrong
        [0, 1, 1, 1, 1],  # a tie is "B not nearer": wrong when A is farther
        [0, 1, 1, 1, -1],  # ... and right when A is nearer
    ])  # fmt: skip
    assert ordinal_errors(log_disparity, pairs).tolist() == [0.0, 1.0, 1.0, 0.0]
    assert whdr([0.0, 1.0, 1.0]) == pytest.approx(2 / 3) and whdr([]) is None


def _depth_with(sample, farther_first: bool) -> torch.Tensor:
    """A depth map at 1/2 the image size whose order at the pair is right or wrong."""
    ya, xa, yb, xb, rel = sample["ordinal"][0].tolist()
    height, width = sample["image"].shape[-2:]
    rows = torch.arange(height, dtype=torch.float32)[:, None]
    cols = torch.arange(width, dtype=torch.float32)[None, :]
    # Depth growing along the A->B direction puts B farther; flip its sign to put A farther.
    direction = (yb - ya) * rows + (xb - xa) * cols
    a_farther = (rel > 0) == farther_first
    depth = torch.exp(0.05 * (-direction if a_farther else direction))
    return depth


def test_whdr_of_a_run_is_the_fraction_of_wrongly_ordered_images(diw):
    dataset, truth = diw
    protocol = get_protocol("diw")
    right = [True, False, True]  # hand-made: image 1 ordered wrongly -> WHDR 1/3

    def predict(samples):
        return [torch.log(_depth_with(s, right[truth["ids"].index(s["id"])])) for s in samples]

    evaluator = OrdinalEvaluator(protocol, "log_depth")
    run_on_dataset(
        dataset, Predictor(predict, Frame.SAMPLE), "log_depth", protocol, [evaluator],
        progress=False,
    )  # fmt: skip
    summary = evaluator.evaluate()
    assert summary["scale"]["whdr"] == pytest.approx(1 / 3)
    assert summary["scale_shift"]["whdr"] == pytest.approx(1 / 3)
    assert summary["headline"] == "whdr" and summary["num_samples"] == 3
    assert [row["scale_whdr"] for row in evaluator.rows] == [0.0, 1.0, 0.0]


def test_prediction_is_upsampled_to_the_image_before_the_pair_is_read(diw):
    dataset, _ = diw
    protocol = get_protocol("diw")
    sample = prepare_sample(dataset[0], protocol)
    low = torch.log(_depth_with(sample, True))[::2, ::2].contiguous()
    framed = frame_prediction(low, "log_depth", sample)
    assert tuple(framed.shape[-2:]) == DIW_SIZES[0]
    assert framed.disparity.shape == framed.shape


def test_the_csv_is_the_official_list(tmp_path):
    # The official eval scores every csv entry; the completeness report expects each of them.
    truth = write_diw(tmp_path / "diw")
    adapter = DATASETS.get("diw")
    assert adapter.missing_report(truth["root"]).complete
    lost = truth["root"] / "DIW_test" / "folder_1" / "img_1.thumb"
    lost.unlink()
    report = adapter.missing_report(truth["root"])
    assert (report.found, report.expected, report.missing) == (2, 3, (str(lost),))
    assert not report.complete and "found 2 of 3" in str(report)
    assert [adapter.row_id(r) for r in adapter.scan(truth["root"], "test")] == [
        truth["ids"][0],
        truth["ids"][2],
    ]
