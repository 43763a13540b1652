"""Speed against the cores a process may use: projection and triangulation at N = 1M in child processes pinned
to each single core, and free to use them all (`os.sched_setaffinity` before JAX starts).

Why: XLA:CPU splits each loop evenly over its threads, so the slowest core sets the pace, and on a shared VM
the vCPUs need not scale (a neighbour on the host, or SMT siblings). Where one pinned core beats all of them,
a user on that machine gains by pinning (`taskset -c 0 ...`) or by running one process per core.
"""

import json
import os
import subprocess
import sys

import numpy as np

CASES = ("project", "midpoint", "refined")


def _child_main(case, n, repeats):
    """Runs in the pinned child: prints one JSON line {case, pairs_or_points_per_s, runs}."""
    import jax

    import flatport
    from benchmarks import _common
    from benchmarks.triangulate_speed import SIGMA, _speed_inputs
    from flatport import reconstruct

    if case == "project":
        # the scaling section's camera and points
        from benchmarks.scaling_bench import DIST, K, _points

        tilt = np.radians(1.0)
        cam = flatport.RefractiveCamera(
            K, DIST, flatport.FlatPort([np.sin(tilt), 0.0, np.cos(tilt)], 0.05, 1.333)
        )
        pts = jax.numpy.asarray(_points(n, np.random.default_rng(0)))
        fn = lambda: jax.block_until_ready(cam.project(pts))
    else:
        rig, uv_l, uv_r = _speed_inputs(n)
        kw = dict(reprojection=False) if case == "midpoint" else dict(method="refined", sigma_px=SIGMA)
        fn = lambda: jax.block_until_ready(reconstruct.triangulate(rig, uv_l, uv_r, **kw))
    times = _common.run_times(fn, repeats=repeats, warmup=1)
    print(json.dumps({"case": case, "per_s": [n / t for t in times]}), flush=True)


def _run_child(case, cores, n, repeats):
    """Per-run speeds of `case` in a child pinned to `cores` (set in the child before JAX loads: a fork of this
    threaded process must not run Python before exec), or (None, the tail of its stderr) if it failed."""
    code = (
        f"import os; os.sched_setaffinity(0, {sorted(cores)!r}); "
        f"from benchmarks.core_bench import _child_main; _child_main({case!r}, {n}, {repeats})"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    )
    if out.returncode != 0:
        return None, out.stderr[-500:]
    return json.loads(out.stdout.strip().splitlines()[-1])["per_s"], ""


def run_core_bench(out_dir=None, quick=False, log=print):
    """Rows: case, cores allowed, M per second (median of the child's runs), and the ratio to all cores."""
    from . import _common

    if not hasattr(os, "sched_getaffinity"):
        return {"note": "os.sched_setaffinity is not available on this platform", "rows": []}
    n = 1 << 16 if quick else 1_000_000
    repeats = 3 if quick else 5
    every = sorted(os.sched_getaffinity(0))
    # all cores first and last: the host's state drifts, and the two bracket the pinned runs
    configs = [("all", set(every))] + [(str(c), {c}) for c in every] + [("all, again", set(every))]
    rows = []
    for case in CASES:
        speeds = {}
        for label, cores in configs:
            log(f"[core_scaling] {case} on cores {label}")
            per_s, err = _run_child(case, cores, n, repeats)
            speeds[label] = (float(np.median(per_s)) if per_s else float("nan"), err)
        base = 0.5 * (speeds["all"][0] + speeds["all, again"][0])
        for label, (s, err) in speeds.items():
            row = {"case": case, "cores": label, "n": n, "M_per_s": s / 1e6, "over_all_cores": s / base}
            if err:
                row["error"] = err
            rows.append(row)
    return {"machine": _common.machine_info(), "rows": rows}
