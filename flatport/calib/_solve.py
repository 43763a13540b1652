"""Levenberg–Marquardt (Optimistix) on the residuals of `_params`, and their exact Jacobians (JAX).

Module-level jitted callables, so each problem shape compiles once per process; nested models differ only in
the (traced) mask and reuse the compiled code.
"""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from flatport import _config  # noqa: F401

from ._params import mono_residuals, stereo_residuals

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


def _make_solver(tol):
    # Tolerances enter as traced scalars, so tight and loose solves share one compilation. The damped step
    # is solved by Cholesky on the normal equations: about 3x cheaper per step than lineax's default QR of
    # the stacked [J; sqrt(lambda) I] (bench: calibration), and the damping keeps the system positive
    # definite even with the zero columns of held parameters.
    solver = optx.LevenbergMarquardt(rtol=tol[0], atol=tol[1], linear_solver=lx.Normal(lx.Cholesky()))
    # Grow the step size (shrink the damping) once the cost falls by 3/4 of the predicted reduction, not
    # optimistix's 0.99, which kept LM damped for ~10 steps after every start.
    return eqx.tree_at(lambda s: s.search, solver, optx.ClassicalTrustRegion(high_cutoff=GROW_RATIO))


@jax.jit
def _solve_mono(y0, args, tol):
    sol = optx.least_squares(
        mono_residuals, _make_solver(tol), y0, args=args, throw=False, max_steps=MAX_STEPS
    )
    return sol.value, sol.result._value, sol.stats["num_steps"]


@jax.jit
def _solve_stereo(y0, args, tol):
    sol = optx.least_squares(
        stereo_residuals, _make_solver(tol), y0, args=args, throw=False, max_steps=MAX_STEPS
    )
    return sol.value, sol.result._value, sol.stats["num_steps"]


mono_jacobian = jax.jit(jax.jacfwd(mono_residuals))
stereo_jacobian = jax.jit(jax.jacfwd(stereo_residuals))
mono_residuals_jit = jax.jit(mono_residuals)
stereo_residuals_jit = jax.jit(stereo_residuals)

_SUCCESS = int(optx.RESULTS.successful._value)


class Fit:
    """Outcome of one LM run: y (full vector, held entries at their y0 value), residuals, result code."""

    def __init__(self, y, residuals, code, steps, seconds):
        self.y = y
        self.residuals = residuals
        self.code = code
        self.steps = steps
        self.seconds = seconds

    @property
    def success(self):
        return self.code == _SUCCESS

    @property
    def ssr(self):
        return float(self.residuals @ self.residuals)

    @property
    def result_name(self):
        return "successful" if self.success else f"optimistix RESULTS code {self.code}"


def run_lm(kind, y0, args, loose=False):
    """Solve with y0 as start and as the value of held entries; kind 'mono' or 'stereo'."""
    solve, res = (
        (_solve_mono, mono_residuals_jit) if kind == "mono" else (_solve_stereo, stereo_residuals_jit)
    )
    t0 = time.perf_counter()
    y0 = jnp.asarray(y0)
    args = (y0, *args[1:])
    tol = jnp.array([LOOSE_RTOL, LOOSE_ATOL] if loose else [RTOL, ATOL])
    y, code, steps = solve(y0, args, tol)
    y = np.asarray(jnp.where(args[1], y, y0))
    r = np.asarray(res(jnp.asarray(y), args))
    return Fit(y, r, int(code), int(steps), time.perf_counter() - t0)


def jacobian(kind, y, args):
    """(n_residuals, n_params) exact Jacobian at y (held columns are zero)."""
    jac = mono_jacobian if kind == "mono" else stereo_jacobian
    return np.asarray(jac(jnp.asarray(y), args))
