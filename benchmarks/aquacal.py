"""Bridge to AquaCal (the peer), which lives in its own virtual environment.

AquaCal pins opencv-python 4.13, so it cannot share our .venv. This module (numpy only, no
flatport) writes the task inputs to an npz file, runs benchmarks/aquacal_runner.py under AquaCal's
interpreter and reads the outputs back. Input and output keys are documented in the runner and
in benchmarks/AQUACAL_NOTES.md.
"""

import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

RUNNER = Path(__file__).resolve().with_name("aquacal_runner.py")
REPO_ROOT = RUNNER.parents[1]
DEFAULT_PYTHON = REPO_ROOT / ".venv-aquacal" / "bin" / "python"
TASKS = ("project", "triangulate", "calibrate", "load_project")


def aquacal_available(python: str = str(DEFAULT_PYTHON)) -> bool:
    """True if `python` exists and can import numpy and aquacal (checked in a subprocess)."""
    if not Path(python).exists():
        return False
    try:
        # cwd away from this folder: a bare "aquacal" here would be this very module.
        r = subprocess.run(
            [python, "-c", "import numpy, aquacal.core"],
            capture_output=True,
            timeout=120,
            cwd=tempfile.gettempdir(),
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def _unpack(a: np.ndarray):
    """0-d arrays to Python scalars/str; everything else stays an array."""
    return a.item() if a.ndim == 0 else a


def run_aquacal(
    task: str,
    inputs: dict,
    python: str = str(DEFAULT_PYTHON),
    timeout: float = 600,
    env: dict | None = None,
) -> dict:
    """Run AquaCal `task` on `inputs` (dict of array-likes) and return its outputs as a dict.

    `env` adds environment variables for the run, e.g. {"OPENCV_IPP": "disabled"} (AquaCal's
    per-point cv2.projectPoints is ~20x slower with IPP on in opencv-python 4.13; see notes).
    Raises ValueError for an unknown task, RuntimeError carrying AquaCal's stderr when the runner
    fails or times out. Scalars come back as Python floats/ints/bools/str.
    """
    if task not in TASKS:
        raise ValueError(f"task: {task!r} is not one of {TASKS}")
    with tempfile.TemporaryDirectory(prefix="aquacal-") as tmp:
        fin, fout = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(fin, **{k: np.asarray(v) for k, v in inputs.items()})
        try:
            r = subprocess.run(
                [python, str(RUNNER), task, str(fin), str(fout)],
                capture_output=True,
                text=True,
                timeout=timeout,
                env=None if env is None else {**os.environ, **env},
            )
        except subprocess.TimeoutExpired as e:
            err = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
            raise RuntimeError(f"AquaCal {task} timed out after {timeout} s:\n{err}") from e
        except OSError as e:
            raise RuntimeError(f"AquaCal interpreter {python!r} could not start: {e}") from e
        if r.returncode != 0 or not fout.exists():
            raise RuntimeError(f"AquaCal {task} failed (exit {r.returncode}):\n{r.stderr}")
        with np.load(fout, allow_pickle=False) as f:
            out = {k: _unpack(f[k]) for k in f.files}
    if r.stderr.strip():
        out["stderr"] = r.stderr  # AquaCal's warnings (e.g. degenerate observations)
    return out
