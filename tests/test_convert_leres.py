"""The LeReS converter on a release laid out exactly as the official files (``res101.pth``).

The official layout is generated here from the architecture of the official code (LeReS
``Resnext_torch.py``: torchvision ResNeXt101-32x8d without fc; ``network_auxi.py``: ``Decoder``
with FTB/FFM/AO; ``multi_depth_model_woauxi.py``: ``RelDepthModel.depth_model`` holding
``encoder_modules.encoder`` and ``decoder_modules``), filled with random values, and run by a
reference forward written here in that layout, including the official FTB in-place ReLU and the
official inference output ``d - min(d) + 0.01``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from gp2.models import build_model, load_model
from gp2.models.leres import convert_official_leres

REPO = Path(__file__).resolve().parents[1]
ENC = "depth_model.encoder_modules.encoder."
DEC = "depth_model.decoder_modules."
LAYERS = (3, 4, 23, 3)


def add_conv(sd, name, cout, cin, k, gen, groups=1, bias=False):
    fan_in = cin // groups * k * k
    sd[name + "weight"] = torch.randn(cout, cin // groups, k, k, generator=gen) / fan_in**0.5
    if bias:
        sd[name + "bias"] = 0.1 * torch.randn(cout, generator=gen)


def add_bn(sd, name, c, gen, gain=1.0):
    sd[name + "weight"] = gain * (0.5 + torch.rand(c, generator=gen))
    sd[name + "bias"] = 0.1 * torch.randn(c, generator=gen)
    sd[name + "running_mean"] = 0.1 * torch.randn(c, generator=gen)
    sd[name + "running_var"] = 0.5 + torch.rand(c, generator=gen)
    sd[name + "num_batches_tracked"] = torch.tensor(1000)


def add_ftb(sd, name, cin, mid, gen):
    add_conv(sd, name + "conv1.", mid, cin, 3, gen, bias=True)
    add_conv(sd, name + "conv_branch.1.", mid, mid, 3, gen, bias=True)
    add_bn(sd, name + "conv_branch.2.", mid, gen)
    add_conv(sd, name + "conv_branch.4.", mid, mid, 3, gen, bias=True)


def official_depth_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """``RelDepthModel.state_dict()`` of LeReS-ResNeXt101 with random values."""
    gen = torch.Generator().manual_seed(seed)
    sd: dict[str, torch.Tensor] = {}
    add_conv(sd, ENC + "conv1.", 64, 3, 7, gen)
    add_bn(sd, ENC + "bn1.", 64, gen)
    inplanes = 64
    for layer, (planes, blocks) in enumerate(zip((64, 128, 256, 512), LAYERS), start=1):
        width = planes * 8 // 64 * 32  # torchvision: int(planes * base_width / 64) * groups
        for i in range(blocks):
            p = f"{ENC}layer{layer}.{i}."
            add_conv(sd, p + "conv1.", width, inplanes, 1, gen)
            add_bn(sd, p + "bn1.", width, gen)
            add_conv(sd, p + "conv2.", width, width, 3, gen, groups=32)
            add_bn(sd, p + "bn2.", width, gen)
            add_conv(sd, p + "conv3.", planes * 4, width, 1, gen)
            add_bn(sd, p + "bn3.", planes * 4, gen, gain=0.2)  # keeps 33 residual sums tame
            if i == 0:
                add_conv(sd, p + "downsample.0.", planes * 4, inplanes, 1, gen)
                add_bn(sd, p + "downsample.1.", planes * 4, gen)
            inplanes = planes * 4
    add_ftb(sd, DEC + "conv.", 2048, 512, gen)
    add_conv(sd, DEC + "conv1.", 256, 512, 3, gen, bias=True)
    for name, cin in (("ffm2", 1024), ("ffm1", 512), ("ffm0", 256)):
        add_ftb(sd, f"{DEC}{name}.ftb1.", cin, 256, gen)
        add_ftb(sd, f"{DEC}{name}.ftb2.", 256, 256, gen)
    add_conv(sd, DEC + "outconv.adapt_conv.0.", 128, 256, 3, gen, bias=True)
    add_bn(sd, DEC + "outconv.adapt_conv.1.", 128, gen)
    add_conv(sd, DEC + "outconv.adapt_conv.3.", 1, 128, 3, gen, bias=True)
    return sd


def release(depth_state, prefix="module."):
    """The released file: three networks, saved from DDP (``module.`` prefixes)."""
    fake_sparse = {"module.stem.0.kernel": torch.zeros(27, 3, 32)}
    return {
        "depth_model": {prefix + k: v for k, v in depth_state.items()},
        "shift_model": fake_sparse,
        "focal_model": fake_sparse,
    }


# ----------------------------------------------------------------- reference, official layout
def bn(x, sd, p):
    mean, var = sd[p + "running_mean"], sd[p + "running_var"]
    return F.batch_norm(x, mean, var, sd[p + "weight"], sd[p + "bias"], False, 0.0, 1e-5)


def conv(x, sd, p, stride=1, padding=0, groups=1):
    return F.conv2d(x, sd[p + "weight"], sd.get(p + "bias"), stride, padding, 1, groups)


def up2(x):
    return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


def ref_encoder(x, sd):
    x = F.relu(bn(conv(x, sd, ENC + "conv1.", 2, 3), sd, ENC + "bn1."))
    x = F.max_pool2d(x, 3, 2, 1)
    features = []
    for layer, blocks in enumerate(LAYERS, start=1):
        for i in range(blocks):
            p, stride = f"{ENC}layer{layer}.{i}.", 2 if i == 0 and layer > 1 else 1
            out = F.relu(bn(conv(x, sd, p + "conv1."), sd, p + "bn1."))
            out = F.relu(bn(conv(out, sd, p + "conv2.", stride, 1, 32), sd, p + "bn2."))
            out = bn(conv(out, sd, p + "conv3."), sd, p + "bn3.")
            if i == 0:
                x = bn(conv(x, sd, p + "downsample.0.", stride), sd, p + "downsample.1.")
            x = F.relu(out + x)
        features.append(x)
    return features


def ref_ftb(x, sd, p):
    x = conv(x, sd, p + "conv1.", padding=1)
    # Official: x = x + conv_branch(x), conv_branch = [ReLU(inplace=True), conv, BN, ReLU, conv].
    branch = F.relu(x, inplace=True)
    branch = F.relu(bn(conv(branch, sd, p + "conv_branch.1.", padding=1), sd, p + "conv_branch.2."))
    branch = conv(branch, sd, p + "conv_branch.4.", padding=1)
    return F.relu(x + branch)


def ref_depth(image, sd):
    """Official ``RelDepthModel.inference`` on an ImageNet-normalised image (batch 1)."""
    f = ref_encoder(image, sd)
    x = up2(conv(ref_ftb(f[3], sd, DEC + "conv."), sd, DEC + "conv1.", padding=1))
    for name, level in (("ffm2", 2), ("ffm1", 1), ("ffm0", 0)):
        p = f"{DEC}{name}."
        x = up2(ref_ftb(ref_ftb(f[level], sd, p + "ftb1.") + x, sd, p + "ftb2."))
    p = DEC + "outconv.adapt_conv."
    x = F.relu(bn(conv(x, sd, p + "0.", padding=1), sd, p + "1."))
    depth = up2(conv(x, sd, p + "3.", padding=1))
    return depth - depth.min() + 0.01


# ----------------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def official():
    return official_depth_state()


@pytest.fixture(scope="module")
def model():
    return build_model("leres_resnext101")


def test_every_official_tensor_lands_on_its_module(official, model):
    converted = convert_official_leres(release(official), model)
    assert len(converted) == len(official) == len(model.state_dict())
    model.load_state_dict(converted)
    state = model.state_dict()
    # Spot checks by module, not by name arithmetic: the deepest block, a downsample, the head.
    pairs = {
        "layer3.22.conv2.weight": model.backbone.layer3[22].conv2.weight,
        "layer4.0.downsample.1.running_var": model.backbone.layer4[0].downsample[1].running_var,
        "bn1.bias": model.backbone.bn1.bias,
    }
    for key, tensor in pairs.items():
        assert torch.equal(tensor, official[ENC + key])
    assert torch.equal(model.decoder.ffm0.ftb2.conv_branch[2].weight,
                       official[DEC + "ffm0.ftb2.conv_branch.2.weight"])  # fmt: skip
    assert torch.equal(model.decoder.outconv.adapt_conv[3].bias,
                       official[DEC + "outconv.adapt_conv.3.bias"])  # fmt: skip
    # Every official value is in the gp2 model, once.
    ours = sorted(v.double().sum().item() for v in state.values())
    theirs = sorted(v.double().sum().item() for v in official.values())
    assert ours == pytest.approx(theirs, rel=1e-6)


def test_training_checkpoint_skips_the_auxiliary_branch(official, model):
    aux = {"depth_model.auxi_modules.auxi_block1.conv.0.weight": torch.zeros(128, 64, 1, 1)}
    training = {"step": 1, "model_state_dict": {**official, **aux}}
    assert len(convert_official_leres(training, model)) == len(official)


def test_converted_model_gives_the_official_depth(official, model):
    model.load_state_dict(convert_official_leres(official, model))  # bare, no prefixes
    model.eval().double()
    try:
        image = torch.rand(1, 3, 64, 96, dtype=torch.float64)
        normalised = (image - model.mean) / model.std
        with torch.no_grad():
            expected = ref_depth(normalised, {k: v.double() for k, v in official.items()})
            depth = model(image).exp()
    finally:
        model.float()
    assert depth.shape == (1, 1, 64, 96)
    assert expected.std() > 1e-3 * expected.mean(), "degenerate reference output"
    torch.testing.assert_close(depth, expected, rtol=1e-7, atol=1e-9)


def test_mismatches_are_named(official, model):
    broken = dict(official)
    del broken[DEC + "conv1.bias"]
    broken["depth_model.extra.weight"] = torch.zeros(1)
    pattern = r"unmapped: depth_model\.extra\.weight.*missing: decoder\.conv1\.bias"
    with pytest.raises(ValueError, match=pattern):
        convert_official_leres(release(broken), model)
    broken = {**official, DEC + "ata.fc.0.weight": torch.zeros(1)}  # the unused ATA block
    with pytest.raises(ValueError, match=r"unexpected: decoder\.ata\.fc\.0\.weight"):
        convert_official_leres(broken, model)
    with pytest.raises(ValueError, match="leres_resnext101 only"):
        convert_official_leres(official, build_model("tiny_lrn"))


@pytest.mark.slow
def test_script_writes_a_checkpoint_load_model_opens(official, tmp_path):
    src, dst = tmp_path / "res101.pth", tmp_path / "leres_gp2.pt"
    torch.save(release(official), src)
    command = [sys.executable, str(REPO / "scripts" / "convert_official.py"), str(src), str(dst)]
    command += ["--from", "leres", "--model", "leres_resnext101"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    loaded = load_model(dst).double()
    image = torch.rand(1, 3, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        expected = ref_depth(
            (image - loaded.mean) / loaded.std, {k: v.double() for k, v in official.items()}
        )  # noqa: E501
        torch.testing.assert_close(loaded(image).exp(), expected, rtol=1e-7, atol=1e-9)
