"""Levenberg–Marquardt (Optimistix) on the residuals of `_residuals`, and their exact Jacobians (JAX).

Module-level jitted callables, so each problem shape compiles once per process; nested models differ only in
the (traced) mask and reuse the compiled code. The solver works on the flattened `RigParams` (leaf order, see
`_params`): LM's damped normal equations are one dense system over all parameters.
"""

import time
from functools import partial
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree

from flatport._config import kept_executable

from ._blockjac import FrameSchur, compression_basis
from ._params import tree_where_numpy, unflatten
from ._residuals import ResidualArgs, rig_residuals

# Cauchy termination of optimistix (max-norm): every parameter step below atol + rtol |y_j| and every
# residual's change below atol + rtol |r_i|. rtol 1e-8 is far below any parameter's uncertainty and above
# the cost's round-off floor: at 1e-10 LM spent a third of its steps rejecting round-off-sized steps
# (bench: calibration, lm_rtol). atol matters for the residual test, since most residuals are near 0 px:
# 1e-10 px asked each of them to settle to round-off, which took LM 30 % more steps (10 seeds: 1133 vs
# 793), while 1e-6 px (5e-6 of the 0.2 px noise; 1e-6 rad or 1 um in a parameter) moved no port estimate by
# more than 1e-6 of its sigma.
RTOL = 1e-8
ATOL = 1e-6
MAX_STEPS = 200


# Looser tolerances for the coarse search and the restricted fits of the model selection, which only need
# the cost to ~1e-6 relative (the BIC threshold is several sigma^2).
LOOSE_RTOL = 1e-6
LOOSE_ATOL = 1e-6
GROW_RATIO = 0.75


class LMTolerances(NamedTuple):
    """Stopping tolerances of the calibration's Levenberg–Marquardt runs (optimistix's Cauchy test, max-norm
    over parameters and residuals): rtol/atol for the fits that give the estimate, loose_rtol/loose_atol for
    the coarse search and the restricted fits of the model selection. The defaults are the measured choice
    (see the constants above)."""

    rtol: float = RTOL
    atol: float = ATOL
    loose_rtol: float = LOOSE_RTOL
    loose_atol: float = LOOSE_ATOL


def make_solver(tol, n_frames, n_cameras=1):
    """Optimistix's Levenberg–Marquardt with the damped step solved frame by frame (`FrameSchur`), on a flat
    vector [shared entries, (n_frames, 6) board poses] and residuals (n_cameras, n_frames, R)."""
    # Tolerances enter as traced scalars, so tight and loose solves share one compilation. The damped step
    # eliminates the board poses (Schur complement): the damping keeps every block positive definite even
    # with the zero columns of held parameters, and the work grows linearly with the views.
    solver = optx.LevenbergMarquardt(
        rtol=tol[0], atol=tol[1], linear_solver=FrameSchur(n_frames=n_frames, n_cameras=n_cameras)
    )
    # Grow the step size (shrink the damping) once the cost falls by 3/4 of the predicted reduction, not
    # optimistix's 0.99, which kept LM damped for ~10 steps after every start.
    return eqx.tree_at(lambda s: s.search, solver, optx.ClassicalTrustRegion(high_cutoff=GROW_RATIO))


def _flat_residuals(args):
    """(y, args) -> residuals on the flattened parameters, and the flat start y0."""
    y0, unravel = ravel_pytree(args.start)
    # `FrameSchur` reads the flat vector as [shared entries, board poses]: ref_from_board is the last leaf
    assert jax.tree_util.tree_leaves(args.start)[-1] is args.start.ref_from_board
    return (lambda y, a: rig_residuals(unravel(y), a)), y0, unravel


# XLA:CPU's fusion emitters took 1.5-2x longer to compile these programs, and compilation is most of a
# calibration's cold start (rig of 2 cameras: Jacobian 4.4 -> 2.6-3.1 s CPU, same run time within noise).
CALIB_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@partial(jax.jit, compiler_options=CALIB_COMPILER_OPTIONS)
def _solve(args, tol):
    fn, y0, _ = _flat_residuals(args)
    solver = make_solver(tol, args.start.ref_from_board.shape[0], len(args.data.cameras))
    sol = optx.least_squares(fn, solver, y0, args=args, throw=False, max_steps=MAX_STEPS)
    # LM's state holds the residuals and the linearisation at the solution: returning them spares a residual
    # and a Jacobian program (a compilation each) in every calibration. Flat arrays only (the parameters
    # flattened, the result as its code), so that the traced program can be kept (`kept_executable`).
    f_info = sol.state.f_info
    n_frames = args.start.ref_from_board.shape[0]
    compressed = jax.vmap(f_info.jac.mv)(jnp.asarray(compression_basis(y0.shape[0], n_frames))).T
    return sol.value, sol.result._value, sol.stats["num_steps"], f_info.residual, compressed


# A new process loads the compiled solve from the persistent compilation cache without tracing it
_solve_kept = kept_executable(_solve, CALIB_COMPILER_OPTIONS)


