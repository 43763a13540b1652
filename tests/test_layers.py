"""Layered ports are as exact as the single interface: a 50-digit reference for the ray-parameter equation."""

import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest

import flatport
from flatport._port import lateral_fractions, port_frame
from tests import tolerances as tol

mp.mp.dps = 50


def _reference_offsets(lengths, indices, rho):
    """Lateral travel in each medium, and its relative condition number, at 50 digits.

    Solves sum_j L_j p / sqrt(n_j^2 - p^2) = rho for the ray invariant p = n_j sin(theta_j) in
    [0, min n_j), by bisection then a bracketing (Anderson-Bjorck) solve; kappa_j = sum_k |x_k d ln(l_j) / d x_k| over all inputs x_k.
    """
    L = [mp.mpf(float(v)) for v in lengths]
    n = [mp.mpf(float(v)) for v in indices]
    rho = mp.mpf(float(rho))

    def solve(L, n, rho):
        pmax = min(n)

        def f(p):
            return sum(Lj * p / mp.sqrt(nj * nj - p * p) for Lj, nj in zip(L, n, strict=True)) - rho

        lo, hi = mp.mpf(0), pmax
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
        p = mp.findroot(f, (lo, hi), solver="anderson", tol=mp.mpf(10) ** -90)
        return [Lj * p / mp.sqrt(nj * nj - p * p) for Lj, nj in zip(L, n, strict=True)]

    base = solve(L, n, rho)
    kappa = [mp.mpf(0)] * len(L)
    h = mp.mpf(10) ** -20
    inputs = [("L", k) for k in range(len(L))] + [("n", k) for k in range(len(n))] + [("rho", 0)]
    for kind, k in inputs:
        L2, n2, r2 = list(L), list(n), rho
        if kind == "L":
            L2[k] *= 1 + h
        elif kind == "n":
            n2[k] *= 1 + h
        else:
            r2 *= 1 + h
        pert = solve(L2, n2, r2)
        for j in range(len(L)):
            kappa[j] += abs((pert[j] - base[j]) / (base[j] * h))
    return [float(b) for b in base], [max(1.0, float(k)) for k in kappa]


PORTS = [
    ("glass_window", 1.333, ((0.012, 1.49),)),
    ("tank_from_air", 1.0, ((0.3, 1.333),)),
    ("two_slabs", 1.34, ((0.01, 1.49), (0.02, 1.6))),
    ("camera_in_water_looking_out", 0.75, ((0.01, 1.12),)),
]


@pytest.mark.parametrize("name, ratio, layers", PORTS, ids=[p[0] for p in PORTS])
def test_layered_offsets_within_kappa_eps(name, ratio, layers):
    rng = np.random.default_rng(11)
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.05, ratio, layers=layers)
    n_pts = 60
    depth = 10 ** rng.uniform(-3, 2, n_pts)  # beyond the last interface
    rho = 10 ** rng.uniform(-3, 2.5, n_pts) * rng.choice([1.0, 0.01, 1e-5], n_pts)
    pts = np.c_[rho, np.zeros(n_pts), float(port.far_distance) + depth]
    # Each medium's share directly (differences of the path's crossings would cancel digits).
    h, rho_c, _ = port_frame(jnp.asarray(pts), port)
    lateral = np.stack([np.asarray(f) for f in lateral_fractions(h, rho_c, port)], axis=1) * rho[:, None]
    lengths_of = [0.05, *[t for t, _ in layers]]
    indices = [1.0, *[r for _, r in layers], ratio]
    worst = 0.0
    for i in range(n_pts):
        # the depth the solver sees: (far + depth) - far, rounded; the reference must use the same input
        ref, kappa = _reference_offsets([*lengths_of, float(h[i])], indices, float(rho_c[i]))
        for j in range(len(ref)):
            err = abs(lateral[i, j] - ref[j]) / abs(ref[j])
            worst = max(worst, err / (kappa[j] * tol.EPS))
    assert worst <= tol.REFRAX_KAPPA_EPS, f"worst {worst:.2f} kappa*eps"


def test_slab_of_the_points_medium_is_the_single_interface():
    # Water, then "a slab of water": the same physics as water from the first interface on.
    rng = np.random.default_rng(12)
    pts = np.c_[rng.uniform(-2, 2, (300, 2)), rng.uniform(0.2, 6.0, 300)]
    single = flatport.FlatPort([0.1, -0.05, 1.0], 0.05, 1.333)
    slab = flatport.FlatPort([0.1, -0.05, 1.0], 0.05, 1.333, layers=((0.04, 1.333),))
    a = np.asarray(flatport.refrax(pts, single))
    b = np.asarray(flatport.refrax(pts, slab))
    np.testing.assert_allclose(a, b, rtol=0, atol=4e-16 * np.max(np.abs(pts)))
