"""Refrax and projection benchmark (issue 2, item 9): error against run time for every method and family,
projection throughput, AquaCal side by side, and what ignoring refraction costs in pixels."""

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport.data_synth.refrax_reference import reference_refrax, relative_error
from flatport.data_synth.stress import stress_families
from flatport.data_synth.views import TYPICAL_K

from ._common import block, interleaved_times, median_time

EPS = 2.0**-52
METHODS = ("halley", "closed_form", "newton", "bisection", "numpy_roots")
# The typical housing of the demo and the tests: 1280x960, f = 1000 px, 5 cm flat port.
K = TYPICAL_K  # the typical camera (flatport.data_synth.views), undistorted here
DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])


def _errors(method, fam, ref, iterations=None):
    y, u = flatport.refrax_2d_yu(
        fam["e"], fam["r"], fam["sx"], fam["sy"], method=method, iterations=iterations
    )
    y, u = np.asarray(y), np.asarray(u)
    ok = ref["ok"]
    ey = relative_error(y, ref["y"]) / (np.maximum(ref["kappa_y"], 1.0) * EPS)
    eu = relative_error(u, ref["u"]) / (np.maximum(ref["kappa_u"], 1.0) * EPS)
    # A failure: no finite answer, or one off by more than 1e-6 relative (another root, or no convergence).
    fail = ~np.isfinite(y) | ~np.isfinite(u) | (relative_error(y, ref["y"]) > 1e-6)
    ey, eu = ey[ok & ~fail], eu[ok & ~fail]
    return {
        "median_err_y_kappa_eps": float(np.median(ey)) if ey.size else None,
        "max_err_y_kappa_eps": float(np.max(ey)) if ey.size else None,
        "median_err_u_kappa_eps": float(np.median(eu)) if eu.size else None,
        "max_err_u_kappa_eps": float(np.max(eu)) if eu.size else None,
        "failures": int(np.sum(fail & ok)),
        "points": int(np.sum(ok)),
    }


def _tile(a, n):
    return np.resize(np.asarray(a, np.float64), n)


def _speed(method, fam, n, repeats, iterations=None):
    """ns per point of the public call flatport.refrax_2d(e, r, sx, sy, method=...) on numpy arrays (per-point
    e and r, as the stress families have them), numpy out."""
    if method == "numpy_roots":
        m = min(2000, fam["e"].size)
        args = [np.asarray(fam[k][:m]) for k in ("e", "r", "sx", "sy")]
        t = median_time(lambda: flatport.refrax_2d(*args, method=method), repeats=1, warmup=0)
        return t / m * 1e9, m
    args = [_tile(fam[k], n) for k in ("e", "r", "sx", "sy")]
    call = lambda: np.asarray(flatport.refrax_2d(*args, method=method, iterations=iterations))
    t = median_time(call, repeats=repeats)
    return t / n * 1e9, n


def refrax_methods(n_ref=2000, n_speed=4_000_000, repeats=5, seed=0, log=print):
    fams = stress_families(n=n_ref, seed=seed)
    rows = []
    for name, fam in fams.items():
        log(f"  refrax: family {name}: 50-digit reference for {n_ref} points")
        ref = reference_refrax(fam["e"], fam["r"], fam["sx"], fam["sy"])
        kappa = {"max_kappa_y": float(np.max(ref["kappa_y"][ref["ok"]]))}
        for method in METHODS:
            row = {"family": name, "method": method, **kappa, **_errors(method, fam, ref)}
            ns, n_timed = _speed(method, fam, n_speed, repeats)
            row |= {"ns_per_point": ns, "M_points_per_s": 1e3 / ns, "N_timed": n_timed}
            rows.append(row)
            log(
                f"    {method:12s} max err y/u {row['max_err_y_kappa_eps']}/{row['max_err_u_kappa_eps']} "
                f"kappa*eps, failures {row['failures']}, {ns:.1f} ns/pt"
            )
    return rows


