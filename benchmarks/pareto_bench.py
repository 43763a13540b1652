"""Error against run time (issue 5, item 3): per operation, method x setting, error vs an exact float64
reference and warm ns/point, with the Pareto-optimal rows marked; and the check of the step-count rule.

Settings: Halley step count (`iterations`), float32 (the same code traced under `jax.enable_x64(False)`), the
pinhole approximations (port ignored: ratio 1; "pinhole in water": f x r), the triangulation method and its
Gauss-Newton steps, and the calibration's LM tolerance. Timings: warm, median of `repeats`, one process.
"""

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport.data_synth.refrax_reference import reference_refrax, relative_error
from flatport.data_synth.stability import (
    RULE_DIST,
    RULE_SIZE,
    pinhole_in_water_K,
    rule_check,
    scene_points,
    tilted_port,
)
from flatport.data_synth.stress import stress_families
from flatport.data_synth.views import TYPICAL_K

from ._common import block, median_time
from .plots import plot_error_vs_runtime

K = TYPICAL_K  # the typical camera (flatport.data_synth.views)
DIST = RULE_DIST
SIZE = RULE_SIZE
RATIO = 1.333


def _x32():
    """Context in which JAX traces float32 (x64 off); the library's float64 casts become float32."""
    return jax.enable_x64(False)


def mark_pareto(rows, err_key, time_key="ns_per_point"):
    """Set row['pareto'] = True where no other row has err <= and time <= with one strictly smaller."""
    for r in rows:
        e, t = r[err_key], r[time_key]
        dominated = any(
            o is not r and o[err_key] <= e and o[time_key] <= t and (o[err_key] < e or o[time_key] < t)
            for o in rows
        )
        r["pareto"] = "yes" if not dominated and np.isfinite(e) else ""
    return rows


def _timed(fn, args, repeats):
    return median_time(lambda: block(fn(*args)), repeats=repeats)


# ------------------------------------------------------------------ refrax_2d


def pareto_refrax(n_ref=500, n=1_000_000, repeats=5, log=print):
    """refrax_2d: methods x steps x dtype; worst relative error over every stress family, time on 'typical'."""
    fams = stress_families(n=n_ref, seed=0)
    refs = {k: reference_refrax(f["e"], f["r"], f["sx"], f["sy"]) for k, f in fams.items()}
    typ = fams["typical"]
    big = [jnp.asarray(np.resize(typ[c], n)) for c in ("e", "r", "sx", "sy")]
    settings = [("halley", k, "float64") for k in (1, 2, 3, 4, 5)] + [
        ("halley", 2, "float32"),
        ("halley", 4, "float32"),
        ("closed_form", None, "float64"),
        ("newton", None, "float64"),
        ("bisection", None, "float64"),
    ]
    rows = []
    for method, it, dtype in settings:

        def solve(e, r, sx, sy, method=method, it=it):
            return flatport.refrax_2d_yu(e, r, sx, sy, method=method, iterations=it)

        worst, fails = 0.0, 0
        for k, f in fams.items():
            args = [f[c] for c in ("e", "r", "sx", "sy")]
            if dtype == "float32":
                with warnings.catch_warnings(), _x32():
                    warnings.simplefilter("ignore")
                    y, u = solve(*(a.astype(np.float32) for a in args))
            else:
                y, u = solve(*args)
            ok = refs[k]["ok"]
            ey = relative_error(np.asarray(y, np.float64), refs[k]["y"])[ok]
            eu = relative_error(np.asarray(u, np.float64), refs[k]["u"])[ok]
            e = np.fmax(ey, eu)
            fails += int(np.sum(~np.isfinite(e)))
            worst = max(worst, float(np.nanmax(e)))
        if dtype == "float32":
            with warnings.catch_warnings(), _x32():
                warnings.simplefilter("ignore")
                fn = jax.jit(solve)
                a32 = [x.astype(jnp.float32) for x in big]
                t = _timed(fn, a32, repeats)
        else:
            t = _timed(jax.jit(solve), big, repeats)
        rows.append(
            {
                "method": method,
                "iterations": "default" if it is None else it,
                "dtype": dtype,
                "worst_rel_err_all_families": worst,
                "non_finite": fails,
                "ns_per_point": t / n * 1e9,
            }
        )
        log(f"  refrax {method} it={it} {dtype}: worst {worst:.2e}, {t / n * 1e9:.1f} ns/pt")
    return mark_pareto(rows, "worst_rel_err_all_families")


# ------------------------------------------------------------------ project / backproject


