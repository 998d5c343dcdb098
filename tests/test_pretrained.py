"""Encoder weights (docs/design.md §5): the ``pretrained`` vocabulary, timm's loader on a local
file, the hub cache offline, the fail-fast without network, and the paper recipes' starts.

Nothing here downloads: hub weights come from a hub cache the test writes, and the offline
failures are checked with an empty cache.
"""

from __future__ import annotations

import hashlib
import os
import socket
import subprocess
import sys
from pathlib import Path

import huggingface_hub
import pytest
import safetensors.torch
import timm
import torch

from gp2.config import from_dict, load_config
from gp2.errors import ConfigError
from gp2.models import build_model
from gp2.models.pretrained import CHOICES, IMAGENET_WEIGHTS, imagenet_weights
from gp2.models.zoo import OFFICIAL_ENCODERS
from tests.fixtures.weights import put_in_hub_cache

ROOT = Path(__file__).resolve().parents[1]
PAPER_RECIPES = [
    "mix_midas_lite0", "mix_midas_b5", "mix_midas_leres", "mix_leres_b5", "mix_leres_leres",
    "uts_only_lite0", "uts_only_b5", "uts_only_leres", "leres_recipe", "ablation_nyu_uts_ratio",
]  # fmt: skip
FROM_SCRATCH = ["demo_synthetic", "ablation_synthetic_uts_ratio"]
# The weights each recipe's official counterpart started from, as timm names them.
OFFICIAL_START = {
    "lite0_lrn": "tf_efficientnet_lite0.in1k",  # geffnet's tf_efficientnet_lite0-0aa007d2.pth
    "b5_lrn": "tf_efficientnet_b5.aa_in1k",  # efficientnet-pytorch: TF AutoAugment weights
    "leres_resnext101": "resnext101_32x8d.tv_in1k",  # torchvision resnext101_32x8d-8ba56ff5
}
LEVELS = {name: spec.timm_name for name, spec in OFFICIAL_ENCODERS.items()}
LEVELS["leres_resnext101"] = "resnext101_32x8d"
LITE0_TAG = "tf_efficientnet_lite0.in1k"


