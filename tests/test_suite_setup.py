"""The suite's own setup (tests/conftest.py) and the CLI's compile-cache switch.

The compilation cache of a test run lives in the checkout (hermetic: never the home folder), and
`flatport --no-compile-cache` leaves the cache off while a plain `flatport ...` turns it on.
"""

from pathlib import Path

import pytest

import flatport
from flatport import _config
from flatport.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]


def test_compile_cache_of_the_run_is_in_the_checkout():
    folder = _config.compilation_cache_dir()
    assert folder is not None and folder.resolve().is_relative_to(ROOT / ".test-cache")
    assert not folder.resolve().is_relative_to(Path.home() / ".cache")


@pytest.mark.parametrize("flag, turned_on", [([], True), (["--no-compile-cache"], False)])
def test_no_compile_cache_option(monkeypatch, capsys, flag, turned_on):
    calls = []
    monkeypatch.setattr(flatport, "enable_compilation_cache", lambda *a, **k: calls.append(a))
    # a command that fails on its input at once: the switch is read before the command runs
    assert cli.main([*flag, "triangulate", "--rig", "missing.json", "--left", "a.csv", "--right", "b.csv",
                     "--out", "p.csv"]) == 1  # fmt: skip
    assert "error" in capsys.readouterr().err
    assert bool(calls) == turned_on
