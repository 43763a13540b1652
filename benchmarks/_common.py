"""Shared benchmark plumbing: the machine and versions, warm median timings."""

import os
import platform
import time
from importlib.metadata import PackageNotFoundError, version

import jax
import numpy as np


def machine_info():
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {}
    for pkg in ("flatport", "jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy", "scipy"):
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = None
    try:
        versions["opencv"] = version("opencv-contrib-python-headless")
    except PackageNotFoundError:
        versions["opencv"] = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        "flatport_compiler_options": _compiler_options(),
        "versions": versions,
        "load_average_at_start": os.getloadavg(),
        "core_check": core_check(),
    }


def core_check(n=1 << 20, repeats=7):
    """Milliseconds of one fixed single-threaded numpy workload pinned to each core (median of `repeats`), and
    slowest / fastest. XLA splits a loop evenly over the cores, so a core a neighbour on the host is using
    sets the pace: on the shared VM one core has run ~1.5x slower than the other, and a 2-core kernel then
    ran slower than on the fast core alone. Read the speed tables with this beside them."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    x = np.linspace(1.0, 2.0, n)
    ms = {}
    try:
        for c in cores:
            try:
                os.sched_setaffinity(0, {c})
            except OSError:
                return None  # pinning refused (container policy): no check
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                np.sqrt(x).sum()
                np.exp(-x).sum()
                times.append(1e3 * (time.perf_counter() - t0))
            ms[str(c)] = float(np.median(times))
    finally:
        os.sched_setaffinity(0, set(cores))
    return {"ms_per_core": ms, "slowest_over_fastest": max(ms.values()) / min(ms.values())}


def _compiler_options():
    import flatport

    return dict(flatport.COMPILER_OPTIONS)


def interleaved_times(fns, repeats=7, warmup=1):
    """Wall seconds of each fn in `fns`, run in turn `repeats` times (after `warmup` rounds), one list per fn.

    On a shared VM the load drifts over seconds: interleaving puts every variant under the same drift, so
    their ratio is fair even where the absolute numbers move."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times = [[] for _ in fns]
    for _ in range(max(repeats, 1)):
        for fn, out in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return times


def run_times(fn, repeats=5, warmup=1):
    """Wall seconds of each of `repeats` runs of fn() (which must block until done) after `warmup`."""
    return interleaved_times([fn], repeats, warmup)[0]


def median_time(fn, repeats=5, warmup=1):
    """Median wall seconds of fn() (which must block until done) over `repeats` runs after `warmup`."""
    return float(np.median(run_times(fn, repeats, warmup)))


def block(x):
    return jax.block_until_ready(x)


def run_child(code):
    """Run `code` in a new Python process at the repository root, without the caller's FLATPORT_CACHE_DIR (the
    child picks its own), and return the JSON object its last stdout line holds, or dict(status="failed: ...")."""
    import json
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {k: v for k, v in os.environ.items() if k != "FLATPORT_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, env=env)
    if out.returncode != 0:
        return dict(status=f"failed: {out.stderr[-400:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])
