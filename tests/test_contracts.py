"""Registry-wide contracts (docs/design.md §2): every model, dataset, loss and metric registered.

Each test is parametrised over a registry, not over a hand list, so a new entry is checked the
day it is registered. Where an entry's contract honestly differs (an inference chain, a loss that
is not zero at the ground truth), the tables below say so and why; an entry missing from a table
that must declare it fails the suite instead of being skipped.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

import gp2.evaluation  # noqa: F401  (registers the metrics)
from gp2.data import build_dataset, dataset_names
from gp2.errors import ConfigError
from gp2.evaluation.metrics import POINT_METRICS
from gp2.losses import NOT_DEPTH_LOSSES, build_loss, depth_loss_names, loss_names
from gp2.losses.pcm import pcm_loss
from gp2.models import NOT_IMAGE_MODELS, build_model, depth_model_names, model_names
from gp2.models.lrn import input_multiple
from gp2.models.pcm import pcm_training_pair
from gp2.registry import DATASETS, METRICS
from gp2.structures import PredictionSpace, Supervision, TargetKind, gt_grid_fits
from tests.fixtures.registry import FIXTURES

# --- models -------------------------------------------------------------------------------------

# Each model sees [2, 3, m, 2m] with m its input multiple (32; a ViT's patch size).
MODEL_BATCH = 2
# Options a registered entry needs to build (the generic timm entries name their encoder).
MODEL_OPTIONS = {
    "timm_lrn": {"encoder": "resnet18"},
    "timm_dpt": {"encoder": "vit_tiny_patch16_224"},
}
# Models that are inference chains, not networks trained end to end by the depth losses.
INFERENCE_CHAINS = {
    "leres_pcm": "LeReS + PCM: the PCM regressors start at the identity (zero-init heads) and "
    "are trained apart with pcm_loss on pcm_training_pair; the depth losses train the depth model",
}
# Parameters that get no gradient at init, by construction, per model.
# timm ResNets and RegNets zero-init the last BN of every residual block (zero_init_last), so
# the branch in front of it learns only once that BN's weight moves.
_RESNET_BRANCH = re.compile(r"backbone\.(trunk\.)?layer\d\.\d+\.(conv[123]|bn[12])\.")
NO_GRADIENT_AT_INIT = {
    "leres_resnext101": _RESNET_BRANCH,
    "resnet50_lrn": _RESNET_BRANCH,
    # resnet18: basic blocks, bn2 last
    "timm_lrn": re.compile(r"backbone\.trunk\.layer\d\.\d+\.(conv1|bn1|conv2)\."),
    "regnetx_lrn": re.compile(r"backbone\.trunk\.s\d\.b\d+\.(conv[12]\.|conv3\.conv\.)"),
}
# The training loss is invariant to a constant shift of log depth, so a bias added to the
# output has a gradient that is zero up to rounding: exactly 0.0 for some presets (b0_lrn).
ZERO_UP_TO_ROUNDING = re.compile(r"^decoder\.head\.bias$")


def _built(name: str) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(name, **MODEL_OPTIONS.get(name, {}))


def _input(model: torch.nn.Module, seed: int) -> torch.Tensor:
    multiple = input_multiple(model)
    shape = (MODEL_BATCH, 3, multiple, 2 * multiple)
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("name", depth_model_names())
def test_model_forward_gives_finite_log_depth_per_image(name):
    model = _built(name).eval()
    assert PredictionSpace(model.output_space) == PredictionSpace.LOG_DEPTH
    assert model.config == {"name": name, **MODEL_OPTIONS.get(name, {})}
    assert model.pretrained_info is None, "built without weights"
    image = _input(model, seed=1)
    with torch.no_grad():
        log_depth = model(image)
        alone = model(image[1:])
    batch, _, height, width = image.shape
    assert log_depth.shape == (batch, 1, height, width) and log_depth.dtype == torch.float32
    assert torch.isfinite(log_depth).all()
    assert log_depth[0].std() > 0, "a constant map says nothing about geometry"
    # Eval mode: an image's prediction does not depend on the rest of its batch.
    torch.testing.assert_close(alone, log_depth[1:], rtol=1e-4, atol=1e-4)


def test_the_entries_given_options_need_them():
    assert set(MODEL_OPTIONS) <= set(model_names())
    for name in MODEL_OPTIONS:
        with pytest.raises(ConfigError, match="needs model.options.encoder"):
            build_model(name)


@pytest.mark.parametrize("name", [n for n in depth_model_names() if n not in INFERENCE_CHAINS])
def test_model_trains_through_a_depth_loss(name):
    model = _built(name).train()
    image = _input(model, seed=2)
    log_depth = model(image)
    depth = torch.rand(MODEL_BATCH, 1, *image.shape[2:]) + 0.5
    mask = torch.ones_like(depth, dtype=torch.bool)
    total, _ = build_loss("gp2")(log_depth, depth, mask, torch.tensor([True, False]))
    total.sum().backward()
    no_gradient = NO_GRADIENT_AT_INIT.get(name)
    for key, param in model.named_parameters():
        assert param.grad is not None, f"{key} is not in the graph"
        assert torch.isfinite(param.grad).all(), key
        expect_zero = no_gradient is not None and no_gradient.search(key) is not None
        if ZERO_UP_TO_ROUNDING.search(key):
            assert float(param.grad.abs().sum()) < 1e-6, key
            continue
        assert (param.grad.abs().sum() == 0) == expect_zero, key


@pytest.mark.parametrize("name", sorted(INFERENCE_CHAINS))
def test_inference_chain_is_deterministic_and_trains_its_own_way(name):
    model = _built(name).eval()
    image = _input(model, seed=3)
    with torch.no_grad():
        assert torch.equal(model(image), model(image)), "eval must pick the same points"
    depth = torch.rand(2, 1, 32, 32, generator=torch.Generator().manual_seed(4)) + 1.0
    pair = pcm_training_pair(depth, torch.full((2,), 30.0), generator=torch.Generator())
    model.pcm.train()
    prediction = model.pcm(pair["depth_norm"], pair["focal_px"])
    assert prediction["focal_scale"].shape == prediction["shift"].shape == (2,)
    per_sample = pcm_loss(prediction, pair)
    assert per_sample.shape == (2,) and torch.isfinite(per_sample).all()
    per_sample.sum().backward()
    heads = [model.pcm.shift_model.head[-1].weight, model.pcm.focal_model.head[-1].weight]
    assert all(h.grad is not None and h.grad.abs().sum() > 0 for h in heads)


# --- datasets -----------------------------------------------------------------------------------


# Adapters whose GT ships on a coarser grid than their images (``gt_scale``), and why; every
# other adapter serves image and GT on one grid.
COARSER_GT = {
    "eth3d": "the official release renders the GT at 1/4 of the image resolution, and the "
    "official eval gives the network the full image",
}


def test_every_adapter_with_a_coarser_gt_declares_why():
    declared = {name for name in dataset_names() if DATASETS.get(name).gt_scale != 1}
    assert declared == set(COARSER_GT)


def test_the_gt_grid_rule_rounds_each_side_either_way():
    assert gt_grid_fits((48, 64), (48, 64)) and not gt_grid_fits((48, 64), (48, 63))
    assert gt_grid_fits((6048, 4032), (1512, 1008), 4)
    # 4030 / 4 = 1007.5: both 1007 and 1008 fit, nothing further.
    assert gt_grid_fits((6048, 4030), (1512, 1007), 4)
    assert gt_grid_fits((6048, 4030), (1512, 1008), 4)
    assert not gt_grid_fits((6048, 4030), (1512, 1006), 4)
    assert not gt_grid_fits((6048, 4032), (1513, 1008), 4)
    assert not gt_grid_fits((6048, 4032), (6048, 4032), 4)
    with pytest.raises(ValueError, match="gt_scale"):
        gt_grid_fits((4, 4), (4, 4), 0)


def test_every_registered_dataset_has_a_fixture_writer_and_no_writer_is_stale():
    registered = set(dataset_names())
    assert not registered - set(FIXTURES), "add a writer to tests/fixtures/registry.py"
    assert not set(FIXTURES) - registered, "a fixture for a dataset that is not registered"


@pytest.mark.parametrize("name", dataset_names())
def test_dataset_samples_obey_the_sample_contract(name, tmp_path):
    if name not in FIXTURES:
        pytest.fail(f"dataset {name!r} has no fixture writer in tests/fixtures/registry.py")
    fixture = FIXTURES[name](tmp_path / name)
    dataset = build_dataset(name, fixture.root, fixture.split, **fixture.options)
    assert len(dataset) >= 1
    ids = [_check_sample(dataset[i], name) for i in range(len(dataset))]
    assert len(set(ids)) == len(ids), "ids must name samples uniquely"


def _check_sample(sample, name: str) -> str:
    image, target, mask = sample["image"], sample["target"], sample["mask"]
    assert image.dtype == torch.float32 and image.ndim == 3 and image.shape[0] == 3
    assert image.min() >= 0.0 and image.max() <= 1.0
    # One grid, or the adapter's declared coarser GT grid (present only then, as an int).
    gt_scale = sample.get("gt_scale", 1)
    assert type(gt_scale) is int and gt_scale == DATASETS.get(name).gt_scale
    assert ("gt_scale" in sample) == (name in COARSER_GT)
    height, width = target.shape[1:]
    assert gt_grid_fits(tuple(image.shape[1:]), (height, width), gt_scale)
    if gt_scale == 1:
        assert image.shape[1:] == (height, width)
    assert target.dtype == torch.float32 and target.shape == (1, height, width)
    assert mask.dtype == torch.bool and mask.shape == (1, height, width) and mask.any()
    supervision = Supervision(sample["supervision"])
    kind = TargetKind(sample["target_kind"])
    assert kind == (TargetKind.DISPARITY if supervision == Supervision.UTSS else TargetKind.DEPTH)
    valid = target[mask]
    assert torch.isfinite(valid).all()
    if kind == TargetKind.DEPTH:
        assert (valid > 0).all(), "depth must be positive wherever it is valid"
    if "intrinsics" in sample:
        assert sample["intrinsics"].dtype == torch.float32
        assert sample["intrinsics"].shape == (3, 3)
    assert sample["dataset"] == name
    assert isinstance(sample["id"], str) and sample["id"]
    return sample["id"]


# --- losses -------------------------------------------------------------------------------------

# What a perfect prediction (log-depth of the true depth) gives. Every registered loss must be in
# exactly one table, so a new loss declares its behaviour.
ZERO_AT_TRUTH = {"gp2", "megadepth_grad", "midas", "midas_grad", "midas_ssi", "silog",
                 "uts", "uts_only", "utss", "utss_only"}  # fmt: skip
NOT_ZERO_AT_TRUTH = {
    "edge_ranking": "a logistic ranking penalty: correctly ordered pairs still pay log(1+e^-x)",
    "ilnr": "fits the raw output to a trimmed-normalised target: zero only at that one map",
    "msgil": "gradients of the raw output vs the normalised target, not of log-depth",
    "leres": "ILNR + MSGIL + ranking",
}
# Losses that read the prediction as raw values rather than log-depth up to a shift.
NOT_SHIFT_INVARIANT = {"ilnr", "leres"}
SEEDED = {"edge_ranking", "leres"}  # sampling losses: a fixed seed so calls draw the same pairs


def _loss(name: str):
    return build_loss(name, seed=0) if name in SEEDED else build_loss(name)


@pytest.fixture(scope="module")
def mixed_batch():
    """Two UTS rows (depth x 2.5) and two UTSS rows (disparity 0.7/d + 0.3), 20 % invalid."""
    g = torch.Generator().manual_seed(0)
    depth = torch.rand(4, 1, 24, 32, generator=g) * 4 + 1
    mask = torch.rand(4, 1, 24, 32, generator=g) > 0.2
    is_uts = torch.tensor([True, True, False, False])
    target = torch.where(is_uts.view(-1, 1, 1, 1), 2.5 * depth, 0.7 / depth + 0.3)
    noise = 0.3 * torch.randn(4, 1, 24, 32, generator=g)
    return torch.log(depth), target, mask, is_uts, noise


def test_every_loss_declares_its_value_at_the_truth():
    assert set(depth_loss_names()) == ZERO_AT_TRUTH | set(NOT_ZERO_AT_TRUTH)
    assert not ZERO_AT_TRUTH & set(NOT_ZERO_AT_TRUTH)


def test_the_exempt_entries_are_registered_and_keep_their_own_contracts():
    """A loss or model outside the depth contracts is still registered, says what it maps, and
    holds its own: the PCM loss is zero at the truth and grows per factor; the PCM model
    regresses two numbers per sample from a depth map and a focal."""
    assert set(NOT_DEPTH_LOSSES) <= set(loss_names()) and set(NOT_IMAGE_MODELS) <= set(
        model_names()
    )
    assert not set(NOT_DEPTH_LOSSES) & set(depth_loss_names())
    assert not set(NOT_IMAGE_MODELS) & set(depth_model_names())
    truth = {"focal_scale": torch.tensor([0.8, 1.5]), "shift": torch.tensor([0.1, -0.2])}
    loss = build_loss("pcm")
    per_sample, terms = loss(truth, truth)
    assert torch.equal(per_sample, torch.zeros(2)) and set(terms) == {"focal_scale", "shift"}
    off = {"focal_scale": truth["focal_scale"] + 0.1, "shift": truth["shift"] - 0.3}
    torch.testing.assert_close(loss(off, truth)[0], torch.tensor([0.4, 0.4]))
    torch.manual_seed(0)
    pcm = build_model("pcm", num_points=64, width=4, grid=4).eval()
    depth = torch.rand(2, 1, 16, 16, generator=torch.Generator().manual_seed(1)) + 1.0
    pair = pcm_training_pair(depth, torch.full((2,), 20.0), generator=torch.Generator())
    with torch.no_grad():
        prediction = pcm(pair["depth_norm"], pair["focal_px"])
    assert prediction["focal_scale"].shape == prediction["shift"].shape == (2,)


@pytest.mark.parametrize("name", depth_loss_names())
def test_loss_is_per_image_finite_and_the_weighted_sum_of_its_terms(name, mixed_batch):
    log_depth, target, mask, is_uts, _ = mixed_batch
    loss = _loss(name)
    total, terms = loss(log_depth, target, mask, is_uts)
    assert total.shape == (4,) and total.dtype == torch.float32 and torch.isfinite(total).all()
    assert terms and all(t.shape == (4,) and torch.isfinite(t).all() for t in terms.values())
    weighted = sum(w * terms[k] for k, w in loss.weights.items())
    torch.testing.assert_close(total, weighted)


@pytest.mark.parametrize("name", depth_loss_names())
def test_loss_is_best_at_the_truth(name, mixed_batch):
    log_depth, target, mask, is_uts, noise = mixed_batch
    at_truth, _ = _loss(name)(log_depth, target, mask, is_uts)
    perturbed, _ = _loss(name)(log_depth + noise, target, mask, is_uts)
    if name in ZERO_AT_TRUTH:
        assert torch.all(at_truth.abs() < 1e-5), at_truth
    seen = perturbed != 0  # depth-space losses are exactly 0 on UTSS rows
    assert seen.any() and torch.all(at_truth[seen] < perturbed[seen])


@pytest.mark.parametrize("name", depth_loss_names())
def test_loss_ignores_the_unknown_depth_scale_and_log_depth_shift(name, mixed_batch):
    log_depth, target, mask, is_uts, noise = mixed_batch
    prediction = log_depth + noise
    base, _ = _loss(name)(prediction, target, mask, is_uts)
    rescaled = torch.where(is_uts.view(-1, 1, 1, 1), 3.0 * target, target)
    scaled, _ = _loss(name)(prediction, rescaled, mask, is_uts)
    torch.testing.assert_close(scaled, base, rtol=1e-4, atol=1e-5)
    shifted, _ = _loss(name)(prediction + 0.7, target, mask, is_uts)
    if name in NOT_SHIFT_INVARIANT:
        assert not torch.allclose(shifted[is_uts], base[is_uts], rtol=1e-3)
    else:
        torch.testing.assert_close(shifted, base, rtol=1e-4, atol=1e-5)


# --- metrics ------------------------------------------------------------------------------------


def _metric_inputs(name: str):
    """(truth, a wrong prediction, mask) in the metric's own space: depth maps or point maps."""
    g = torch.Generator().manual_seed(5)
    depth = torch.rand(3, 1, 16, 20, generator=g) * 5 + 0.5
    mask = torch.rand(3, 1, 16, 20, generator=g) > 0.2
    wrong = depth * torch.where(torch.rand(depth.shape, generator=g) > 0.5, 2.5, 0.7)
    if name not in POINT_METRICS:
        return depth, wrong, mask
    rays = torch.cat([torch.rand(3, 16, 20, 2, generator=g) - 0.5, torch.ones(3, 16, 20, 1)], -1)
    return rays * depth[:, 0, ..., None], rays * wrong[:, 0, ..., None], mask


