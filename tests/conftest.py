"""Test-wide settings: float64 JAX, implicit rank promotion an error, a deterministic hypothesis profile, and a
compilation cache inside the checkout.

Unexpected warnings are errors too (pyproject.toml: filterwarnings), so a deprecation or a numerical warning
fails the test that raised it instead of scrolling by.

Hermetic: the CLI tests switch on JAX's persistent compilation cache (the `flatport` command's default), so the
suite points FLATPORT_CACHE_DIR at `.test-cache/jax` in the checkout (ignored by git), never the home folder,
and empties it when a run starts: every run starts from the state of a fresh clone.

FLATPORT_REQUIRE_NATIVE=1 (`.ci/run` sets it) makes a missing native extension (flatport/_native.cpp, an
optional build) an error of the run instead of a skip of its tests.
"""

import os
import shutil
from pathlib import Path

import jax
import pytest
from hypothesis import settings

CACHE_DIR = Path(__file__).resolve().parents[1] / ".test-cache" / "jax"
os.environ["FLATPORT_CACHE_DIR"] = str(CACHE_DIR)

jax.config.update("jax_enable_x64", True)
# (N, 3) + (3,) must be written (N, 3) + (1, 3): an implicit broadcast between ranks hides shape mistakes.
jax.config.update("jax_numpy_rank_promotion", "raise")

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci")


def pytest_configure(config):
    from flatport import _native

    if os.environ.get("FLATPORT_REQUIRE_NATIVE", "").strip() == "1" and not _native.AVAILABLE:
        raise pytest.UsageError(
            "FLATPORT_REQUIRE_NATIVE=1 but flatport._native_kernels was not built (no C++ compiler at install "
            "time, or the build failed): install a compiler and reinstall (`pip install -e .` shows the error)"
        )
    # once per run, before any worker starts (xdist workers carry `workerinput` and leave the folder alone)
    if not hasattr(config, "workerinput"):
        shutil.rmtree(CACHE_DIR, ignore_errors=True)