def _models():
    """(name, iterations, dtype, camera factory): the exact camera and its approximations."""
    out = [(f"refractive, {k} steps", k, "float64", None) for k in (1, 2, 3, 4)]
    out += [("refractive, 2 steps", 2, "float32", None), ("refractive, 4 steps", 4, "float32", None)]
    out += [
        (
            "pinhole (port ignored)",
            4,
            "float64",
            lambda it: flatport.RefractiveCamera(K, DIST, tilted_port(1.0)),
        ),
        (
            "pinhole in water (f x r)",
            4,
            "float64",
            lambda it: flatport.RefractiveCamera(pinhole_in_water_K(RATIO), DIST, tilted_port(1.0)),
        ),
    ]
    return out


def _camera(factory, it):
    return factory(it) if factory else flatport.RefractiveCamera(K, DIST, tilted_port(), iterations=it)


def pareto_project(n=1_000_000, repeats=5, log=print):
    """RefractiveCamera.project: max / median pixel error vs the converged float64 camera (8 steps)."""
    pts, _ = scene_points(n)
    ref = np.asarray(flatport.RefractiveCamera(K, DIST, tilted_port(), iterations=8).project(pts))
    rows = []
    for name, it, dtype, factory in _models():
        if dtype == "float32":
            with warnings.catch_warnings(), _x32():
                warnings.simplefilter("ignore")
                cam = _camera(factory, it)
                p32 = jnp.asarray(pts, jnp.float32)
                fn = jax.jit(lambda p, cam=cam: cam.project(p))
                uv = np.asarray(fn(p32), np.float64)
                t = _timed(fn, [p32], repeats)
        else:
            cam = _camera(factory, it)
            p = jnp.asarray(pts)
            fn = jax.jit(lambda p, cam=cam: cam.project(p))
            uv = np.asarray(fn(p))
            t = _timed(fn, [p], repeats)
        err = np.linalg.norm(uv - ref, axis=1)
        rows.append(
            {
                "model": name,
                "dtype": dtype,
                "max_px_err": float(np.nanmax(err)),
                "median_px_err": float(np.nanmedian(err)),
                "nan_rows": int(np.sum(~np.isfinite(err))),
                "ns_per_point": t / len(pts) * 1e9,
            }
        )
        log(
            f"  project {name} {dtype}: max {rows[-1]['max_px_err']:.2e} px, {rows[-1]['ns_per_point']:.1f} ns"
        )
    return mark_pareto(rows, "max_px_err")


def pareto_backproject(n=1_000_000, repeats=5, log=print):
    """backproject: 3D error [mm] of the point on the returned ray at the true depth (points 0.3-5 m)."""
    pts, _ = scene_points(n, seed=1)
    exact = flatport.RefractiveCamera(K, DIST, tilted_port(), iterations=8)
    pix = np.asarray(exact.project(pts))
    models = [("refractive", "float64", None), ("refractive", "float32", None)]
    models += [(n_, "float64", f) for n_, _, d_, f in _models()[-2:]]
    rows = []
    for name, dtype, factory in models:
        if dtype == "float32":
            with warnings.catch_warnings(), _x32():
                warnings.simplefilter("ignore")
                cam = _camera(factory, 4)
                q = jnp.asarray(pix, jnp.float32)
                fn = jax.jit(lambda q, cam=cam: cam.backproject(q))
                o, d = (np.asarray(a, np.float64) for a in fn(q))
                t = _timed(fn, [q], repeats)
        else:
            cam = _camera(factory, 4)
            q = jnp.asarray(pix)
            fn = jax.jit(lambda q, cam=cam: cam.backproject(q))
            o, d = (np.asarray(a) for a in fn(q))
            t = _timed(fn, [q], repeats)
        s = (pts[:, 2] - o[:, 2]) / d[:, 2]
        err = np.linalg.norm(o + s[:, None] * d - pts, axis=1) * 1e3
        rows.append(
            {
                "model": name,
                "dtype": dtype,
                "max_mm_err_at_true_depth": float(np.nanmax(err)),
                "median_mm_err": float(np.nanmedian(err)),
                "nan_rows": int(np.sum(~np.isfinite(err))),
                "ns_per_point": t / len(pts) * 1e9,
            }
        )
        log(f"  backproject {name} {dtype}: max {rows[-1]['max_mm_err_at_true_depth']:.2e} mm")
    return mark_pareto(rows, "max_mm_err_at_true_depth")


# ------------------------------------------------------------------ triangulate


