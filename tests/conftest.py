"""Test-wide settings: float64 JAX, implicit rank promotion an error, a deterministic hypothesis profile, and a
compilation cache inside the checkout.

Unexpected warnings are errors too (pyproject.toml: filterwarnings), so a deprecation or a numerical warning
fails the test that raised it instead of scrolling by.

Hermetic: the suite points FLATPORT_CACHE_DIR at a new empty folder under `.test-cache/` in the checkout
(ignored by git), never the home folder, and removes it when the run ends: every run starts from the state of a
fresh clone, and two runs at once do not share (or delete) each other's cache. xdist workers inherit the folder
of their run. JAX's persistent compilation cache (the `flatport` command's default) is on in that folder from
the first test, so a program that one worker compiled loads in the other (measured on the calibration files:
-8 % CPU; FLATPORT_TEST_CACHE_ALL=0 leaves it to the CLI tests to switch on, as before).

FLATPORT_REQUIRE_NATIVE=1 (`.ci/run` sets it) makes a missing native extension (flatport/_native.cpp, an
optional build) an error of the run instead of a skip of its tests.
"""

import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest
from hypothesis import settings

_CACHE_ROOT = Path(__file__).resolve().parents[1] / ".test-cache"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. another user's process
        return True
    return True


if "PYTEST_XDIST_WORKER" not in os.environ:  # the run's own process: a fresh folder, inherited by its workers
    _CACHE_ROOT.mkdir(exist_ok=True)
    for old in _CACHE_ROOT.glob("jax-*-*"):  # left by runs that were killed before they could remove them
        pid = old.name.split("-")[1]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    os.environ["FLATPORT_CACHE_DIR"] = tempfile.mkdtemp(prefix=f"jax-{os.getpid()}-", dir=_CACHE_ROOT)
CACHE_DIR = Path(os.environ["FLATPORT_CACHE_DIR"])

# One core per xdist worker when there are as many workers as cores (make test: -n 2 on 2 cores): XLA's and
# the native kernels' thread pools then have one thread each instead of two workers' pools contending for the
# same cores. Set before JAX starts its CPU client. FLATPORT_TEST_PIN=0 leaves the affinity alone.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if (
    _WORKER.startswith("gw")
    and os.environ.get("FLATPORT_TEST_PIN", "1") == "1"
    and hasattr(os, "sched_setaffinity")
):
    _cores = sorted(os.sched_getaffinity(0))
    if len(_cores) > 1 and int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0")) == len(_cores):
        os.sched_setaffinity(0, {_cores[int(_WORKER[2:]) % len(_cores)]})

jax.config.update("jax_enable_x64", True)
# (N, 3) + (3,) must be written (N, 3) + (1, 3): an implicit broadcast between ranks hides shape mistakes.
jax.config.update("jax_numpy_rank_promotion", "raise")

if os.environ.get("FLATPORT_TEST_CACHE_ALL", "1") == "1":
    from flatport import enable_compilation_cache

    enable_compilation_cache(CACHE_DIR)

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci")


def pytest_configure(config):
    from flatport import _native

    if os.environ.get("FLATPORT_REQUIRE_NATIVE", "").strip() == "1" and not _native.AVAILABLE:
        raise pytest.UsageError(
            "FLATPORT_REQUIRE_NATIVE=1 but flatport._native_kernels was not built (no C++ compiler at install "
            "time, or the build failed): install a compiler and reinstall (`pip install -e .` shows the error)"
        )


def pytest_unconfigure(config):
    if not hasattr(config, "workerinput"):  # the run's own process, after its workers have stopped
        shutil.rmtree(CACHE_DIR, ignore_errors=True)