def halley_pareto(n_ref=2000, n_speed=4_000_000, repeats=5, seed=0, log=print):
    """Error against time for the Halley step count (default 4)."""
    fams = stress_families(n=n_ref, seed=seed)
    refs = {k: reference_refrax(f["e"], f["r"], f["sx"], f["sy"]) for k, f in fams.items()}
    rows = []
    for it in (1, 2, 3, 4, 5, 6, 8):
        worst = max(
            max(v for v in _errors("halley", fams[k], refs[k], it).values() if isinstance(v, float))
            for k in fams
        )
        fails = sum(_errors("halley", fams[k], refs[k], it)["failures"] for k in fams)
        ns, _ = _speed("halley", fams["typical"], n_speed, repeats, iterations=it)
        rows.append(
            {
                "iterations": f"{it} (default)" if it == 4 else it,
                "worst_err_kappa_eps_all_families": worst,
                "failures_all_families": fails,
                "ns_per_point_typical": ns,
            }
        )
        log(f"  halley iterations={it}: worst {worst:.3g} kappa*eps, failures {fails}, {ns:.1f} ns/pt")
    return rows


def _scene_points(n, seed=0, depth=(1.0, 3.0)):
    rng = np.random.default_rng(seed)
    z = rng.uniform(*depth, n)
    x = rng.uniform(-0.6, 0.6, n) * z
    y = rng.uniform(-0.45, 0.45, n) * z
    return np.c_[x, y, z]


def scalar_port_speed(n=4_000_000, repeats=5):
    """refrax_2d with one port (scalar e, r) and N points, the case of a real camera: the public call on numpy
    arrays, interleaved with its hypot baseline and, labelled, the flatport.jit-with-constants pattern."""
    pts = _scene_points(n)
    sx, sy = pts[:, 2] - 0.05, np.hypot(pts[:, 0], pts[:, 1])
    fn = flatport.jit(lambda sx, sy: flatport.refrax_2d(0.05, 1.333, sx, sy))
    t_pub, t_base, t_jit = interleaved_times(
        [
            lambda: np.asarray(flatport.refrax_2d(0.05, 1.333, sx, sy)),
            lambda: np.hypot(sx, sy),
            lambda: np.asarray(fn(sx, sy)),
        ],
        repeats=repeats,
    )
    t = float(np.median(t_pub))
    return {
        "call": "flatport.refrax_2d(0.05, 1.333, sx, sy), numpy in/out",
        "N": n,
        "ns_per_point": t / n * 1e9,
        "M_points_per_s": n / t / 1e6,
        "hypot_baseline_M_per_s": n / float(np.median(t_base)) / 1e6,
        "ratio_to_hypot": float(np.median(np.array(t_pub) / np.array(t_base))),
        "pattern flatport.jit with e, r as constants: M_points_per_s": n / float(np.median(t_jit)) / 1e6,
    }