def expand_jacobian(compressed, n_frames, n_cameras):
    """The full (N, G + 6 V) Jacobian from its compressed columns (N, G + 6) (`compression_basis`): the shared
    columns as they are, pose component k of frame v in the rows of frame v only (rows (C, V, R), camera-major)."""
    N, width = compressed.shape
    G = width - 6
    J = np.zeros((N, G + 6 * n_frames))
    J[:, :G] = compressed[:, :G]
    frame = (np.arange(N) // (N // (n_cameras * n_frames))) % n_frames
    rows = np.arange(N)
    for k in range(6):
        J[rows, G + 6 * frame + k] = compressed[:, G + k]
    return J


def _with_columns(J, keep):
    """J (N, k) as (N, n) with zero columns where keep (n,) is False (None: J as it is)."""
    if keep is None:
        return J
    out = np.zeros((J.shape[0], keep.size))
    out[:, keep] = J
    return out


@partial(jax.jit, compiler_options=CALIB_COMPILER_OPTIONS)
def _jacobian(params, args):
    fn, _, _ = _flat_residuals(args)
    return jax.jacfwd(fn)(ravel_pytree(params)[0], args)


residuals_jit = jax.jit(rig_residuals, compiler_options=CALIB_COMPILER_OPTIONS)


class Fit:
    """Outcome of one LM run: params (a `RigParams` with numpy leaves; held entries at their start value),
    residuals (flat, weighted), jacobian (n_residuals, n_params) at params (held columns zero), success, the
    solver's message, steps and seconds."""

    def __init__(self, params, residuals, success, message, steps, seconds, jacobian=None):
        self.params = params
        self.residuals = residuals
        self._jacobian = jacobian  # a matrix, or a callable that builds it (on first use)
        self.success = success
        self.message = message
        self.steps = steps
        self.seconds = seconds

    @property
    def jacobian(self):
        if callable(self._jacobian):
            self._jacobian = self._jacobian()
        return self._jacobian

    @property
    def code(self):
        """0 when LM converged, 1 otherwise (`message` says why)."""
        return 0 if self.success else 1

    @property
    def ssr(self):
        return float(self.residuals @ self.residuals)

    @property
    def result_name(self):
        return "successful" if self.success else f"optimistix: {self.message}"


def _without_held_intrinsics(args, may_free_intrinsics=False):
    """args with the intrinsics moved into the data (`RigData.held_intrinsics`) where no camera's is free
    (every calibration without refine_intrinsics), and a bool mask (n,) of the full flat vector's entries the
    solve keeps (None: args as they are). The Jacobian then has no columns for them: the lab rig's 50 went to
    34 and every LM step's forward pass carries that many tangents. may_free_intrinsics: a calibration that
    estimates them (refine_intrinsics) keeps them in every solve, so that it runs one program, not two (its
    first call without a cache took 22.4 CPU s with both, 14.2 with one)."""
    cams = args.start.cameras
    if may_free_intrinsics or any(np.any(np.asarray(c.intrinsics)) for c in args.free.cameras):
        return args, None
    held = tuple(jax.device_put(np.asarray(c.intrinsics, np.float64)) for c in cams)
    empty = lambda tree, like: tuple(  # noqa: E731
        eqx.tree_at(lambda c: c.intrinsics, c, like) for c in tree.cameras
    )
    # (numpy then device_put: jnp.zeros would compile two programs per dtype in every new process)
    start = eqx.tree_at(lambda p: p.cameras, args.start, empty(args.start, jax.device_put(np.zeros(0))))
    free = eqx.tree_at(lambda p: p.cameras, args.free, empty(args.free, jax.device_put(np.zeros(0, bool))))
    keep = [np.full(np.size(x), True) for x in jax.tree_util.tree_leaves(args.start)]
    for i, leaf in enumerate(jax.tree_util.tree_leaves(args.start)):
        if any(leaf is c.intrinsics for c in cams):
            keep[i][:] = False
    data = args.data._replace(held_intrinsics=held)
    return ResidualArgs(start, free, data), np.concatenate(keep)


def run_lm(args: ResidualArgs, loose=False, tolerances=None, may_free_intrinsics=False):
    """Solve from args.start, which also holds the value of every held entry (args.free False).
    tolerances: `LMTolerances` (default: LMTolerances()); may_free_intrinsics: the calibration estimates
    the intrinsics in some solve (`_without_held_intrinsics`)."""
    t0 = time.perf_counter()
    args = jax.device_put(args)  # (jnp.asarray per leaf compiles a copy program per new shape)
    tl = LMTolerances() if tolerances is None else tolerances
    tol = np.array([tl.loose_rtol, tl.loose_atol] if loose else [tl.rtol, tl.atol])
    solved, keep = _without_held_intrinsics(args, may_free_intrinsics)
    y, code, steps, r, J = _solve_kept(solved, tol)
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    if keep is not None:  # the held intrinsics back in their place (their start values)
        full = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(args.start)])
        full[keep] = np.asarray(y)
        y = full
    params = unflatten(args.start, np.asarray(y))
    params = tree_where_numpy(to_np(args.free), params, to_np(args.start))
    code = int(code)
    success = code == int(optx.RESULTS.successful._value)
    message = "" if success else optx.RESULTS._index_to_message[code]
    V, C = int(np.shape(args.start.ref_from_board)[0]), len(args.data.cameras)
    full = lambda: _with_columns(expand_jacobian(np.asarray(J), V, C), keep)  # noqa: E731  (most never need it)
    return Fit(params, np.asarray(r), success, message, int(steps), time.perf_counter() - t0, full)


def jacobian(params, args):
    """(n_residuals, n_params) exact Jacobian at params, columns in flattened order (held columns zero)."""
    args = jax.tree_util.tree_map(jnp.asarray, args)
    return np.asarray(_jacobian(jax.tree_util.tree_map(jnp.asarray, params), args))
