"""The official-GP² converter on state dicts laid out exactly as the official release.

The official layouts are generated here from the architecture rules of the official code's
dependencies (efficientnet-pytorch 0.6.3 for B0–B5 via smp 0.1.0, geffnet 0.9.8 for Lite0,
torchvision's MobileNetV2 for MN), with random values, and run by a reference forward written
in the official layout. The converted gp2
model must predict minus that output (official = log-disparity, gp2 = log-depth).
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from gp2.models import build_model, load_model
from gp2.models.convert import convert_checkpoint, convert_official_gp2

REPO = Path(__file__).resolve().parents[1]
BN = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")

# (repeats, kernel, stride, expand, in, out) of EfficientNet-B0; B5 scales width 1.6, depth 2.2.
B0_ARGS = [
    (1, 3, 1, 1, 32, 16),
    (2, 3, 2, 6, 16, 24),
    (2, 5, 2, 6, 24, 40),
    (3, 3, 2, 6, 40, 80),
    (3, 5, 1, 6, 80, 112),
    (4, 5, 2, 6, 112, 192),
    (1, 3, 1, 6, 192, 320),
]
# (width, depth) multipliers of efficientnet-pytorch, and the last flat block of each smp 0.1.0
# stage (its stage_idxs minus one: b0 3,5,9,16 ... b5 8,13,27,39).
EFFNET = {
    "b0_lrn": ((1.0, 1.0), (2, 4, 8, 15)),
    "b1_lrn": ((1.0, 1.1), (4, 7, 15, 22)),
    "b2_lrn": ((1.1, 1.2), (4, 7, 15, 22)),
    "b3_lrn": ((1.2, 1.4), (4, 7, 17, 25)),
    "b4_lrn": ((1.4, 1.8), (5, 9, 21, 31)),
    "b5_lrn": ((1.6, 2.2), (7, 12, 26, 38)),
}
B5_TAP_BLOCKS = EFFNET["b5_lrn"][1]
LITE0_TAP_STAGES = (0, 1, 2, 3, 6)
# torchvision MobileNetV2 (expand t, channels c, repeats n, stride s); the official encoder's
# levels end after features 1, 3, 6, 13, 17 (a level starts at each stride-2 block).
MN_ARGS = [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1),
           (6, 160, 3, 2), (6, 320, 1, 1)]  # fmt: skip
MN_LEVEL_STARTS = (0, 2, 4, 7, 14)
ALL_MODELS = ("mn_lrn", "lite0_lrn", *EFFNET)


def round_filters(filters: int, width: float) -> int:
    scaled = filters * width
    new = max(8, int(scaled + 4) // 8 * 8)
    return new + 8 if new < 0.9 * scaled else new


def effnet_blocks(model_name: str = "b5_lrn") -> list[dict]:
    (width, depth), _ = EFFNET[model_name]
    blocks = []
    for repeats, k, stride, expand, inp, out in B0_ARGS:
        inp, out = round_filters(inp, width), round_filters(out, width)
        for i in range(math.ceil(depth * repeats)):
            block_in = inp if i == 0 else out
            blocks.append(dict(k=k, s=stride if i == 0 else 1, e=expand, inp=block_in, out=out))
    return blocks


def mn_blocks() -> list[dict]:
    blocks, inp = [], 32
    for expand, out, repeats, stride in MN_ARGS:
        for i in range(repeats):
            blocks.append(dict(k=3, s=stride if i == 0 else 1, e=expand, inp=inp, out=out))
            inp = out
    return blocks


def lite0_stages() -> list[list[dict]]:
    stages, inp = [], 32
    for repeats, k, stride, expand, _, out in B0_ARGS:
        stage = []
        for i in range(repeats):
            stage.append(dict(k=k, s=stride if i == 0 else 1, e=expand, inp=inp, out=out))
            inp = out
        stages.append(stage)
    return stages


class Official:
    """Builds an official-layout state dict with random values (float64)."""

    def __init__(self, seed: int = 0):
        self.gen = torch.Generator().manual_seed(seed)
        self.state: dict[str, torch.Tensor] = {}

    def conv(self, key: str, out: int, inp: int, k: int = 1, bias: bool = False) -> None:
        fan_in = inp * k * k
        w = torch.randn(out, inp, k, k, generator=self.gen, dtype=torch.float64)
        self.state[key + ".weight"] = w / math.sqrt(fan_in)
        if bias:
            self.state[key + ".bias"] = 0.1 * torch.randn(out, generator=self.gen).double()

    def bn(self, key: str, channels: int) -> None:
        def uniform(lo, hi):
            return lo + (hi - lo) * torch.rand(channels, generator=self.gen, dtype=torch.float64)

        self.state[key + ".weight"] = uniform(0.5, 1.0)
        self.state[key + ".bias"] = 0.1 * torch.randn(channels, generator=self.gen).double()
        self.state[key + ".running_mean"] = 0.1 * torch.randn(channels, generator=self.gen).double()
        self.state[key + ".running_var"] = uniform(0.5, 1.5)
        self.state[key + ".num_batches_tracked"] = torch.tensor(1000)

    def effnet_encoder(self, model_name: str, p: str = "branches.0.") -> None:
        stem = round_filters(32, EFFNET[model_name][0][0])
        self.conv(p + "_conv_stem", stem, 3, 3)
        self.bn(p + "_bn0", stem)
        for n, b in enumerate(effnet_blocks(model_name)):
            q, mid, se = f"{p}_blocks.{n}.", b["inp"] * b["e"], max(1, int(b["inp"] * 0.25))
            if b["e"] != 1:
                self.conv(q + "_expand_conv", mid, b["inp"])
                self.bn(q + "_bn0", mid)
            self.state[q + "_depthwise_conv.weight"] = (
                torch.randn(mid, 1, b["k"], b["k"], generator=self.gen).double() / b["k"]
            )
            self.bn(q + "_bn1", mid)
            self.conv(q + "_se_reduce", se, mid, bias=True)
            self.conv(q + "_se_expand", mid, se, bias=True)
            self.conv(q + "_project_conv", b["out"], mid)
            self.bn(q + "_bn2", b["out"])
        self.state[p + "_conv_head.weight"] = torch.zeros(1280, b["out"], 1, 1)  # unused by GP²
        self.bn(p + "_bn1", 1280)

    def mn_encoder(self, p: str = "branches.0.layers.") -> None:
        """torchvision MobileNetV2 features 0..17 regrouped in levels 1..5 (``layers.0`` empty)."""
        level_of = [sum(f >= start for start in MN_LEVEL_STARTS) for f in range(18)]

        def key(feature: int) -> str:
            level = level_of[feature]
            return f"{p}{level}.{feature - MN_LEVEL_STARTS[level - 1]}."

        self.conv(key(0) + "0", 32, 3, 3)
        self.bn(key(0) + "1", 32)
        for f, b in enumerate(mn_blocks(), start=1):
            q, mid = key(f) + "conv.", b["inp"] * b["e"]
            dw = torch.randn(mid, 1, 3, 3, generator=self.gen).double() / 3
            if b["e"] == 1:
                self.state[q + "0.0.weight"] = dw
                self.bn(q + "0.1", mid)
                self.conv(q + "1", b["out"], mid)
                self.bn(q + "2", b["out"])
                continue
            self.conv(q + "0.0", mid, b["inp"])
            self.bn(q + "0.1", mid)
            self.state[q + "1.0.weight"] = dw
            self.bn(q + "1.1", mid)
            self.conv(q + "2", b["out"], mid)
            self.bn(q + "3", b["out"])

    def lite0_encoder(self, p: str = "branches.0.model.") -> None:
        self.conv(p + "conv_stem", 32, 3, 3)
        self.bn(p + "bn1", 32)
        for s, stage in enumerate(lite0_stages()):
            for j, b in enumerate(stage):
                q, mid = f"{p}blocks.{s}.{j}.", b["inp"] * b["e"]
                dw = torch.randn(mid, 1, b["k"], b["k"], generator=self.gen).double() / b["k"]
                if b["e"] == 1:
                    self.state[q + "conv_dw.weight"] = dw
                    self.bn(q + "bn1", mid)
                    self.conv(q + "conv_pw", b["out"], mid)
                    self.bn(q + "bn2", b["out"])
                    continue
                self.conv(q + "conv_pw", mid, b["inp"])
                self.bn(q + "bn1", mid)
                self.state[q + "conv_dw.weight"] = dw
                self.bn(q + "bn2", mid)
                self.conv(q + "conv_pwl", b["out"], mid)
                self.bn(q + "bn3", b["out"])
        self.state[p + "conv_head.weight"] = torch.zeros(1280, 320, 1, 1)  # unused by GP²
        self.bn(p + "bn2", 1280)
        self.state[p + "classifier.weight"] = torch.zeros(1000, 1280)
        self.state[p + "classifier.bias"] = torch.zeros(1000)

    def decoder(self, channels: list[int], p: str = "branches.1.") -> None:
        for k in range(5):
            c = channels[4 - k]
            q = f"{p}up_branch.{k}.0."
            self.conv(q + "adapt.0", c, c)
            self.bn(q + "adapt.1", c)
            for i in range(1, 5):
                self.conv(q + f"{i}_outvar_dimred.0", c, c)
                self.bn(q + f"{i}_outvar_dimred.1", c)
        for k in range(4):
            self.conv(f"{p}adapters.{k}.0", channels[3 - k], channels[4 - k], bias=True)
        self.conv(p + "final_decoder.0", 1, channels[0], bias=True)

    def with_decoder_backbone_copy(self) -> dict[str, torch.Tensor]:
        """The official decoder holds the encoder as ``backbone``: its keys appear twice."""
        out = dict(self.state)
        for key, value in self.state.items():
            if key.startswith("branches.0."):
                out["branches.1.backbone." + key.removeprefix("branches.0.")] = value
        return out


@functools.cache
def official_state(model_name: str) -> dict[str, torch.Tensor]:
    official = Official()
    if model_name in EFFNET:
        official.effnet_encoder(model_name)
    elif model_name == "mn_lrn":
        official.mn_encoder()
    else:
        official.lite0_encoder()
    official.decoder(list(build_model(model_name).backbone.channels))
    return official.with_decoder_backbone_copy()


# --- reference forward in the official layout -----------------------------------------------


def pad_same(x: torch.Tensor, k: int, s: int) -> torch.Tensor:
    """TF 'SAME' padding. efficientnet-pytorch 0.6.3 fixes it for 456 px, which gives the same
    pads as this dynamic rule whenever the input is a multiple of 32 (all stride-2 inputs even)."""
    pads = []
    for size in (x.shape[-1], x.shape[-2]):
        total = max((math.ceil(size / s) - 1) * s + k - size, 0)
        pads += [total // 2, total - total // 2]
    return F.pad(x, pads)


def bn(x, sd, key, eps=1e-3):
    return F.batch_norm(
        x, sd[key + ".running_mean"], sd[key + ".running_var"], sd[key + ".weight"],
        sd[key + ".bias"], False, 0.0, eps,
    )  # fmt: skip


def conv(x, sd, key, k=1, s=1, groups=1, same=True):
    x = pad_same(x, k, s) if same else x
    return F.conv2d(x, sd[key + ".weight"], sd.get(key + ".bias"), s, groups=groups)


def ref_effnet(x, sd, model_name, p="branches.0."):
    x = F.silu(bn(conv(x, sd, p + "_conv_stem", 3, 2), sd, p + "_bn0"))
    features = [x]
    for n, b in enumerate(effnet_blocks(model_name)):
        q, inp = f"{p}_blocks.{n}.", x
        if b["e"] != 1:
            x = F.silu(bn(conv(x, sd, q + "_expand_conv"), sd, q + "_bn0"))
        x = conv(x, sd, q + "_depthwise_conv", b["k"], b["s"], groups=x.shape[1])
        x = F.silu(bn(x, sd, q + "_bn1"))
        squeezed = F.silu(conv(F.adaptive_avg_pool2d(x, 1), sd, q + "_se_reduce"))
        x = x * torch.sigmoid(conv(squeezed, sd, q + "_se_expand"))
        x = bn(conv(x, sd, q + "_project_conv"), sd, q + "_bn2")
        if b["s"] == 1 and b["inp"] == b["out"]:
            x = x + inp
        if n in EFFNET[model_name][1]:
            features.append(x)
    return features


def ref_mn(x, sd, p="branches.0.layers."):
    """torchvision MobileNetV2: symmetric padding, BN eps 1e-5, ReLU6; a feature per level."""

    def cbr(x, key, k=1, s=1, groups=1, act=True):
        x = F.conv2d(x, sd[key + ".0.weight" if act else key + ".weight"], None, s, k // 2,
                     groups=groups)  # fmt: skip
        x = bn(x, sd, key + ".1" if act else key, eps=1e-5)
        return F.relu6(x) if act else x

    level_of = [sum(f >= start for start in MN_LEVEL_STARTS) for f in range(18)]

    def key(feature):
        level = level_of[feature]
        return f"{p}{level}.{feature - MN_LEVEL_STARTS[level - 1]}."

    x = F.relu6(bn(F.conv2d(x, sd[key(0) + "0.weight"], None, 2, 1), sd, key(0) + "1", 1e-5))
    features = []
    for f, b in enumerate(mn_blocks(), start=1):
        q, inp = key(f) + "conv.", x
        if b["e"] == 1:
            x = cbr(x, q + "0", 3, b["s"], groups=x.shape[1])
            x = bn(F.conv2d(x, sd[q + "1.weight"]), sd, q + "2", eps=1e-5)
        else:
            x = cbr(x, q + "0")
            x = cbr(x, q + "1", 3, b["s"], groups=x.shape[1])
            x = bn(F.conv2d(x, sd[q + "2.weight"]), sd, q + "3", eps=1e-5)
        if b["s"] == 1 and b["inp"] == b["out"]:
            x = x + inp
        if f + 1 in MN_LEVEL_STARTS or f == 17:
            features.append(x)
    return features


def ref_lite0(x, sd, p="branches.0.model."):
    x = F.relu6(bn(conv(x, sd, p + "conv_stem", 3, 2), sd, p + "bn1"))
    features = []
    for s, stage in enumerate(lite0_stages()):
        for j, b in enumerate(stage):
            q, inp = f"{p}blocks.{s}.{j}.", x
            if b["e"] == 1:
                x = conv(x, sd, q + "conv_dw", b["k"], b["s"], groups=x.shape[1])
                x = bn(conv(F.relu6(bn(x, sd, q + "bn1")), sd, q + "conv_pw"), sd, q + "bn2")
            else:
                x = F.relu6(bn(conv(x, sd, q + "conv_pw"), sd, q + "bn1"))
                x = conv(x, sd, q + "conv_dw", b["k"], b["s"], groups=x.shape[1])
                x = bn(conv(F.relu6(bn(x, sd, q + "bn2")), sd, q + "conv_pwl"), sd, q + "bn3")
            if b["s"] == 1 and b["inp"] == b["out"]:
                x = x + inp
        if s in LITE0_TAP_STAGES:
            features.append(x)
    return features


def ref_decoder(features, sd, p="branches.1."):
    def crp(x, q):
        x = bn(conv(x, sd, q + "adapt.0", same=False), sd, q + "adapt.1", eps=1e-5)
        top = x
        for i in range(1, 5):
            top = F.max_pool2d(top, 5, 1, 2)
            top = conv(top, sd, q + f"{i}_outvar_dimred.0", same=False)
            top = bn(top, sd, q + f"{i}_outvar_dimred.1", eps=1e-5)
            x = top + x
        return x / 5

    def up(x):
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)

    reversed_features = features[::-1]
    result = crp(reversed_features[0], f"{p}up_branch.0.0.")
    for k in range(1, 5):
        fused = up(conv(result, sd, f"{p}adapters.{k - 1}.0", same=False)) + reversed_features[k]
        result = crp(fused, f"{p}up_branch.{k}.0.")
    return up(conv(result, sd, p + "final_decoder.0", same=False))


def ref_official(image, sd, model_name):
    mean = torch.tensor([0.485, 0.456, 0.406], dtype=image.dtype).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225], dtype=image.dtype).view(1, 3, 1, 1)
    x = (image - mean) / std
    if model_name in EFFNET:
        features = ref_effnet(x, sd, model_name)
    elif model_name == "mn_lrn":
        features = ref_mn(x, sd)
    else:
        features = ref_lite0(x, sd)
    return ref_decoder(features, sd)


# --- tests ------------------------------------------------------------------------------------


@pytest.mark.parametrize("model_name", ALL_MODELS)
def test_converted_model_predicts_minus_official_log_disparity(model_name):
    official = official_state(model_name)
    model = build_model(model_name).double().eval()  # float64 before loading: no float32 trip
    model.load_state_dict(convert_official_gp2(official, model))
    # 64x96: every level > 1 px, so a shifted padding or a wrong tap shows.
    image = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(3)).double()
    with torch.no_grad():
        log_disparity = ref_official(image, official, model_name)
        log_depth = model(image)
    scale = log_disparity.abs().max().item()
    assert log_disparity.std() > 1e-3 * scale, "a degenerate reference proves nothing"
    # float64 throughout; the only float32 values are the ImageNet mean/std buffers.
    torch.testing.assert_close(log_depth, -log_disparity, rtol=1e-6, atol=1e-6 * scale)


# The official README's parameter counts (M), to its precision.
README_PARAMS_M = {"mn_lrn": 2.4, "lite0_lrn": 3.6, "b0_lrn": 4.2, "b1_lrn": 6.7, "b2_lrn": 8,
                   "b3_lrn": 11, "b4_lrn": 18, "b5_lrn": 29}  # fmt: skip


@pytest.mark.parametrize("model_name", ALL_MODELS)
def test_parameter_count_is_the_official_readme_s(model_name):
    millions = sum(p.numel() for p in build_model(model_name).parameters()) / 1e6
    official = README_PARAMS_M[model_name]
    assert round(millions, 0 if float(official).is_integer() else 1) == official


@pytest.mark.parametrize("model_name", ALL_MODELS)
def test_converter_takes_every_official_model(model_name, tmp_path):
    src, dst = tmp_path / f"{model_name}4.pth", tmp_path / f"{model_name}.pt"
    torch.save({k: v.float() if v.is_floating_point() else v
                for k, v in official_state(model_name).items()}, src)  # fmt: skip
    assert convert_checkpoint(src, dst, "gp2", model_name) == dst
    assert load_model(dst).config["name"] == model_name


def test_every_official_tensor_is_used_once():
    official = official_state("lite0_lrn")
    converted = convert_official_gp2(official, build_model("lite0_lrn"))
    ours = build_model("lite0_lrn").state_dict()
    assert set(converted) == set(ours)
    head = official["branches.1.final_decoder.0.weight"]
    assert torch.equal(converted["decoder.head.weight"], -head)
    crp5 = official["branches.1.up_branch.0.0.3_outvar_dimred.1.running_var"]
    assert torch.equal(converted["decoder.crp.4.stages.2.1.running_var"], crp5)


def test_unmapped_and_missing_keys_are_named():
    official, model = official_state("lite0_lrn"), build_model("lite0_lrn")
    extra = dict(official, **{"branches.1.mystery.weight": torch.zeros(1)})
    with pytest.raises(ValueError, match=r"1 unmapped: branches\.1\.mystery\.weight"):
        convert_official_gp2(extra, model)
    missing = dict(official)
    del missing["branches.1.adapters.2.0.bias"]
    with pytest.raises(ValueError, match=r"1 missing: decoder\.fuse\.1\.bias"):
        convert_official_gp2(missing, model)


def test_wrong_model_fails_loudly():
    with pytest.raises(
        ValueError, match=r"does not fit .lite0_lrn.: 852 unmapped: branches\.0\._conv_stem"
    ):
        convert_official_gp2(official_state("b5_lrn"), build_model("lite0_lrn"))
    with pytest.raises(ValueError, match="no official"):
        convert_official_gp2({}, build_model("tiny_lrn"))


def test_leres_hook_delegates_to_the_leres_module(monkeypatch):
    import types

    from gp2.models.convert import CONVERTERS

    monkeypatch.setitem(sys.modules, "gp2.models.leres", None)  # module absent: import fails
    with pytest.raises(NotImplementedError, match="leres_resnext101"):
        CONVERTERS.get("leres")({}, build_model("tiny_lrn"))
    fake = types.ModuleType("gp2.models.leres")
    fake.convert_official_leres = lambda state, model: {"seen": state["x"]}
    monkeypatch.setitem(sys.modules, "gp2.models.leres", fake)
    assert CONVERTERS.get("leres")({"x": 1}, build_model("tiny_lrn")) == {"seen": 1}


def test_script_writes_a_checkpoint_load_model_opens(tmp_path):
    official = {
        k: v.float() if v.is_floating_point() else v for k, v in official_state("lite0_lrn").items()
    }
    src, dst = tmp_path / "lite0_lrn4.pth", tmp_path / "lite0_lrn_gp2.pt"
    torch.save(official, src)
    command = [sys.executable, str(REPO / "scripts" / "convert_official.py"), str(src), str(dst)]
    done = subprocess.run([*command, "--from", "gp2", "--model", "lite0_lrn"], capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    model = load_model(dst)
    image = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        expected = -ref_official(
            image.double(),
            {k: v.double() for k, v in official.items() if v.is_floating_point()},
            "lite0_lrn",
        )
        torch.testing.assert_close(model(image).double(), expected, rtol=1e-4, atol=1e-4)
    assert torch.load(dst, weights_only=True)["converted_from"] == str(src)


def test_missing_official_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="b5_lrn4.pth"):
        convert_checkpoint(tmp_path / "b5_lrn4.pth", tmp_path / "out.pt", "gp2", "b5_lrn")
