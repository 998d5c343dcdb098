"""Config system: inheritance, overrides, strict keys and types, root resolution, every config."""

from pathlib import Path

import pytest
import yaml

from gp2.config import (
    CONFIG_DIR,
    DatasetSpec,
    find_config,
    from_dict,
    load_config,
    resolve_root,
    save_config,
    to_dict,
    with_overrides,
)
from gp2.engine.optim import check_optim_names
from gp2.engine.tasks import build_task
from gp2.errors import ConfigError
from gp2.experiments.demo import load_experiment

ALL_CONFIGS = sorted(CONFIG_DIR.glob("*.yaml"))


def write(path: Path, tree: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(tree))
    return path


@pytest.fixture
def tree_dir(tmp_path):
    write(
        tmp_path / "base" / "a.yaml",
        {
            "data": {"train": [{"name": "synthetic"}], "roots": {"synthetic": None}},
            "model": {"name": "tiny_lrn"},
            "train": {"max_steps": 10, "run_dir": "runs/a", "batch_size": 4},
            "optim": {"lr": 0.5},
        },
    )
    write(tmp_path / "base" / "b.yaml", {"train": {"batch_size": 8, "seed": 3}})
    write(
        tmp_path / "child.yaml",
        {"_base_": ["base/a.yaml", "base/b.yaml"], "train": {"max_steps": 20}},
    )
    return tmp_path


def test_bases_merge_in_order_and_file_wins(tree_dir):
    cfg = load_config(tree_dir / "child.yaml")
    assert cfg.train.max_steps == 20  # the file itself
    assert cfg.train.batch_size == 8  # later base over earlier base
    assert cfg.train.seed == 3
    assert cfg.train.run_dir == "runs/a"  # mappings merge key by key
    assert cfg.optim.lr == 0.5
    assert cfg.loss.name == "gp2"  # schema default


def test_overrides_are_typed_by_the_schema(tree_dir):
    cfg = load_config(
        tree_dir / "child.yaml",
        ["train.max_steps=200", "optim.lr=1e-4", "data.roots.megadepth=/d/md", "data.hflip=0"],
    )
    assert cfg.train.max_steps == 200 and isinstance(cfg.train.max_steps, int)
    assert cfg.optim.lr == pytest.approx(1e-4) and isinstance(cfg.optim.lr, float)
    assert cfg.data.roots == {"synthetic": None, "megadepth": "/d/md"}
    assert cfg.data.hflip == 0.0 and isinstance(cfg.data.hflip, float)
    listed = load_config(tree_dir / "child.yaml", ["data.train.0.weight=2.5"])
    assert listed.data.train[0].weight == 2.5


@pytest.mark.parametrize(
    ("override", "closest"),
    [("train.max_step=3", "train.max_steps"), ("optim.schedular=cosine", "optim.scheduler")],
)
def test_misspelt_override_names_key_and_closest(tree_dir, override, closest):
    with pytest.raises(ConfigError) as err:
        load_config(tree_dir / "child.yaml", [override])
    message = str(err.value)
    assert override.split("=")[0] in message and closest in message
    assert "command line" in message and "\n" not in message


def test_unknown_key_in_file_names_that_file(tree_dir):
    write(tree_dir / "base" / "a.yaml", {**yaml.safe_load((tree_dir / "base/a.yaml").read_text())})
    bad = yaml.safe_load((tree_dir / "base" / "b.yaml").read_text())
    bad["train"]["bacth_size"] = 2
    write(tree_dir / "base" / "b.yaml", bad)
    with pytest.raises(ConfigError) as err:
        load_config(tree_dir / "child.yaml")
    message = str(err.value)
    assert "train.bacth_size" in message and "train.batch_size" in message
    assert str((tree_dir / "base" / "b.yaml").resolve()) in message


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("train.max_steps=abc", "int"),
        ("train.max_steps=2.5", "int"),
        ("data.hflip=yes", "float"),
        ("data.crop_size=[64]", "tuple[int, int]"),
        ("train.precision=bf61", "bf16"),
    ],
)
def test_wrong_type_names_key_and_expected_type(tree_dir, override, expected):
    with pytest.raises(ConfigError) as err:
        load_config(tree_dir / "child.yaml", [override])
    assert override.split("=")[0] in str(err.value) and expected in str(err.value)