def projection(n=4_000_000, repeats=5, aquacal_python=None, n_aquacal=100_000, log=print):
    port = flatport.FlatPort(np.array([np.sin(np.radians(1.0)), 0.0, np.cos(np.radians(1.0))]), 0.05, 1.333)
    cam = flatport.RefractiveCamera(K, DIST, port)
    pts_np = _scene_points(n)
    pts = jnp.asarray(pts_np)
    # Labelled patterns beside the public call: a flatport.jit wrapper (camera as constants, device-resident
    # jax arrays), and the same kernel compiled with XLA's default options (256-bit vectors), interleaved run
    # by run: that ratio is what flatport.COMPILER_OPTIONS buys on this machine.
    fn = flatport.jit(lambda p: cam.project(p))
    fn_default = jax.jit(lambda p: cam.project(p))
    times, times_base, times_jit, times_default = interleaved_times(
        [
            lambda: np.asarray(cam.project(pts_np)),
            lambda: np.hypot(pts_np[:, 0], pts_np[:, 1]),
            lambda: block(fn(pts)),
            lambda: block(fn_default(pts)),
        ],
        repeats=max(repeats, 7),
    )
    t, t_jit, t_default = (float(np.median(x)) for x in (times, times_jit, times_default))
    out = {
        "call": "cam.project(points), numpy in/out",
        "N": n,
        "ns_per_point": t / n * 1e9,
        "M_points_per_s": n / t / 1e6,
        "iterations": cam.iterations,
        "hypot_baseline_M_per_s": n / float(np.median(times_base)) / 1e6,
        "ratio_to_hypot": float(np.median(np.array(times) / np.array(times_base))),
    }
    # this VM's run-to-run spread is large (another tenant's load): slowest and fastest run beside the median
    out["M_points_per_s_slowest_fastest"] = [n / max(times) / 1e6, n / min(times) / 1e6]
    out["compiler_options"] = dict(flatport.COMPILER_OPTIONS)
    out["pattern flatport.jit, jax arrays: M_points_per_s"] = n / t_jit / 1e6
    out["pattern jax.jit (XLA default options), jax arrays: M_points_per_s"] = n / t_default / 1e6
    out["speedup_of_compile_options"] = t_default / t_jit
    out["max_px_difference_to_xla_default_options"] = float(
        jnp.nanmax(jnp.abs(fn(pts[:200_000]) - fn_default(pts[:200_000])))
    )
    log(
        f"  RefractiveCamera.project: {out['M_points_per_s']:.1f} M points/s public "
        f"({n / t_jit / 1e6:.1f} flatport.jit, {n / t_default / 1e6:.1f} with XLA's default compile options)"
    )
    # The cheapest setting that meets a pixel tolerance over this image (flatport.iterations_for_camera),
    # checked against the default here.
    for tol_px in (1e-9, 1e-6):
        k = flatport.iterations_for_camera(cam, tol_px, (1280, 960))
        cam_k = flatport.RefractiveCamera(K, DIST, port, iterations=k)
        tk = median_time(lambda c=cam_k: np.asarray(c.project(pts_np)), repeats=repeats)
        err = float(np.nanmax(np.abs(cam_k.project(pts_np[:200_000]) - cam.project(pts_np[:200_000]))))
        out[f"tol_{tol_px:g}px"] = {
            "iterations": k,
            "M_points_per_s": n / tk / 1e6,
            "max_px_difference_to_default": err,
        }
        log(
            f"  project at tol {tol_px:g} px: {k} steps, {n / tk / 1e6:.1f} M points/s, max diff {err:.2g} px"
        )
    if aquacal_python:
        from .aquacal import aquacal_available, run_aquacal

        if aquacal_available(aquacal_python):
            sub = np.asarray(pts[:n_aquacal])
            res = run_aquacal(
                "project",
                {
                    "K": K,
                    "dist": DIST,
                    "R_cam_from_world": np.eye(3),
                    "t_cam_from_world": np.zeros(3),
                    "port_n": np.asarray(port.normal),
                    "port_d": 0.05,
                    "ratio": 1.333,
                    "points": sub,
                    "repeats": 3,
                },
                python=aquacal_python,
                env={"OPENCV_IPP": "disabled"},
            )
            ours = np.asarray(cam.project(sub))
            diff = np.linalg.norm(res["pixels"] - ours, axis=1)
            out["aquacal"] = {
                "N": n_aquacal,
                "points_per_second": res["points_per_second"],
                "ns_per_point": 1e9 / res["points_per_second"],
                "max_px_difference_to_flatport": float(np.nanmax(diff)),
                "median_px_difference_to_flatport": float(np.nanmedian(diff)),
                "speed_ratio_flatport_over_aquacal": out["M_points_per_s"] * 1e6 / res["points_per_second"],
            }
            log(f"  AquaCal refractive_project_batch: {res['points_per_second']:.3g} points/s")
    return out


def pinhole_cost(n_grid=(33, 25), depths=(1.0, 2.0, 3.0)):
    """Pixel error of ignoring the port (plain pinhole) and of the paraxial 'pinhole in water' (f * r), across
    the image, for points at 1-3 m behind a 5 cm port: the reason the refractive model exists."""
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333)
    cam = flatport.RefractiveCamera(K, DIST, port)
    air = flatport.RefractiveCamera(K, DIST, flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.0))
    Kw = K.copy()
    Kw[0, 0] *= 1.333
    Kw[1, 1] *= 1.333
    water = flatport.RefractiveCamera(Kw, DIST, flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.0))
    u, v = np.meshgrid(np.linspace(0, 1279, n_grid[0]), np.linspace(0, 959, n_grid[1]))
    pix = np.c_[u.ravel(), v.ravel()]
    o, d, ok = cam.backproject_with_mask(pix)
    radius = np.hypot(pix[:, 0] - K[0, 2], pix[:, 1] - K[1, 2])
    rows = []
    for depth in depths:
        s = (depth - np.asarray(o[:, 2])) / np.asarray(d[:, 2])
        pts = np.asarray(o) + s[:, None] * np.asarray(d)
        for name, model in (("pinhole (port ignored)", air), ("pinhole in water (f x r)", water)):
            err = np.linalg.norm(np.asarray(model.project(pts)) - pix, axis=1)
            rows.append(
                {
                    "model": name,
                    "depth_m": depth,
                    "median_px": float(np.nanmedian(err)),
                    "max_px": float(np.nanmax(err)),
                    "px_at_image_corner": float(err[np.argmax(radius)]),
                    "px_at_half_radius": float(err[np.argmin(np.abs(radius - radius.max() / 2))]),
                }
            )
    return rows
