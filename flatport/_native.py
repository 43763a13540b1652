"""The native (C++) kernels of the public calls on numpy rows, and when they run.

`refrax_2d` with one port, `RefractiveCamera.project` and `.backproject` (one interface) on numpy input run
one fused C++ loop over the rows (flatport/_native.cpp, built by pip as an optional extension) on all cores,
instead of XLA:CPU's kernel-per-solver-step. The loops write the JAX kernels' IEEE operations in the same
order, for the common case; rows outside it (the native kernel flags them: non-finite input, closed-form
branches of the refrax, points beyond the fast projection's range, undistortions that did not converge) are
recomputed by the JAX kernels, which stay the reference and run everything else: jax arrays, traced calls,
other methods, layered ports.

Inside a jax trace (jit, vmap, grad) numpy input is a constant, and the callers still stage the JAX kernels
into the trace as before: their pass over the flagged rows always runs (on one padded block when no row is
flagged), returns tracers there (`_blocks.map_row_blocks` checks with `jax.core.Tracer`), and the caller then
makes its one staged call; the native rows computed while tracing are dropped.

`AVAILABLE`: the extension was built and imported. `ENABLED`: the public calls use it (AVAILABLE, and the
environment variable FLATPORT_NATIVE is not "0"/"off"); tests switch it to compare both paths.
"""

import concurrent.futures
import os

import numpy as np

try:
    from . import _native_kernels as _kernels
except ImportError:  # not built (no compiler at install time): the JAX kernels run
    _kernels = None

AVAILABLE = _kernels is not None
ENABLED = AVAILABLE and os.environ.get("FLATPORT_NATIVE", "1").strip().lower() not in (
    "0",
    "off",
    "false",
    "no",
)

# Rows per task: large enough that a task's overhead (~20 us) is noise, small enough that a core slowed by
# another process leaves little of the work waiting on it.
TASK_ROWS = 1 << 17

_pool = None


def native_kernels_enabled() -> bool:
    """Whether the public calls use the native kernels now (`ENABLED`, read at each call)."""
    return ENABLED


def threads():
    """Worker threads: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _run(n, task):
    """task(lo, hi) over [0, n) in row ranges, on `threads()` threads (the kernels release the GIL)."""
    global _pool
    workers = threads()
    if workers == 1 or n <= TASK_ROWS:
        task(0, n)
        return
    if _pool is None:
        _pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="flatport-native")
    bounds = list(range(0, n, TASK_ROWS)) + [n]
    list(_pool.map(lambda k: task(bounds[k], bounds[k + 1]), range(len(bounds) - 1)))


def _rows(a):
    return np.ascontiguousarray(a, np.float64)


def refrax(e, r, dense, iterations, sx, sy, with_u):
    """(y, u or None, flag) over 1-D float64 rows sx, sy for one port (e > 0, r > 0, r != 1); flag[i]: row i
    needs the JAX kernel (its y, u here are not to be used)."""
    sx, sy = _rows(sx), _rows(sy)
    n = sx.shape[0]
    if dense:
        A, B = r * r, (r - 1.0) * (r + 1.0)
    else:
        A, B = 1.0, (1.0 - r) * (1.0 + r)
    params = np.array(
        [
            e,
            r,
            A,
            B,
            1.0 / np.sqrt(A),
            1.0 / np.sqrt(B),
            np.sqrt(A),
            np.sqrt(B),
            np.sqrt(B / A),
            1e16,  # _refrax2d._SATURATED
            2.0**-27,  # _refrax2d._PARAXIAL_Z
            1.0 if dense else 0.0,
            float(iterations),
        ],
        np.float64,
    )
    y = np.empty(n)
    u = np.empty(n) if with_u else None
    flag = np.empty(n, np.uint8)
    _run(
        n,
        lambda lo, hi: _kernels.refrax(
            sx[lo:hi], sy[lo:hi], y[lo:hi], None if u is None else u[lo:hi], flag[lo:hi], params
        ),
    )
    return y, u, flag


def project(points, uv_params, with_mask):
    """(uv (N, 2), mask or None, flag) of (N, 3) float64 points; uv_params from `project_params`."""
    points = _rows(points)
    n = points.shape[0]
    uv = np.empty((n, 2))
    mask = np.empty(n, np.bool_) if with_mask else None
    flag = np.empty(n, np.uint8)
    mview = None if mask is None else mask.view(np.uint8)
    _run(
        n,
        lambda lo, hi: _kernels.project(
            points[lo:hi], uv[lo:hi], None if mview is None else mview[lo:hi], flag[lo:hi], uv_params
        ),
    )
    return uv, mask, flag


def backproject(pixels, params, with_mask):
    """(origins (N, 3), directions (N, 3), mask or None, flag) of (N, 2) float64 pixels."""
    pixels = _rows(pixels)
    n = pixels.shape[0]
    origin, direction = np.empty((n, 3)), np.empty((n, 3))
    mask = np.empty(n, np.bool_) if with_mask else None
    flag = np.empty(n, np.uint8)
    mview = None if mask is None else mask.view(np.uint8)
    _run(
        n,
        lambda lo, hi: _kernels.backproject(
            pixels[lo:hi],
            origin[lo:hi],
            direction[lo:hi],
            None if mview is None else mview[lo:hi],
            flag[lo:hi],
            params,
        ),
    )
    return origin, direction, mask, flag
