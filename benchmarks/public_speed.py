"""The speed a user gets: every row calls the public function as the README shows it, numpy in and numpy out.

Rows run interleaved, round by round (a slow spell of the shared VM hits every row alike), and each row
carries its own streaming baseline from the same round: numpy.hypot over the same input arrays (one read of
the input, one write), timed just before the call. `ratio_to_hypot` is the median over rounds of
call time / baseline time: on a quiet machine and a loaded one alike it says how many streaming passes the call
costs. Other call patterns (a flatport.jit wrapper with the port as compile-time constants, device-resident
jax arrays in and out) are their own rows, labelled in `pattern`, never the headline. `path` says which
kernels ran: "native" (flatport/_native.cpp: refrax_2d with one port, project / backproject with one
interface, numpy rows) or "JAX" (XLA:CPU).
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport import _native, reconstruct
from flatport.data_synth.rig import stereo_rig, stereo_scene_points

# The issue-13 targets at N = 4M (points or pairs per second, numpy in and out, this machine).
TARGETS = {
    "refrax_2d": 80e6,
    "project (k1, k2 distortion)": 30e6,
    "backproject (k1, k2 distortion)": 20e6,
    "triangulate midpoint, points only, lens-free": 20e6,
    "triangulate midpoint, points only, distorted": 10e6,
    "triangulate refined, distorted": 2e6,
}
# The calls that run flatport/_native.cpp on numpy rows where it is built (flatport._native.ENABLED).
NATIVE_CALLS = ("refrax_2d", "project (k1, k2 distortion)", "backproject (k1, k2 distortion)")
K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])


def _scene(n, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.uniform(1.0, 3.0, n)
    return np.c_[rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.45, 0.45, n) * z, z]


def _pairs(rig, n):
    sp = stereo_scene_points(rig, 4096, depth=(0.5, 8.0), seed=11, noise_px=0.2)
    reps = -(-n // 4096)
    return np.tile(sp.pixels_left, (reps, 1))[:n], np.tile(sp.pixels_right, (reps, 1))[:n]


def _numpy_out(tree):
    """What a user's numpy code does with a result: np.asarray of every array (free for numpy results)."""
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def cases(n):
    """(name, pattern, call, baseline arrays, what the README shows) for every row."""
    pts = _scene(n)
    sx, sy = pts[:, 2] - 0.05, np.hypot(pts[:, 0], pts[:, 1])
    port = flatport.FlatPort([np.sin(np.radians(1.0)), 0.0, np.cos(np.radians(1.0))], 0.05, 1.333)
    cam = flatport.RefractiveCamera(K, DIST, port)
    uv = cam.project(pts)
    lens_free = stereo_rig(baseline=0.2, dist_left=None, dist_right=None)
    distorted = stereo_rig(baseline=0.2)
    ul0, ur0 = _pairs(lens_free, n)
    uld, urd = _pairs(distorted, n)
    tri = reconstruct.triangulate
    jit_refrax = flatport.jit(lambda a, b: flatport.refrax_2d(0.05, 1.333, a, b))
    jit_project = flatport.jit(lambda p: cam.project(p))
    dev = {k: jnp.asarray(v) for k, v in dict(sx=sx, sy=sy, pts=pts, uv=uv).items()}
    block = jax.block_until_ready
    public = "public call, numpy in/out"
    return [
        (
            "refrax_2d",
            public,
            lambda: _numpy_out(flatport.refrax_2d(0.05, 1.333, sx, sy)),
            (sx, sy),
            "flatport.refrax_2d(0.05, 1.333, sx, sy)",
        ),
        (
            "project (k1, k2 distortion)",
            public,
            lambda: _numpy_out(cam.project(pts)),
            (pts[:, 0], pts[:, 1]),
            "cam.project(points)",
        ),
        (
            "backproject (k1, k2 distortion)",
            public,
            lambda: _numpy_out(cam.backproject(uv)),
            (uv[:, 0], uv[:, 1]),
            "cam.backproject(pixels)",
        ),
        (
            "triangulate midpoint, points only, lens-free",
            public,
            lambda: _numpy_out(tri(lens_free, ul0, ur0, method="midpoint", reprojection=False)),
            (ul0[:, 0], ul0[:, 1]),
            'reconstruct.triangulate(rig, uv_l, uv_r, method="midpoint", reprojection=False)',
        ),
        (
            "triangulate midpoint, points only, distorted",
            public,
            lambda: _numpy_out(tri(distorted, uld, urd, method="midpoint", reprojection=False)),
            (uld[:, 0], uld[:, 1]),
            'reconstruct.triangulate(rig, uv_l, uv_r, method="midpoint", reprojection=False)',
        ),
        (
            "triangulate midpoint with reprojection errors, distorted",
            public,
            lambda: _numpy_out(tri(distorted, uld, urd, method="midpoint")),
            (uld[:, 0], uld[:, 1]),
            'reconstruct.triangulate(rig, uv_l, uv_r, method="midpoint")',
        ),
        (
            "triangulate refined, distorted",
            public,
            lambda: _numpy_out(tri(distorted, uld, urd, method="refined", sigma_px=0.2)),
            (uld[:, 0], uld[:, 1]),
            'reconstruct.triangulate(rig, uv_l, uv_r, method="refined", sigma_px=0.2)',
        ),
        (
            "triangulate refined, lens-free",
            public,
            lambda: _numpy_out(tri(lens_free, ul0, ur0, method="refined", sigma_px=0.2)),
            (ul0[:, 0], ul0[:, 1]),
            'reconstruct.triangulate(rig, uv_l, uv_r, method="refined", sigma_px=0.2)',
        ),
        # other patterns, labelled: not what the README's headline shows
        (
            "refrax_2d",
            "flatport.jit wrapper, port as constants, numpy in/out",
            lambda: _numpy_out(jit_refrax(sx, sy)),
            (sx, sy),
            None,
        ),
        (
            "refrax_2d",
            "device-resident jax arrays in and out",
            lambda: block(flatport.refrax_2d(0.05, 1.333, dev["sx"], dev["sy"])),
            (sx, sy),
            None,
        ),
        (
            "project (k1, k2 distortion)",
            "flatport.jit wrapper, camera as constants, numpy in/out",
            lambda: _numpy_out(jit_project(pts)),
            (pts[:, 0], pts[:, 1]),
            None,
        ),
        (
            "project (k1, k2 distortion)",
            "device-resident jax arrays in and out",
            lambda: block(cam.project(dev["pts"])),
            (pts[:, 0], pts[:, 1]),
            None,
        ),
        (
            "backproject (k1, k2 distortion)",
            "device-resident jax arrays in and out",
            lambda: block(cam.backproject(dev["uv"])),
            (uv[:, 0], uv[:, 1]),
            None,
        ),
    ]


