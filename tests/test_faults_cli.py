"""User errors of the command lines: one line, an exit code per class, --debug for the trace."""

from __future__ import annotations

import importlib.util
import re

import pytest
import torch
import yaml

from gp2.cli import EXIT_CODES, run
from gp2.errors import ConfigError
from tests.test_trainer import REPO, tiny_tree

CONFIG_ERROR = next(code for cls, code, _ in EXIT_CODES if cls is ConfigError)


def _script(name: str):
    spec = importlib.util.spec_from_file_location(
        f"_faults_{name}", REPO / "scripts" / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


train_script, eval_script, manifest_script = (
    _script(n) for n in ("train", "eval", "make_manifest")
)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0]
    return err[0]


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(tiny_tree(tmp_path / "run", 1)))
    return path


CASES = [
    (["optim.name=radamw"], "optim.name"),
    (["optim.lr=-1"], "optim.lr must be finite and > 0"),
    (["optim.lr=.nan"], "optim.lr must be finite and > 0"),
    (["data.num_workers=-1"], "data.num_workers must be >= 0"),
    (["data.train.0.options.nmu=3"], "takes no option 'nmu'. Did you mean 'num'"),
    (["data.train.0.name=synthetik"], "data.train.0.name: .*synthetic"),
    (["train.resume=/nonexistent/last.pt"], "train.resume=/nonexistent/last.pt: no such"),
]
if not torch.cuda.is_available():
    CASES.append((["train.device=cuda"], "no CUDA device"))


@pytest.mark.parametrize(("overrides", "message"), CASES)
def test_train_config_mistakes_are_one_line_with_the_config_exit_code(
    config, capsys, overrides, message
):
    assert run(train_script.main, ["--config", str(config), *overrides]) == CONFIG_ERROR
    line = _one_error_line(capsys)
    assert re.search(message, line), line


def test_a_missing_base_names_the_file_that_refers_to_it(tmp_path, capsys):
    child = tmp_path / "child.yaml"
    child.write_text("_base_: [missing.yaml]\n")
    assert run(train_script.main, ["--config", str(child)]) == CONFIG_ERROR
    assert f"{child}: _base_ 'missing.yaml' not found" in _one_error_line(capsys)


def test_debug_shows_the_traceback(config):
    with pytest.raises(ConfigError, match="optim.lr"):
        run(train_script.main, ["--config", str(config), "optim.lr=-1", "--debug"])


def test_eval_and_make_manifest_errors_are_one_line_with_distinct_codes(tmp_path, capsys):
    argv = ["--datasets", "nyuu", "--predictions", str(tmp_path), "--space", "depth"]
    unknown = run(eval_script.main, [*argv, "--out", str(tmp_path / "o")])
    assert "unknown protocol 'nyuu'. Did you mean 'nyu'" in _one_error_line(capsys)
    missing = run(manifest_script.main, ["redweb", "--root", str(tmp_path / "none")])
    assert "is not a folder" in _one_error_line(capsys)
    assert len({unknown, missing, CONFIG_ERROR}) == 3 and 0 not in {unknown, missing}
