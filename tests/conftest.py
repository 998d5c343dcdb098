"""Shared fixtures: ``commands`` runs ``python scripts/X.py ...`` as a user types it, one
interpreter's imports for the whole session (tests/fixtures/commands.py)."""

from __future__ import annotations

import pytest

from tests.fixtures.commands import CommandRunner


@pytest.fixture(scope="session")
def commands(tmp_path_factory):
    runner = CommandRunner(tmp_path_factory.mktemp("commands"))
    yield runner
    runner.close()