def run_public_speed(out_dir=None, quick=False):
    n = 1 << 18 if quick else 4_000_000
    rounds = 3 if quick else 5
    rows = cases(n)
    for _, _, fn, _, _ in rows:  # warm-up: compilation
        fn()
    t_call = [[] for _ in rows]
    t_base = [[] for _ in rows]
    for _ in range(rounds):
        for k, (_, _, fn, base, _) in enumerate(rows):
            t0 = time.perf_counter()
            np.hypot(*base)
            t1 = time.perf_counter()
            fn()
            t2 = time.perf_counter()
            t_base[k].append(t1 - t0)
            t_call[k].append(t2 - t1)
    out = []
    for (name, pattern, _, _, readme), tc, tb in zip(rows, t_call, t_base, strict=True):
        tc, tb = np.array(tc), np.array(tb)
        rate = n / float(np.median(tc))
        native_call = name in NATIVE_CALLS and pattern.endswith("numpy in/out") and "jit" not in pattern
        row = {
            "call": name,
            "pattern": pattern,
            "path": "native" if (_native.ENABLED and native_call) else "JAX",
            "N": n,
            "M_per_s": rate / 1e6,
            "M_per_s_runs": [round(float(n / t / 1e6), 2) for t in tc],
            "hypot_baseline_M_per_s": n / float(np.median(tb)) / 1e6,
            "ratio_to_hypot": float(np.median(tc / tb)),
        }
        if readme is not None and name in TARGETS:
            row["target_M_per_s"] = TARGETS[name] / 1e6
            row["met"] = bool(rate >= TARGETS[name])
        row["as_written"] = readme or ""
        out.append(row)
    return out
