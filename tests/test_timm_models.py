"""GP² for any timm encoder (docs/design.md §5): every timm_lrn / DPT preset and one arbitrary
timm CNN and ViT, built from random init (nothing downloaded), at small non-square inputs.

Each model is built once per file; tests that train work on a copy.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from gp2.errors import ConfigError
from gp2.losses import build_loss
from gp2.models import build_model, load_model, predict, save_model
from gp2.models.dpt import DPT_PRESETS
from gp2.models.export import export_onnx
from gp2.models.inference import network_input_size, optimize_for_inference
from gp2.models.lrn import input_multiple
from gp2.models.timm_encoders import input_normalization
from gp2.models.timm_lrn import TIMM_LRN_PRESETS

# (preset, options): the presets, then any timm name through the generic entries.
ARBITRARY = [
    ("timm_lrn", {"encoder": "resnet18"}),
    ("timm_dpt", {"encoder": "vit_tiny_patch16_224"}),
]
CASES = [(name, {}) for name in [*TIMM_LRN_PRESETS, *DPT_PRESETS]] + ARBITRARY
IDS = [name if not options else f"{name}-{options['encoder']}" for name, options in CASES]
PARAMS_M = {
    **{name: spec.params_m for name, spec in TIMM_LRN_PRESETS.items()},
    **{name: spec.params_m for name, spec in DPT_PRESETS.items()},
    "timm_lrn-resnet18": 13.1,
    "timm_dpt-vit_tiny_patch16_224": 6.2,
}
# Training and the save/load round trip run every case in the slow run; the default run keeps
# the cases that cover each code path: one builder per kind (timm_lrn, timm_dpt) at its
# smallest, the 4-level stride-4 CNN (ConvNeXt) and DINOv2's patch-14 ViT.
COVERED_BY = {
    "resnet50_lrn": "timm_lrn-resnet18",
    "regnetx_lrn": "timm_lrn-resnet18",
    "efficientnetv2_s_lrn": "timm_lrn-resnet18",
    "dinov2_base_dpt": "dinov2_small_dpt",
}
HEAVY = [
    pytest.param(i, marks=pytest.mark.slow) if i in COVERED_BY else pytest.param(i) for i in IDS
]
_BUILT: dict[str, torch.nn.Module] = {}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """On these tiny maps one intra-op thread does the file's work in a fifth of the CPU time
    of two (measured: 28 s against 154 s user time on the 2-core VM), the rest being spin-waits."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def built(case_id: str) -> torch.nn.Module:
    """The case's model (eval mode, seeded random init), built once for this file."""
    if case_id not in _BUILT:
        name, options = CASES[IDS.index(case_id)]
        torch.manual_seed(0)
        _BUILT[case_id] = build_model(name, **options).eval()
    return _BUILT[case_id]


def sizes(model: torch.nn.Module) -> list[tuple[int, int]]:
    """Two small non-square inputs, both ways round, at the model's stride."""
    m = input_multiple(model)
    return [(m, 2 * m), (3 * m, m)]


def batch(model: torch.nn.Module, seed: int) -> torch.Tensor:
    height, width = sizes(model)[0]
    return torch.rand(2, 3, height, width, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("case_id", IDS)
def test_output_shape_at_non_square_sizes(case_id):
    model = built(case_id)
    for height, width in sizes(model):
        with torch.no_grad():
            log_depth = model(torch.rand(2, 3, height, width))
        assert log_depth.shape == (2, 1, height, width) and torch.isfinite(log_depth).all()
        assert log_depth[0].std() > 0
    m = input_multiple(model)
    with pytest.raises(ValueError, match=f"not a multiple of {m}"):
        model(torch.rand(1, 3, 2 * m + 2, 2 * m))


def test_the_stride_is_the_encoders_and_the_size_rule_reads_it():
    assert input_multiple(built("dinov2_small_dpt")) == 14  # DINOv2's patch
    assert input_multiple(built("timm_dpt-vit_tiny_patch16_224")) == 16
    assert all(input_multiple(built(name)) == 32 for name in TIMM_LRN_PRESETS)
    model = built("dinov2_small_dpt")
    multiple = input_multiple(model)
    assert network_input_size(100, 150, short_side=28, multiple=multiple) == (28, 42)
    image = (np.random.default_rng(0).random((50, 75, 3)) * 255).astype(np.uint8)
    out = predict(model, image, short_side=28, multiple=multiple)
    assert out["log_depth"].shape == (50, 75) and torch.isfinite(out["log_depth"]).all()


@pytest.mark.parametrize("case_id", HEAVY)
def test_two_training_steps_lower_the_loss_on_a_fixed_batch(case_id):
    model = copy.deepcopy(built(case_id)).train()
    image = batch(model, seed=1)
    depth = torch.rand(2, 1, *image.shape[-2:], generator=torch.Generator().manual_seed(2)) + 0.5
    mask = torch.ones_like(depth, dtype=torch.bool)
    is_uts = torch.tensor([True, False])
    loss_fn = build_loss("gp2")
    # Adam's first steps move every weight by about lr: 3e-5 is small enough for all cases
    # (at 1e-4 the second step of resnet50_lrn overshoots: train-mode BN over 1x2 maps at /32).
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-5)
    losses = []
    for _ in range(3):
        per_image, _ = loss_fn(model(image), depth, mask, is_uts)
        loss = per_image.mean()
        losses.append(loss.item())
        if len(losses) < 3:
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    assert losses[0] > losses[1] > losses[2], losses


