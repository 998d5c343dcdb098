"""Error messages never format unbounded user data: a YAML alias bomb anywhere in a config is
refused with a short message (``gp2.errors.capped``), and an error line is bounded."""

from __future__ import annotations

import pytest
import yaml

from gp2.cli import one_line
from gp2.config import load_config
from gp2.engine.trainer import Trainer
from gp2.errors import ConfigError
from tests.test_faults_signals import small_tree

# Seven levels of nine aliases: 9**7 (4.8 million) strings once expanded, 200 bytes of YAML.
LEVELS = "abcdefg"
BOMB = "[" + ", ".join(
    f"&{name} [{', '.join([f'*{LEVELS[i - 1]}' if i else 'x'] * 9)}]"
    for i, name in enumerate(LEVELS)
) + "]"  # fmt: skip
MAX_MESSAGE = 1000


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("task", "options", "{payload: " + BOMB + "}"),
        ("train", "precision", BOMB),
        ("train", "max_steps", BOMB),
    ],
)
def test_an_alias_bomb_is_refused_in_a_short_message(tmp_path, section, key, value):
    tree = small_tree(tmp_path / "run", 2)
    rest = {k: v for k, v in tree.pop(section, {}).items() if k != key}
    head = yaml.safe_dump({section: rest}) if rest else f"{section}:\n"
    path = tmp_path / "bomb.yaml"
    path.write_text(yaml.safe_dump(tree) + head + f"  {key}: {value}\n")
    with pytest.raises(ConfigError) as err:
        Trainer(load_config(path))  # typed keys fail in the schema, task.options in the task
    message = str(err.value)
    assert f"{section}.{key}" in message and len(message) < MAX_MESSAGE, message[:300]


def test_capped_bounds_any_value_and_the_error_line_is_bounded():
    from gp2.cli import MAX_LINE_CHARS
    from gp2.errors import capped

    nested: list = ["x"] * 9
    for _ in range(7):
        nested = [nested] * 9  # shared, as YAML aliases are
    assert len(capped(nested)) <= 160 and capped("abc") == "'abc'"
    assert capped("a/b.png", quoted=False) == "a/b.png"
    assert len(capped("y" * 10_000, quoted=False)) == 160
    line = one_line(ValueError("z" * 100_000))
    assert len(line) == MAX_LINE_CHARS and line.endswith("...")


def test_a_malformed_manifest_with_a_huge_header_is_named_in_a_short_message(tmp_path):
    from gp2.data.manifest import read_manifest

    manifest = tmp_path / "train.txt"
    columns = "\t".join(f"column{i}" for i in range(100_000))  # 1.3 MB of header
    manifest.write_text(f"# columns: {columns}\na.png\tb.png\n")
    with pytest.raises(ValueError, match=r"train.txt:2: expected 100000 tab-separated") as err:
        read_manifest(manifest)
    assert len(str(err.value)) < MAX_MESSAGE
