"""Stress families for 2D refrax solvers, in the paper's frame (eye E = (e, 0), line x = 0, S = (s_x, s_y)).

Lengths in metres, r = n_point_side / n_eye_side. Every family mixes signs: the refrax has the sign of s_y and
ignores the sign of s_x (s_x < 0 is the side opposite the eye, the physical one; s_x > 0 is legal for eq. 5).
Log-uniform draws are written 10^U(a, b).

Families (each n points, float64, deterministic for a given (n, seed)):
  typical            e = 10^U(-3, log10 0.2), r = U(1.2, 1.4), |S| = 10^U(-1, 1), angle of S uniform in [0, 2pi).
  r_near_one         as typical, but r = 1 exactly (10%) or r = 1 ± 10^U(-15, -3) (sign random).
  sy_to_zero         as typical, but s_y = ±10^U(-14, -1) |s_x|, and s_y = 0 exactly (10%).
  sx_to_zero         as typical, but s_x = ±10^U(-14, -1) |s_y|, and s_x = 0 exactly (10%); a quarter of the
                     points use r = U(0.7, 0.95) (eye in water), where s_x -> 0 is a different limit.
  near_critical_far  |S|/e = 10^U(2, 6), r = U(1.2, 1.4); the direction of S from the origin makes the angle
                     theta_c + delta with the line's normal, theta_c = arcsin(1/r) (the critical direction, where
                     the eye-side ray turns grazing), delta = ±10^U(-7, -0.5) clipped below 90 degrees. Points with
                     delta > 0 (s_y/|s_x| beyond tan theta_c, large) are seen only by near-grazing eye rays.
  far                |S| = 1e6 e 10^U(-0.5, 0.5), any angle; e and r as typical.
  tiny_e             e = 10^U(-12, -6) and e = 0 exactly (5%); r and S as typical.
  r_below_one        r = U(0.7, 0.95) (eye in water looking out into air); e and S as typical.
"""

import numpy as np

__all__ = ["FAMILIES", "stress_families"]

FAMILIES = (
    "typical",
    "r_near_one",
    "sy_to_zero",
    "sx_to_zero",
    "near_critical_far",
    "far",
    "tiny_e",
    "r_below_one",
)


def _logu(rng, a, b, n):
    return 10.0 ** rng.uniform(a, b, n)


def _signs(rng, n):
    return np.where(rng.random(n) < 0.5, -1.0, 1.0)


def _typical(rng, n):
    e = _logu(rng, -3.0, np.log10(0.2), n)
    r = rng.uniform(1.2, 1.4, n)
    rho = _logu(rng, -1.0, 1.0, n)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    return e, r, rho * np.cos(phi), rho * np.sin(phi)


def _exact_fraction(rng, n, frac):
    """Boolean mask selecting ceil(frac n) random points (so at least one)."""
    k = int(np.ceil(frac * n))
    mask = np.zeros(n, dtype=bool)
    mask[rng.choice(n, size=k, replace=False)] = True
    return mask


def stress_families(n=2000, seed=0):
    """Seeded stress families: dict name -> dict(e, r, sx, sy) of float64 arrays of shape (n,).

    Each family uses its own child generator (seed, index), so families do not shift when one changes.
    """
    if int(n) < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    n = int(n)
    seq = np.random.SeedSequence(seed)
    rngs = dict(zip(FAMILIES, (np.random.default_rng(s) for s in seq.spawn(len(FAMILIES))), strict=True))
    out = {}

    e, r, sx, sy = _typical(rngs["typical"], n)
    out["typical"] = dict(e=e, r=r, sx=sx, sy=sy)

    rng = rngs["r_near_one"]
    e, r, sx, sy = _typical(rng, n)
    r = 1.0 + _signs(rng, n) * _logu(rng, -15.0, -3.0, n)
    r[_exact_fraction(rng, n, 0.1)] = 1.0
    out["r_near_one"] = dict(e=e, r=r, sx=sx, sy=sy)

    rng = rngs["sy_to_zero"]
    e, r, sx, sy = _typical(rng, n)
    sy = _signs(rng, n) * _logu(rng, -14.0, -1.0, n) * np.abs(sx)
    sy[_exact_fraction(rng, n, 0.1)] = 0.0
    out["sy_to_zero"] = dict(e=e, r=r, sx=sx, sy=sy)

    rng = rngs["sx_to_zero"]
    e, r, sx, sy = _typical(rng, n)
    sx = _signs(rng, n) * _logu(rng, -14.0, -1.0, n) * np.abs(sy)
    sx[_exact_fraction(rng, n, 0.1)] = 0.0
    water = _exact_fraction(rng, n, 0.25)
    r[water] = rng.uniform(0.7, 0.95, water.sum())
    out["sx_to_zero"] = dict(e=e, r=r, sx=sx, sy=sy)

    rng = rngs["near_critical_far"]
    e = _logu(rng, -3.0, np.log10(0.2), n)
    r = rng.uniform(1.2, 1.4, n)
    rho = e * _logu(rng, 2.0, 6.0, n)
    delta = _signs(rng, n) * _logu(rng, -7.0, -0.5, n)
    theta = np.minimum(np.arcsin(1.0 / r) + delta, np.pi / 2 - 1e-9)
    sx = -_signs(rng, n) * rho * np.cos(theta)  # mostly irrelevant sign, both kept
    sy = _signs(rng, n) * rho * np.sin(theta)
    out["near_critical_far"] = dict(e=e, r=r, sx=sx, sy=sy)

    rng = rngs["far"]
    e, r, _, _ = _typical(rng, n)
    rho = 1e6 * e * _logu(rng, -0.5, 0.5, n)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    out["far"] = dict(e=e, r=r, sx=rho * np.cos(phi), sy=rho * np.sin(phi))

    rng = rngs["tiny_e"]
    _, r, sx, sy = _typical(rng, n)
    e = _logu(rng, -12.0, -6.0, n)
    e[_exact_fraction(rng, n, 0.05)] = 0.0
    out["tiny_e"] = dict(e=e, r=r, sx=sx, sy=sy)

    rng = rngs["r_below_one"]
    e, _, sx, sy = _typical(rng, n)
    r = rng.uniform(0.7, 0.95, n)
    out["r_below_one"] = dict(e=e, r=r, sx=sx, sy=sy)

    return {
        k: {c: np.ascontiguousarray(v, dtype=np.float64) for c, v in fam.items()} for k, fam in out.items()
    }