def pareto_triangulate(n=200_000, repeats=5, log=print):
    """triangulate: midpoint vs refined (Gauss-Newton steps), noiseless and 0.2 px pixels; 3D error vs truth."""
    from flatport import data_synth, reconstruct

    rig = data_synth.stereo_rig()
    sp = data_synth.stereo_scene_points(rig, n, depth=(0.5, 4.0), seed=3, noise_px=0.2)
    rows = []
    for method, it in (("midpoint", None), ("refined", 0), ("refined", 1), ("refined", 2), ("refined", 3)):
        kw = {"method": method} if it is None else {"method": method, "iterations": it}
        out = {}
        for label, ul, ur in (
            ("noiseless", sp.true_pixels_left, sp.true_pixels_right),
            ("noisy", sp.pixels_left, sp.pixels_right),
        ):
            res = reconstruct.triangulate(rig, jnp.asarray(ul), jnp.asarray(ur), **kw)
            err = np.linalg.norm(np.asarray(res.points) - sp.points_left, axis=1) * 1e3
            out[label] = err
        args = (rig, jnp.asarray(sp.pixels_left), jnp.asarray(sp.pixels_right))
        t = median_time(lambda args=args, kw=kw: block(reconstruct.triangulate(*args, **kw).points), repeats)
        rows.append(
            {
                "method": method,
                "gauss_newton_steps": "" if it is None else it,
                "max_mm_err_noiseless": float(np.nanmax(out["noiseless"])),
                "rms_mm_err_0.2px": float(np.sqrt(np.nanmean(out["noisy"] ** 2))),
                "nan_rows": int(np.sum(~np.isfinite(out["noisy"]))),
                "ns_per_point": t / n * 1e9,
            }
        )
        log(f"  triangulate {method} {it}: rms {rows[-1]['rms_mm_err_0.2px']:.3f} mm, {t / n * 1e9:.0f} ns")
    return mark_pareto(rows, "rms_mm_err_0.2px")


# ------------------------------------------------------------------ calibration


def pareto_calibration(n_views=20, seeds=(0,), rtols=(1e-3, 1e-5, 1e-7), log=print):
    """calibrate_housing: the LM stopping tolerance (rtol, atol = rtol/100; last row: the defaults) vs port
    errors and seconds."""
    from flatport import calib, data_synth

    saved = calib.LMTolerances().rtol, calib.LMTolerances().atol
    rows = []
    scenes = [data_synth.typical_scene(seed, n_views) for seed in seeds]
    sc = scenes[0]
    # one untimed run compiles the solver (the tolerances are traced: no recompilation per setting)
    calib.calibrate_housing(sc.object_points, sc.image_points, sc.K, sc.dist, select=False)
    for rtol, atol in (*((r, r * 1e-2) for r in rtols), saved):
        errs, secs, steps = [], [], []
        for sc in scenes:
            kw = dict(select=False, lm_tolerances=calib.LMTolerances(rtol, atol))
            cam = sc.camera
            t0 = time.perf_counter()
            res = calib.calibrate_housing(sc.object_points, sc.image_points, cam.K, cam.dist, **kw)
            secs.append(time.perf_counter() - t0)
            steps.append(res.num_steps)
            p, q = res.port, sc.port
            ang = np.degrees(np.arccos(np.clip(float(np.asarray(p.normal) @ np.asarray(q.normal)), -1, 1)))
            errs.append((abs(float(p.distance - q.distance)) * 1e3, abs(float(p.ratio - q.ratio)), ang))
        e = np.max(np.asarray(errs), axis=0)
        rows.append(
            {
                "lm_rtol": rtol,
                "lm_atol": atol,
                "default": "yes" if (rtol, atol) == saved else "",
                "d_err_mm": float(e[0]),
                "r_err": float(e[1]),
                "normal_err_deg": float(e[2]),
                "lm_steps": int(np.max(steps)),
                "seconds": float(np.median(secs)),
            }
        )
        log(f"  calibration rtol={rtol:g}: d err {e[0]:.3g} mm, {rows[-1]['seconds']:.2f} s")
    return mark_pareto(rows, "d_err_mm", "seconds")


# ------------------------------------------------------------------ the rule


def run_pareto_bench(out_dir, quick=False, log=print):
    """All operations; dict name -> rows, plus the PNG of error against run time."""
    n = 200_000 if quick else 1_000_000
    reps = 3 if quick else 5
    out = {
        "refrax_2d": pareto_refrax(200 if quick else 500, n, reps, log),
        "project": pareto_project(n, reps, log),
        "backproject": pareto_backproject(n, reps, log),
        "step_count_rule": rule_check(20_000 if quick else 100_000, log=log),
    }
    try:
        out["triangulate"] = pareto_triangulate(20_000 if quick else 200_000, reps, log)
    except ImportError as err:
        out["triangulate"] = [{"skipped": str(err)}]
    try:
        if quick:
            out["calibration"] = pareto_calibration(10, (2,), (1e-5,), log)
        else:
            out["calibration"] = pareto_calibration(20, (0, 1), log=log)
    except ImportError as err:
        out["calibration"] = [{"skipped": str(err)}]
    out["error_vs_runtime_png"] = plot_error_vs_runtime(out, out_dir)
    return out
