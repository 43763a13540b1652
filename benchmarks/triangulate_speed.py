"""Triangulation speed for the triangulation bench: pairs per second at N = 1M of the midpoint (with and
without reprojection errors) and the refined method, lens-free, distorted and through a glass port, on one CPU
device (cases interleaved run by run) and sharded over one host device per core (in a subprocess:
XLA_FLAGS=--xla_force_host_platform_device_count must be set before JAX starts); flatport.COMPILER_OPTIONS
against XLA's defaults.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from flatport import reconstruct
from flatport.data_synth.rig import stereo_rig, stereo_scene_points

from . import _common

SIGMA = 0.2  # pixel noise [px] of every triangulation bench scene


def _speed_inputs(n):
    rig = stereo_rig(baseline=0.2, dist_left=None, dist_right=None)
    sp = stereo_scene_points(rig, 4096, depth=(0.5, 8.0), seed=11, noise_px=SIGMA)
    reps = -(-n // 4096)
    return rig, np.tile(sp.pixels_left, (reps, 1))[:n], np.tile(sp.pixels_right, (reps, 1))[:n]


def _glass_rig():
    """The speed rig's ports with a 10 mm glass window (n = 1.49) as a slab, lens-free."""
    import flatport

    base = stereo_rig(baseline=0.2, dist_left=None, dist_right=None)
    glass = lambda p: flatport.FlatPort(p.normal, p.distance, p.ratio, layers=((0.01, 1.49),))
    return stereo_rig(
        baseline=0.2,
        dist_left=None,
        dist_right=None,
        port_left=glass(base.left.port),
        port_right=glass(base.right.port),
    )


def _timings(n, repeats, devices=None):
    """pairs/s of midpoint (with and without reprojection errors) and refined; lens-free, distorted and a
    glass port; medians of `repeats` interleaved runs."""
    import jax

    rig0, uv_l, uv_r = _speed_inputs(n)
    distorted = stereo_rig(baseline=0.2)
    glass = _glass_rig()
    out = {}
    cases = [
        ("midpoint_no_errors", rig0, dict(reprojection=False)),
        ("midpoint", rig0, {}),
        ("refined", rig0, dict(method="refined", sigma_px=SIGMA)),
        ("midpoint_distorted", distorted, {}),
        ("refined_distorted", distorted, dict(method="refined", sigma_px=SIGMA)),
        # a housing with a 10 mm glass window modelled as a slab (same pixels: the rays differ a little)
        ("midpoint_no_errors_glass_port", glass, dict(reprojection=False)),
        ("refined_glass_port", glass, dict(method="refined", sigma_px=SIGMA)),
    ]
    fns, cpu = [], {name: [] for name, _, _ in cases}
    for name, rig, kw in cases:
        if devices is not None:
            kw = dict(kw, devices=devices)

        def fn(rig=rig, kw=kw, name=name):
            c0 = time.process_time()
            # the public call, numpy in; np.asarray of every output is what a numpy caller does next
            res = reconstruct.triangulate(rig, uv_l, uv_r, **kw)
            [np.asarray(a) for a in jax.block_until_ready(res) if a is not None]
            cpu[name].append(time.process_time() - c0)

        # each case's streaming baseline, just before it: numpy hypot over the same pixel array
        fns += [lambda: np.hypot(uv_l[:, 0], uv_l[:, 1]), fn]
    # interleaved, run by run: a slow spell of the shared VM hits every case alike (run in sequence, one
    # bench run measured the same kernel at 6.7 and 13 M pairs/s as two cases)
    walls = _common.interleaved_times(fns, repeats=repeats, warmup=1)
    for k, (name, _, _) in enumerate(cases):
        base, w = np.array(walls[2 * k]), np.array(walls[2 * k + 1])
        wall = float(np.median(w))
        # cpu[name][0] is the warm-up call (compilation included)
        out[name] = dict(
            pairs_per_s=n / wall,
            wall_s=wall,
            cpu_s_per_run=float(np.median(cpu[name][1:])),
            hypot_baseline_M_per_s=n / float(np.median(base)) / 1e6,
            ratio_to_hypot=float(np.median(w / base)),
        )
    if devices is None:
        out["compile_options"] = _compile_option_ratios(rig0, uv_l, uv_r, n, repeats)
    return out


def _compile_option_ratios(rig, uv_l, uv_r, n, repeats):
    """Midpoint and refined with flatport.COMPILER_OPTIONS against XLA's defaults, interleaved run by run."""
    import jax

    from flatport.reconstruct import _triangulate as T

    ours, plain = T._batch_jit, jax.jit(T._batch_call, static_argnums=T.BATCH_STATIC)

    def timed(batch, kw):
        def fn():
            T._batch_jit = batch
            try:
                jax.block_until_ready(reconstruct.triangulate(rig, uv_l, uv_r, **kw))
            finally:
                T._batch_jit = ours

        return fn

    res = {}
    for name, kw in (
        ("midpoint_no_errors", dict(reprojection=False)),
        ("refined", dict(method="refined", sigma_px=SIGMA)),
    ):
        t_ours, t_plain = _common.interleaved_times(
            [timed(ours, kw), timed(plain, kw)], repeats=max(repeats, 7)
        )
        res[name] = dict(
            pairs_per_s=n / float(np.median(t_ours)),
            xla_default_pairs_per_s=n / float(np.median(t_plain)),
            speedup=float(np.median(t_plain) / np.median(t_ours)),
        )
    return res


def _sharded_timings(n, repeats, n_devices):
    code = (
        "import json,jax,sys; from benchmarks.triangulate_speed import _timings; "
        f"print('JSON'+json.dumps(_timings({n},{repeats},jax.devices())))"
    )
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}")
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root)
    line = [x for x in r.stdout.splitlines() if x.startswith("JSON")]
    return json.loads(line[0][4:]) if line else {"error": r.stderr[-2000:]}
