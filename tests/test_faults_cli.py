"""User errors of the command lines: one line, an exit code per class, --debug for the trace."""

from __future__ import annotations

import re

import pytest
import torch
import yaml

from gp2.cli import EXIT_CODES
from gp2.errors import ConfigError
from tests.test_trainer import tiny_tree

CONFIG_ERROR = next(code for cls, code, _ in EXIT_CODES if cls is ConfigError)


def _one_error_line(result) -> str:
    err = result.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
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
    config, commands, overrides, message
):
    result = commands.run(["scripts/train.py", "--config", str(config), *overrides], config.parent)
    assert result.returncode == CONFIG_ERROR, result.describe()
    line = _one_error_line(result)
    assert re.search(message, line), line


def test_a_missing_base_names_the_file_that_refers_to_it(tmp_path, commands):
    child = tmp_path / "child.yaml"
    child.write_text("_base_: [missing.yaml]\n")
    result = commands.run(["scripts/train.py", "--config", str(child)], tmp_path)
    assert result.returncode == CONFIG_ERROR
    assert f"{child}: _base_ 'missing.yaml' not found" in _one_error_line(result)


def test_debug_shows_the_traceback(config, commands):
    argv = ["scripts/train.py", "--config", str(config), "optim.lr=-1", "--debug"]
    result = commands.run(argv, config.parent)
    assert result.returncode == 1 and "Traceback (most recent call last)" in result.stderr
    assert "gp2.errors.ConfigError: optim.lr" in result.stderr


def test_eval_and_make_manifest_errors_are_one_line_with_distinct_codes(tmp_path, commands):
    argv = ["scripts/eval.py", "--datasets", "nyuu", "--predictions", str(tmp_path)]
    unknown = commands.run([*argv, "--space", "depth", "--out", str(tmp_path / "o")], tmp_path)
    assert "unknown protocol 'nyuu'. Did you mean 'nyu'" in _one_error_line(unknown)
    argv = ["scripts/make_manifest.py", "redweb", "--root", str(tmp_path / "none")]
    missing = commands.run(argv, tmp_path)
    assert "is not a folder" in _one_error_line(missing)
    codes = {unknown.returncode, missing.returncode}
    assert len(codes | {CONFIG_ERROR}) == 3 and 0 not in codes