@pytest.fixture
def no_network(monkeypatch):
    """Any attempt to open a socket (hub download, url fetch) fails the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


@pytest.fixture
def hub_cache(tmp_path, monkeypatch):
    """An empty Hugging Face hub cache, offline (HF_HUB_OFFLINE) and never reached."""
    cache = tmp_path / "hub"
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    return cache


def lite0_weights(seed: int = 1) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    return timm.create_model("tf_efficientnet_lite0").state_dict()


def assert_backbone_holds(model: torch.nn.Module, state: dict[str, torch.Tensor]) -> None:
    for key, value in model.backbone.state_dict().items():
        assert torch.equal(value, state[key]), key


# --- the recipes ---------------------------------------------------------------------------------


@pytest.mark.parametrize("recipe", PAPER_RECIPES)
def test_paper_recipes_start_from_the_official_imagenet_weights(recipe):
    model = load_config(recipe).model
    assert model.pretrained == "imagenet"
    assert imagenet_weights(LEVELS[model.name]) == OFFICIAL_START[model.name]


@pytest.mark.parametrize("recipe", FROM_SCRATCH)
def test_demo_and_synthetic_configs_train_from_scratch_on_purpose(recipe):
    from gp2.experiments.demo import load_experiment

    assert load_experiment(recipe)[0].model.pretrained == "none"


def test_every_official_encoder_has_imagenet_weights_timm_knows():
    for timm_name in {spec.timm_name for spec in OFFICIAL_ENCODERS.values()} | {"resnext101_32x8d"}:
        assert IMAGENET_WEIGHTS[timm_name] in timm.list_pretrained(timm_name), timm_name


# --- the vocabulary ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "value, match",
    [
        ("imagnet", r"model\.pretrained=imagnet is not one of: none, imagenet, timm:.*imagenet'\?"),
        ("None", "is not one of"),
        ("timm:tf_efficientnet_lite0", r"timm:<name>\.<tag>"),
        ("timm:resnet50.a1_in1k", "weights of 'resnet50', but this encoder is"),
        ("timm:tf_efficientnet_lite0.in1kk", r"Did you mean timm:tf_efficientnet_lite0\.in1k\?"),
    ],
)
def test_an_unknown_pretrained_value_is_one_config_error_naming_the_key(value, match, no_network):
    with pytest.raises(ConfigError, match=match) as err:
        build_model("lite0_lrn", pretrained=value)
    assert "\n" not in str(err.value) and str(err.value).startswith("model.pretrained")


def test_the_choices_and_none_spellings():
    assert CHOICES.startswith("none, imagenet, timm:<name>.<tag>, or a weights file path")
    for off in (None, "none"):
        assert build_model("tiny_lrn", pretrained=off).pretrained_info is None


def test_a_missing_file_names_it_and_a_preset_without_encoder_refuses_weights(tmp_path, no_network):
    missing = tmp_path / "lite0.pth"
    with pytest.raises(FileNotFoundError, match=r"model\.pretrained: weights file .*lite0\.pth"):
        build_model("lite0_lrn", pretrained=str(missing))
    for value in (str(missing), "imagenet", f"timm:{LITE0_TAG}"):
        with pytest.raises(ConfigError, match="tiny_lrn has no pretrained encoder.*=none"):
            build_model("tiny_lrn", pretrained=value)


def test_imagenet_needs_imagenet_weights():
    assert imagenet_weights("resnet18") == "resnet18.a1_in1k"  # timm's default, an in1k tag
    with pytest.raises(ConfigError, match="no ImageNet-1k weights.*lvd142m"):
        imagenet_weights("vit_small_patch14_dinov2")


# --- loading -------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".pth", ".safetensors"])
def test_a_local_file_loads_through_timm_and_is_recorded(tmp_path, suffix, no_network, capsys):
    state = lite0_weights()
    path = tmp_path / f"lite0{suffix}"
    if suffix == ".pth":
        torch.save(state, path)
    else:
        safetensors.torch.save_file(state, str(path))
    model = build_model("lite0_lrn", pretrained=str(path))
    assert model.config == {"name": "lite0_lrn"}, "the weights are not part of the config"
    assert_backbone_holds(model, state)
    sha256 = hashlib.sha256(path.read_bytes()).hexdigest()
    assert model.pretrained_info == {"source": str(path.resolve()), "sha256": sha256}
    printed = capsys.readouterr().out.splitlines()
    assert [line for line in printed if sha256 in line] == [
        f"tf_efficientnet_lite0: initial weights {path.resolve()} (sha256 {sha256})"
    ]


def test_a_file_of_another_network_is_one_line(tmp_path, no_network):
    path = tmp_path / "tiny.pth"
    torch.save(build_model("tiny_lrn").state_dict(), path)
    with pytest.raises(ValueError, match=r"does not fit timm 'tf_efficientnet_lite0'") as err:
        build_model("lite0_lrn", pretrained=str(path))
    assert "\n" not in str(err.value) and len(str(err.value)) < 600


def test_imagenet_weights_come_from_the_hub_cache_offline(hub_cache, no_network):
    state = lite0_weights(seed=2)
    cached = put_in_hub_cache(hub_cache, LITE0_TAG, state)
    for value in ("imagenet", f"timm:{LITE0_TAG}"):
        model = build_model("lite0_lrn", pretrained=value)
        assert_backbone_holds(model, state)
        sha256 = hashlib.sha256(cached.read_bytes()).hexdigest()
        assert model.pretrained_info == {"source": f"timm:{LITE0_TAG}", "sha256": sha256}


def test_offline_with_an_empty_cache_says_how_to_go_on(hub_cache, no_network):
    with pytest.raises(ConfigError) as err:
        build_model("lite0_lrn", pretrained="imagenet")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"model.pretrained=imagenet: timm weights {LITE0_TAG} are not in")
    assert "HF_HUB_OFFLINE" in message and str(hub_cache) in message
    assert "model.pretrained=/path/to/" in message and "model.pretrained=none" in message


def _run(argv: list[str], tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    """Run as a user types it, with an empty hub cache; a hang fails at the timeout."""
    environ = {**os.environ, "HF_HOME": str(tmp_path / "hf"), **env}
    environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), environ.get("PYTHONPATH")]))
    return subprocess.run(
        [sys.executable, *argv], cwd=tmp_path, env=environ, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip


def test_an_unreachable_hub_fails_at_once_without_the_clients_retries(tmp_path):
    # Port 9 on the loopback refuses at once; the hub client alone would retry for ~45 s.
    code = "from gp2.models import build_model; build_model('lite0_lrn', pretrained='imagenet')"
    done = _run(["-c", code], tmp_path, HF_ENDPOINT="http://127.0.0.1:9", HF_HUB_OFFLINE="0")
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert "ConfigError: model.pretrained=imagenet: timm weights" in last
    assert "cannot be fetched (ConnectError" in last and "Retrying" not in done.stderr


def test_train_offline_stops_before_any_data_with_one_line(tmp_path):
    cfg = load_config("uts_only_lite0")
    for spec in cfg.data.train + cfg.eval.sets:
        (tmp_path / "data" / spec.name).mkdir(parents=True, exist_ok=True)  # empty: never read
    argv = [str(ROOT / "scripts" / "train.py"), "--config", "uts_only_lite0",
            f"train.run_dir={tmp_path / 'run'}"]  # fmt: skip
    done = _run(argv, tmp_path, HF_HUB_OFFLINE="1", GP2_DATA_ROOT=str(tmp_path / "data"))
    assert done.returncode == 3, done.stderr  # ConfigError
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"error: model.pretrained=imagenet: timm weights {LITE0_TAG} are not")
    assert "model.pretrained=none" in line and "manifest" not in line


def test_the_trainer_writes_the_weights_into_config_yaml(tmp_path, no_network):
    from gp2.engine.trainer import Trainer

    path = tmp_path / "lite0.safetensors"
    safetensors.torch.save_file(lite0_weights(), str(path))
    tree = {
        "data": {
            "train": [{"name": "synthetic", "options": {"num": 4, "size": [32, 32]}}],
            "roots": {"synthetic": None},
            "crop_size": [32, 32],
            "num_workers": 0,
        },
        "model": {"name": "lite0_lrn", "pretrained": str(path)},
        "train": {"max_steps": 1, "run_dir": str(tmp_path / "run"), "batch_size": 2,
                  "device": "cpu", "image_every": 0, "save_every": 0, "progress": False},
    }  # fmt: skip
    trainer = Trainer(from_dict(tree))
    sha256 = hashlib.sha256(path.read_bytes()).hexdigest()
    assert trainer.model.pretrained_info == {"source": str(path), "sha256": sha256}
    trainer.fit()
    saved = tmp_path / "run" / "config.yaml"
    assert f"# initial weights: source {path}, sha256 {sha256}\n" in saved.read_text()
    assert load_config(saved).model.pretrained == str(path)