def test_cross_field_checks(tree_dir):
    for override in ("data.crop_size=[100,128]", "data.train.0.weight=0", "train.batch_size=0"):
        with pytest.raises(ConfigError):
            load_config(tree_dir / "child.yaml", [override])


@pytest.mark.parametrize(
    ("override", "named", "closest"),
    [
        ("optim.name=lookahead_radm", "optim.name", "lookahead_radam"),
        ("optim.scheduler=cosin", "optim.scheduler", "cosine"),
    ],
)
def test_optimizer_and_schedule_names_are_checked_against_their_registries(
    tree_dir, override, named, closest
):
    cfg = load_config(tree_dir / "child.yaml", [override])  # the schema holds any name
    with pytest.raises(ConfigError) as err:
        check_optim_names(cfg.optim)
    message = str(err.value)
    assert named in message and f"Did you mean {closest!r}" in message and "\n" not in message


def test_best_metric_names_an_alignment_and_a_metric(tree_dir):
    cfg = load_config(tree_dir / "child.yaml", ["eval.best_metric=scale_shift/rel"])
    assert build_task(cfg).cfg.eval.best_metric == "scale_shift/rel"
    for old in ("uts.delta1_err", "utss/delta1_err", "scale/", "scale"):
        cfg = load_config(tree_dir / "child.yaml", [f"eval.best_metric={old}"])
        with pytest.raises(ConfigError, match="scale/<metric>"):
            build_task(cfg)


def test_the_demo_section_is_the_demo_s_and_the_core_schema_refuses_it(tree_dir):
    child = tree_dir / "child.yaml"
    cfg, demo = load_experiment(child, ["demo.compare=[utss_only, uts_only]"])
    assert demo.compare == ("utss_only", "uts_only") and cfg.loss.name == "gp2"
    assert load_experiment(child) == (load_config(child), None)  # no section, no demo
    with pytest.raises(ConfigError, match="unknown config key 'demo'"):
        load_config(child, ["demo.compare=[utss_only]"])
    with pytest.raises(ConfigError, match="'demo.comapre'.*Did you mean 'demo.compare'"):
        load_experiment(child, ["demo.comapre=[utss_only]"])
    with pytest.raises(ConfigError, match="demo.compare"):
        load_experiment(child, ["demo.compare=3"])


def test_missing_required_key(tree_dir):
    with pytest.raises(ConfigError, match="model"):
        from_dict({"data": {"train": [{"name": "x"}]}, "train": {"max_steps": 1, "run_dir": "r"}})


def test_resolved_config_round_trips(tree_dir, tmp_path):
    cfg = load_config(tree_dir / "child.yaml", ["optim.milestones=[5,7]"])
    save_config(cfg, tmp_path / "run" / "config.yaml")
    again = load_config(tmp_path / "run" / "config.yaml")
    assert again == cfg and to_dict(again) == to_dict(cfg)
    assert with_overrides(cfg, ["train.seed=9"]).train.seed == 9 and cfg.train.seed == 3


def test_find_config_by_name():
    assert find_config("demo_synthetic") == CONFIG_DIR / "demo_synthetic.yaml"
    assert find_config("demo_synthetic.yaml") == CONFIG_DIR / "demo_synthetic.yaml"
    with pytest.raises(ConfigError, match="demo_synthetic"):
        find_config("demo_synthetc")


def test_roots_from_config_or_environment(tree_dir, tmp_path, monkeypatch):
    cfg = load_config(tree_dir / "child.yaml")
    assert resolve_root(cfg.data, "synthetic") is None
    monkeypatch.delenv("GP2_DATA_ROOT", raising=False)
    with pytest.raises(ConfigError) as err:
        resolve_root(cfg.data, "megadepth")
    assert "megadepth" in str(err.value) and "make_manifest.py megadepth" in str(err.value)
    (tmp_path / "data" / "megadepth").mkdir(parents=True)
    monkeypatch.setenv("GP2_DATA_ROOT", str(tmp_path / "data"))
    assert resolve_root(cfg.data, "megadepth") == str(tmp_path / "data" / "megadepth")
    with pytest.raises(ConfigError, match="redweb.*is not a folder"):
        resolve_root(cfg.data, "redweb")


