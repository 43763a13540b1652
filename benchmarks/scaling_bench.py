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