@pytest.mark.parametrize("name", METRICS.names())
def test_metric_is_zero_at_the_truth_and_positive_off_it(name):
    truth, wrong, mask = _metric_inputs(name)
    metric = METRICS.get(name)
    best = metric(truth, truth, mask)
    worse = metric(wrong, truth, mask)
    assert best.shape == worse.shape == (3,)
    assert torch.all(best.abs() < 1e-5), best
    assert torch.isfinite(worse).all() and torch.all(worse > 1e-3), worse


# --- official split lists -----------------------------------------------------------------------

OFFICIAL = Path(__file__).resolve().parents[1] / "data_manifests" / "official"
# The id scheme each adapter's ``sample_id`` produces, for the datasets with an official list.
ID_SCHEMES = {
    "nyu": r"\d{4}",  # 1-based index into the labelled .mat
    "tum": r"[A-Za-z0-9_-]{11}_\d+",  # <sequence id>_<frame>
    "sintel": r"[a-z]+_\d__frame_\d{4}",
    "eth3d": r"[a-z_0-9]+__DSC_\d{4}",
    "ibims1": r"[a-z]+_\d{2}",
}
OFFICIAL_LISTS = sorted(OFFICIAL.glob("*.txt"))


def _official_ids(path: Path) -> tuple[list[str], list[str]]:
    """(header comment lines, ids) of an official list; comments only at the top."""
    lines = path.read_text().splitlines()
    header = [line for line in lines if line.startswith("#")]
    assert lines[: len(header)] == header, f"{path.name}: comments belong at the top"
    return header, lines[len(header) :]


