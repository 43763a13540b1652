"""How cost grows: projection, refrax and back-projection with N (1e3-1e7 points), calibration with the
number of views. Warm medians in one process; the calibration timing is warm (same padded shape compiled once
by a first run)."""

import time

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport import calib
from flatport.data_synth.views import TYPICAL_K, typical_scene

from ._common import block, median_time

K = TYPICAL_K  # the typical camera (flatport.data_synth.views), undistorted here
DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])


def _points(n, rng):
    z = rng.uniform(1.0, 3.0, n)
    return np.c_[rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.45, 0.45, n) * z, z]


def with_n(sizes=(1_000, 10_000, 100_000, 1_000_000, 10_000_000), repeats=5, log=print):
    tilt = np.radians(1.0)
    cam = flatport.RefractiveCamera(
        K, DIST, flatport.FlatPort([np.sin(tilt), 0.0, np.cos(tilt)], 0.05, 1.333)
    )
    project = jax.jit(lambda p: cam.project(p))
    backproject = jax.jit(lambda uv: cam.backproject(uv))
    refrax = jax.jit(lambda a, b: flatport.refrax_2d(0.05, 1.333, a, b))
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        pts = jnp.asarray(_points(n, rng))
        uv = project(pts)
        sx, sy = pts[:, 2] - 0.05, jnp.hypot(pts[:, 0], pts[:, 1])
        reps = repeats if n <= 1_000_000 else 3
        row = {"N": n}
        for name, fn, args in (
            ("refrax_2d", refrax, (sx, sy)),
            ("project", project, (pts,)),
            ("backproject", backproject, (uv,)),
        ):
            t = median_time(lambda fn=fn, args=args: block(fn(*args)), repeats=reps)
            row[f"{name}_ns_per_point"] = t / n * 1e9
        rows.append(row)
        log(f"  N = {n:>9,}: " + ", ".join(f"{k} {v:.1f}" for k, v in row.items() if k != "N"))
    return rows


def public_with_n(sizes=(100_000, 1_000_000, 10_000_000), repeats=3, log=print):
    """Issue 26 point 5: the public calls on numpy rows (numpy in, numpy out: the blocked host path), CPU ns
    per point (this process, all threads: on a shared machine the comparable figure), the median of `repeats`
    warm calls, with each size's ratio to the best per-point time of that call and the peak RSS after it
    (getrusage: the process's high-water mark so far). refrax_2d, project, backproject of the typical camera
    (1 deg tilt, lens distortion), and both triangulations of the typical rig (points 1-3 m)."""
    import resource

    from flatport.data_synth.rig import stereo_rig

    tilt = np.radians(1.0)
    cam = flatport.RefractiveCamera(
        K, DIST, flatport.FlatPort([np.sin(tilt), 0.0, np.cos(tilt)], 0.05, 1.333)
    )
    rig = stereo_rig(baseline=0.2)
    Rr, tr = np.asarray(rig.R), np.asarray(rig.t)
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        pts = _points(n, rng)
        uv = np.asarray(cam.project(pts))
        sx, sy = pts[:, 2] - 0.05, np.hypot(pts[:, 0], pts[:, 1])
        uv_l = np.asarray(rig.left.project(pts))
        uv_r = np.asarray(rig.right.project(pts @ Rr.T + tr))
        row = {"N": n}
        calls = _public_calls(cam, rig, pts, uv, sx, sy, uv_l, uv_r)
        for name, fn in calls:
            fn()  # warm: compilation is not the call's cost
            times = []
            for _ in range(repeats):
                c0 = time.process_time()
                fn()
                times.append(time.process_time() - c0)
            row[f"{name}_cpu_ns_per_point"] = float(np.median(times)) / n * 1e9
        row["peak_rss_GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        rows.append(row)
        log(f"  N = {n:>10,}: " + ", ".join(f"{k} {v:.1f}" for k, v in row.items() if k != "N"))
    for key in [k for k in rows[0] if k.endswith("_ns_per_point")]:
        best = min(r[key] for r in rows)
        for r in rows:
            r[key.replace("_cpu_ns_per_point", "_over_best")] = r[key] / best
    return rows


def _public_calls(cam, rig, pts, uv, sx, sy, uv_l, uv_r):
    from flatport import reconstruct

    return (
        ("refrax_2d", lambda: flatport.refrax_2d(0.05, 1.333, sx, sy)),
        ("project", lambda: cam.project(pts)),
        ("backproject", lambda: cam.backproject(uv)),
        ("triangulate_midpoint", lambda: reconstruct.triangulate(rig, uv_l, uv_r, reprojection=False)),
        ("triangulate_refined", lambda: reconstruct.triangulate(rig, uv_l, uv_r, method="refined")),
    )


def with_views(view_counts=(5, 10, 20, 40), log=print):
    rows = []
    for v in view_counts:
        scene = typical_scene(3, n_views=v)
        args = (scene.object_points, scene.image_points, scene.K, scene.dist)
        t0 = time.perf_counter()
        calib.calibrate_housing(*args, select=False)
        cold = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), time.process_time()
        res = calib.calibrate_housing(*args, select=False)
        warm, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows.append(
            {
                "views": v,
                "cpu_seconds_warm": cpu,
                "corners": int(sum(len(o) for o in scene.object_points)),
                "seconds_first_call": cold,
                "seconds_warm": warm,
                "lm_steps": res.num_steps,
                "rms_px": res.rms,
            }
        )
        log(f"  {v} views: first {cold:.1f} s, warm {warm:.1f} s")
    return rows


def run_scaling_bench(out_dir, quick=False):
    sizes = (1_000, 10_000, 100_000, 1_000_000) if quick else (1_000, 10_000, 100_000, 1_000_000, 10_000_000)
    return {
        "with_N": with_n(sizes),
        "calibration_with_views": with_views((5, 10) if quick else (5, 10, 20, 40, 100)),
    }


if __name__ == "__main__":
    import argparse
    import json

    p = argparse.ArgumentParser(
        prog="python -m benchmarks.scaling_bench", description=__doc__.splitlines()[0]
    )
    p.add_argument(
        "--public", action="store_true", help="the public calls on numpy rows, 1e5-1e7 (issue 26.5)"
    )
    p.add_argument("--out", default=None, help="a JSON file for the rows")
    a = p.parse_args()
    result = public_with_n() if a.public else run_scaling_bench(None)
    if a.public:
        for r in result:
            print(
                "  N = {:>10,}: ".format(r["N"])
                + ", ".join(f"{k} {v:.2f}" for k, v in r.items() if "over" in k)
            )
    if a.out:
        from pathlib import Path

        Path(a.out).write_text(json.dumps(result, indent=1))