@pytest.mark.parametrize("case_id", HEAVY)
def test_save_load_round_trip(case_id, tmp_path):
    model = built(case_id)
    path = save_model(tmp_path / "model.pt", model)
    loaded = load_model(path)
    assert loaded.config == model.config and loaded.input_multiple == model.input_multiple
    assert torch.equal(loaded.mean, model.mean) and torch.equal(loaded.std, model.std)
    image = batch(model, seed=3)
    with torch.no_grad():
        assert torch.equal(loaded(image), model(image))


def test_the_normalisation_follows_the_weights_and_travels_with_the_checkpoint(tmp_path):
    imagenet = ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
    assert input_normalization("vit_base_patch16_224") == ((0.5,) * 3, (0.5,) * 3)  # augreg
    assert input_normalization("vit_base_patch16_224", "timm:vit_base_patch16_224.mae") == imagenet
    assert input_normalization("tf_efficientnetv2_s", "imagenet") == ((0.5,) * 3, (0.5,) * 3)
    model = copy.deepcopy(built("timm_dpt-vit_tiny_patch16_224"))
    model.mean.copy_(torch.tensor([0.1, 0.2, 0.3]).view(1, 3, 1, 1))
    loaded = load_model(save_model(tmp_path / "m.pt", model))
    assert loaded.mean.flatten().tolist() == pytest.approx([0.1, 0.2, 0.3])


@pytest.mark.parametrize("case_id", IDS)
def test_fast_path_gives_the_same_map(case_id):
    model = built(case_id)
    fast = optimize_for_inference(model)
    image = batch(model, seed=4)
    with torch.inference_mode():
        torch.testing.assert_close(fast(image), model(image), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("case_id", IDS)
def test_parameter_count(case_id):
    count = sum(p.numel() for p in built(case_id).parameters())
    assert round(count / 1e6, 1) == PARAMS_M[case_id]


def test_lrn_fusion_widths_are_the_encoders_levels():
    model = built("convnext_tiny_lrn")
    assert model.backbone.channels == [96, 192, 384, 768]
    assert model.backbone.reductions == [4, 8, 16, 32]
    assert [f.out_channels for f in model.decoder.fuse] == [96, 192, 384]
    assert [f.in_channels for f in model.decoder.fuse] == [192, 384, 768]
    assert model.decoder.factors == [4, 2, 2, 2]  # head x4 from /4, then x2 per level
    assert len(built("resnet50_lrn").decoder.crp) == 5


def test_options_and_names_fail_with_one_line():
    with pytest.raises(ConfigError, match="timm_lrn needs model.options.encoder"):
        build_model("timm_lrn")
    with pytest.raises(ConfigError, match=r"not a timm model name.*Did you mean resnet18"):
        build_model("timm_lrn", encoder="resnet18x")
    with pytest.raises(ConfigError, match="no tag: the weights go in model.pretrained"):
        build_model("timm_lrn", encoder="resnet18.a1_in1k")
    with pytest.raises(ConfigError, match="no timm ViT with forward_intermediates"):
        build_model("timm_dpt", encoder="resnet18")
    with pytest.raises(ConfigError, match="no ImageNet-1k weights"):
        build_model("dinov2_small_dpt", pretrained="imagenet")
    with pytest.raises(ConfigError, match=r"Did you mean timm:resnet18\.a1_in1k\?"):
        build_model("timm_lrn", encoder="resnet18", pretrained="timm:resnet18.a1_in1kx")


# --- ONNX ----------------------------------------------------------------------------------------


def exported(model: torch.nn.Module, path):
    """An onnxruntime session of ``model`` written by gp2.models.export.export_onnx."""
    pytest.importorskip("onnx", reason="optional extra: pip install -e .[onnx]")
    onnxruntime = pytest.importorskip("onnxruntime", reason="optional extra")
    export_onnx(model, path)
    return onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def onnx_error(session, model: torch.nn.Module, size: tuple[int, int]) -> float:
    image = torch.rand(2, 3, *size)
    with torch.no_grad():
        expected = model(image).numpy()
    (got,) = session.run(None, {"image": image.numpy()})
    assert got.shape == expected.shape
    return float(np.abs(got - expected).max())


def test_onnx_export_of_a_cnn_has_dynamic_size_and_matches_torch(tmp_path):
    model = built("timm_lrn-resnet18")
    session = exported(model, tmp_path / "cnn.onnx")
    assert max(onnx_error(session, model, size) for size in [(64, 96), (96, 64), (32, 64)]) < 1e-4


def test_onnx_export_of_a_vit_at_its_grid_matches_torch(tmp_path):
    # At other sizes timm resamples the position embedding with antialiased bicubic
    # interpolation, which the opset-17 exporter has no op for: a ViT exports at one size.
    model = built("timm_dpt-vit_tiny_patch16_224")
    grid = tuple(model.backbone.trunk.patch_embed.grid_size)
    size = (grid[0] * model.input_multiple, grid[1] * model.input_multiple)  # 224 x 224
    assert model.backbone.export_size == size
    session = exported(model, tmp_path / "vit.onnx")
    assert onnx_error(session, model, size) < 1e-4