def test_official_lists_cover_the_documented_datasets():
    assert sorted(p.stem for p in OFFICIAL_LISTS) == sorted(f"{n}_test" for n in ID_SCHEMES)


@pytest.mark.parametrize("path", OFFICIAL_LISTS, ids=lambda p: p.stem)
def test_official_list_has_the_documented_count_and_unique_ids(path):
    name, _, split = path.stem.rpartition("_")
    header, ids = _official_ids(path)
    assert header and any("ource" in line for line in header), "the header names its source"
    assert len(ids) == DATASETS.get(name).expected_counts[split]
    assert len(set(ids)) == len(ids)
    assert all(re.fullmatch(ID_SCHEMES[name], i) for i in ids), name
    if name == "nyu":
        assert min(map(int, ids)) >= 1 and max(map(int, ids)) <= 1449


@pytest.mark.parametrize("name", sorted(ID_SCHEMES))
def test_adapter_ids_follow_the_official_lists_scheme(name, tmp_path):
    fixture = FIXTURES[name](tmp_path / name)
    dataset = build_dataset(name, fixture.root, fixture.split, **fixture.options)
    ids = [dataset.sample_id(row) for row in dataset.rows]
    assert ids and all(re.fullmatch(ID_SCHEMES[name], i) for i in ids), ids