def test_a_missing_eval_root_names_the_entry_its_split_and_how_to_validate_without_it(
    tree_dir, monkeypatch
):
    monkeypatch.delenv("GP2_DATA_ROOT", raising=False)
    cfg = load_config(tree_dir / "child.yaml", ["eval.sets=[{name: nyu, split: test}]"])
    with pytest.raises(ConfigError) as err:
        resolve_root(cfg.data, cfg.eval.sets[0], "eval.sets.0")
    message = str(err.value)
    assert message.startswith("eval.sets.0 (nyu) has no root")
    assert "make_manifest.py nyu --root DIR --split test" in message
    assert message.endswith("eval.sets=[]") and "--split train" not in message
    with pytest.raises(ConfigError, match="validation: eval.sets=") as err:
        resolve_root(
            cfg.data, DatasetSpec(name="nyu", split="test", root="/no/such"), "eval.sets.0"
        )
    assert "root /no/such is not a folder" in str(err.value)


@pytest.mark.parametrize("path", ALL_CONFIGS, ids=lambda p: p.stem)
def test_every_shipped_config_loads(path):
    cfg, _ = load_experiment(path)
    assert cfg.train.max_steps > 0 and cfg.train.run_dir
    assert cfg.train.batch_size > 0


def test_paper_recipes():
    lrn = load_config("mix_midas_b5")
    assert (lrn.optim.name, lrn.optim.lr, lrn.train.batch_size) == ("lookahead_radam", 1e-3, 24)
    assert lrn.data.crop_size == (384, 384) and lrn.train.max_steps == 400_000
    assert [d.name for d in lrn.data.train] == [
        "diml_indoor",
        "redweb",
        "megadepth",
        "stereo_movies",
    ]
    leres = load_config("leres_recipe")
    assert (leres.optim.name, leres.optim.lr, leres.train.batch_size) == ("sgd", 0.02, 40)
    assert leres.optim.decay == 0.1 and leres.data.crop_size == (448, 448)
    assert leres.data.hflip == 0.5 and leres.loss.name == "leres"
    assert [d.name for d in load_config("uts_only_lite0").data.train] == [
        "diml_indoor",
        "megadepth",
    ]
    assert len(load_config("mix_leres_b5").data.train) == 5


@pytest.mark.parametrize("path", ALL_CONFIGS, ids=lambda p: p.stem)
def test_every_shipped_config_names_registered_pieces(path):
    import gp2.losses  # noqa: F401  (registers the losses)
    import gp2.models  # noqa: F401  (registers the models)
    from gp2.data import dataset_names
    from gp2.evaluation import PROTOCOLS
    from gp2.registry import LOSSES, MODELS

    cfg, demo = load_experiment(path)
    if cfg.task.name == "depth":
        assert cfg.model.name in MODELS and cfg.loss.name in LOSSES
    else:  # another task builds its own model and loss, and checks their names itself
        from gp2.engine.tasks import build_task

        build_task(cfg)
    assert demo is None or all(loss in LOSSES for loss in demo.compare)
    for spec in cfg.data.train + cfg.eval.sets:
        assert spec.name in dataset_names(), spec.name
    for spec in cfg.eval.sets:
        assert spec.protocol in PROTOCOLS, spec.protocol


def test_no_shipped_config_validates_on_a_sealed_test_split():
    """In-training validation develops on val: no config's synthetic eval set is a sealed split
    of docs/results/sealed_splits.json (split test, or any of their base seeds)."""
    import json

    from gp2.experiments.demo import load_experiment

    sealed = json.loads((CONFIG_DIR.parent / "docs/results/sealed_splits.json").read_text())
    seeds = {spec["seed"] for spec in sealed["splits"].values()}
    for path in sorted(CONFIG_DIR.glob("*.yaml")):
        cfg, _ = load_experiment(path.stem)
        for spec in cfg.eval.sets:
            if spec.name == "synthetic":
                assert spec.split == "val", f"{path.name}: eval set {spec.name} split {spec.split}"
                assert spec.options.get("seed") not in seeds, f"{path.name}: a sealed seed"
