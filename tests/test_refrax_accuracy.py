"""Accuracy of the 2D refrax against the 50-digit mpmath reference, on the stress families.

Tolerances used here (to merge into tests/tolerances.py):
| name            | value  | meaning                                                                         |
|-----------------|--------|---------------------------------------------------------------------------------|
| KAPPA_EPS_MAX   | 4      | default method: max |y - y_ref| / |y_ref| / (kappa_y eps), same for u            |
| SPECIAL_ULP     | 2      | every method at s_y = 0, s_x = 0, e = 0, r = 1: |y - y_ref| <= max(2 ulp(y_ref), |
|                 |        | kappa_y eps |y_ref|); exactly 0 where y_ref = 0; same for u                      |
| RESIDUAL_REL    | 1e-45  | reference: |t'(y)| / (|y|/a + r|u|/b) at 50 digits                            |
| BRENTQ_REL      | 1e-13  | reference vs scipy brentq (float64) on benign points                            |
| BENIGN_KAPPA    | 100    | "benign": kappa_y, kappa_u below this                                           |
| LIMIT_REL       | 1e-12  | closed-form special cases vs the generic solve at a 1e-20 relative perturbation |
| FD_REL          | 1e-12  | implicit dy/dp vs 60-digit central differences (step 1e-25 relative)            |
"""

import mpmath
import numpy as np
import pytest
from scipy.optimize import brentq

import flatport
from flatport.data_synth.refrax_reference import reference_refrax, refrax_mp, relative_error, tprime_mp
from flatport.data_synth.stress import FAMILIES, stress_families
from tests.tolerances import (
    BENIGN_KAPPA,
    BRENTQ_REL,
    FD_REL,
    KAPPA_EPS_MAX,
    LIMIT_REL,
    RESIDUAL_REL,
    SPECIAL_ULP,
)

EPS = np.finfo(np.float64).eps
N_PER_FAMILY = 300
METHODS = ("halley", "closed_form", "newton", "numpy_roots", "bisection")
refrax_2d_yu = flatport.refrax_2d_yu  # a missing export fails the module, it does not skip it


@pytest.fixture(scope="module")
def families():
    return stress_families(N_PER_FAMILY, seed=0)


@pytest.fixture(scope="module")
def references(families):
    return {name: reference_refrax(**fam) for name, fam in families.items()}


def _generic(fam):
    return (fam["e"] > 0) & (fam["r"] != 1) & (fam["sx"] != 0) & (fam["sy"] != 0)


# ----------------------------------------------------------------------------------------------------
# (c) the reference itself


def test_stress_families_deterministic_and_shaped():
    a, b = stress_families(50, seed=3), stress_families(50, seed=3)
    c = stress_families(50, seed=4)
    assert tuple(a) == FAMILIES
    for name in FAMILIES:
        for k in ("e", "r", "sx", "sy"):
            assert a[name][k].shape == (50,) and a[name][k].dtype == np.float64
            np.testing.assert_array_equal(a[name][k], b[name][k])
        assert not np.array_equal(a[name]["sy"], c[name]["sy"])
        assert (a[name]["sx"] < 0).any() and (a[name]["sx"] > 0).any(), name
        assert (a[name]["sy"] < 0).any() and (a[name]["sy"] > 0).any(), name
    assert (a["r_near_one"]["r"] == 1.0).any() and (a["sy_to_zero"]["sy"] == 0).any()
    assert (a["sx_to_zero"]["sx"] == 0).any() and (a["tiny_e"]["e"] == 0).any()
    assert (a["r_below_one"]["r"] < 1).all() and (a["sx_to_zero"]["r"] < 1).any()
    with pytest.raises(ValueError, match="n must be"):
        stress_families(0)


@pytest.mark.parametrize("name", FAMILIES)
def test_reference_valid_and_in_interval(name, families, references):
    fam, ref = families[name], references[name]
    assert ref["ok"].all()
    sy = fam["sy"]
    # Theorem 1: y in [0, s_y] (or [s_y, 0]); u = s_y - y likewise; kappa >= 1 (homogeneity).
    assert (np.abs(ref["y"]) <= np.abs(sy)).all() and (ref["y"] * sy >= 0).all()
    assert (np.abs(ref["u"]) <= np.abs(sy)).all() and (ref["u"] * sy >= 0).all()
    assert (ref["kappa_y"] >= 1 - 1e-12).all() and (ref["kappa_u"] >= 1 - 1e-12).all()


@pytest.mark.parametrize("name", FAMILIES)
def test_reference_residual_50_digits(name, families):
    fam = families[name]
    idx = np.flatnonzero(_generic(fam))[:40]
    assert idx.size > 0
    for i in idx:
        e, r, sx, sy = (float(fam[k][i]) for k in ("e", "r", "sx", "sy"))
        res = refrax_mp(e, r, sx, sy)
        with mpmath.workdps(70):
            y, u = res["y"], res["u"]
            E, R, SX = mpmath.mpf(e), mpmath.mpf(r), mpmath.mpf(sx)
            scale = abs(y) / mpmath.sqrt(E * E + y * y) + R * abs(u) / mpmath.sqrt(SX * SX + u * u)
            assert abs(tprime_mp(E, R, SX, y, u)) <= RESIDUAL_REL * scale, (name, i)
            assert abs(y + u - mpmath.mpf(sy)) <= mpmath.mpf(10) ** -55 * abs(sy), (name, i)


def _tp_in_y(y, e, r, ax, s):
    return y / np.hypot(e, y) - r * (s - y) / np.hypot(ax, s - y)


def _tp_in_u(u, e, r, ax, s):
    return r * u / np.hypot(ax, u) - (s - u) / np.hypot(e, s - u)


@pytest.mark.parametrize("name", FAMILIES)
def test_reference_agrees_with_brentq(name, families, references):
    fam, ref = families[name], references[name]
    benign = _generic(fam) & (ref["kappa_y"] < BENIGN_KAPPA) & (ref["kappa_u"] < BENIGN_KAPPA)
    idx = np.flatnonzero(benign)[:60]
    assert idx.size > 20, name
    for i in idx:
        e, r, ax, s = (abs(float(fam[k][i])) for k in ("e", "r", "sx", "sy"))
        # Each unknown in its own variable so neither comes from a cancelling subtraction.
        y = brentq(_tp_in_y, 0.0, s, args=(e, r, ax, s), xtol=1e-300, rtol=4 * EPS)
        u = brentq(_tp_in_u, 0.0, s, args=(e, r, ax, s), xtol=1e-300, rtol=4 * EPS)
        assert relative_error(y, abs(ref["y"][i])) <= BRENTQ_REL, (name, i)
        assert relative_error(u, abs(ref["u"][i])) <= BRENTQ_REL, (name, i)


@pytest.mark.parametrize("name", FAMILIES)
def test_reference_gradient_vs_finite_differences(name, families):
    fam = families[name]
    for i in np.flatnonzero(_generic(fam))[:4]:
        p = [float(fam[k][i]) for k in ("e", "r", "sx", "sy")]
        g = refrax_mp(*p, dps=60)["grad_y"]
        for j in range(4):
            with mpmath.workdps(80):  # central differences on exact mp inputs, independent solver
                h = mpmath.mpf(10) ** -25 * abs(mpmath.mpf(p[j]))
                ys = []
                for sgn in (1, -1):
                    q = [mpmath.mpf(v) for v in p]
                    q[j] = q[j] + sgn * h
                    ys.append(_mp_root(*q))
                fd = (ys[0] - ys[1]) / (2 * h)
                scale = sum(abs(mpmath.mpf(pk) * gk) for pk, gk in zip(p, g, strict=True))
                assert abs(mpmath.mpf(p[j]) * (fd - g[j])) <= FD_REL * scale, (name, i, j)


def _mp_root(e, r, sx, sy):
    """y at mp inputs (80 digits) by plain bisection + findroot on t' in [0, s_y]: independent of refrax_mp."""
    with mpmath.workdps(80):
        sign = -1 if sy < 0 else 1
        sx, sy = abs(sx), abs(sy)
        f = lambda y: tprime_mp(e, r, sx, y, sy - y)
        lo, hi = mpmath.mpf(0), sy
        for _ in range(40):
            mid = (lo + hi) / 2
            lo, hi = (lo, mid) if f(mid) > 0 else (mid, hi)
        return sign * mpmath.findroot(f, (lo, hi), solver="anderson")


def test_reference_special_cases_are_limits():
    """Closed forms at s_x = 0, e = 0, r = 1 equal the generic solve an infinitesimal step away."""
    rng = np.random.default_rng(7)
    cases = []
    for _ in range(10):
        e, s = 10 ** rng.uniform(-3, -0.7), 10 ** rng.uniform(-1, 1)
        phi = rng.uniform(0.05, 1.5)
        sx, sy = -s * np.cos(phi), s * np.sin(phi)
        ra, rw = rng.uniform(1.2, 1.4), rng.uniform(0.7, 0.95)
        tiny = 1e-20
        cases += [
            ((e, ra, 0.0, sy), (e, ra, tiny * sy, sy)),
            ((e, rw, 0.0, sy), (e, rw, tiny * sy, sy)),  # Fermat limit: y = min(s_y, r e/sqrt(1-r²))
            ((0.0, ra, sx, sy), (tiny * sy, ra, sx, sy)),
            ((0.0, rw, sx, sy), (tiny * sy, rw, sx, sy)),
            ((e, 1.0, sx, sy), (e, 1.0 + 2**-52, sx, sy)),
        ]
    for exact, near in cases:
        a, b = refrax_mp(*exact), refrax_mp(*near)
        assert a["ok"] and b["ok"]
        for k in ("y", "u"):
            # Relative where the closed form is nonzero; absolute (scale s_y) where it is exactly 0.
            tol = LIMIT_REL * abs(a[k]) if a[k] != 0 else LIMIT_REL * abs(exact[3])
            assert abs(a[k] - b[k]) <= tol, (exact, k, a[k], b[k])


def test_reference_exact_special_values():
    e, r, sx, sy = 0.1, 1.333, -0.7, 2.5
    assert refrax_mp(e, r, sx, 0.0)["y"] == 0 and refrax_mp(e, r, sx, 0.0)["u"] == 0
    res = refrax_mp(e, r, 0.0, -sy)
    assert res["y"] == -sy and res["u"] == 0
    with mpmath.workdps(60):
        y0 = mpmath.mpf(sy) - mpmath.mpf(abs(sx)) / mpmath.sqrt(mpmath.mpf(r) ** 2 - 1)
    assert abs(refrax_mp(0.0, r, sx, sy)["y"] - y0) <= mpmath.mpf(10) ** -55
    assert refrax_mp(0.0, r, sx, 0.5)["y"] == 0  # beyond the critical cone: clamped to the eye's foot
    assert refrax_mp(0.0, 0.8, sx, sy)["y"] == 0 and refrax_mp(0.0, 0.8, sx, sy)["u"] == sy
    line = refrax_mp(e, 1.0, sx, sy)
    with mpmath.workdps(60):
        assert abs(line["y"] - mpmath.mpf(e) * sy / (mpmath.mpf(e) + 0.7)) <= mpmath.mpf(10) ** -55
    assert not refrax_mp(0.0, 1.0, 0.0, sy)["ok"]  # eye and point on the line, r = 1: no unique refrax
    bad = reference_refrax([0.1, -0.1, 0.1, np.nan], [1.3, 1.3, 0.0, 1.3], 1.0, 1.0)
    np.testing.assert_array_equal(bad["ok"], [True, False, False, False])
    assert np.isnan(bad["y"][1:]).all() and np.isfinite(bad["y"][0])


def test_relative_error_zeros():
    err = relative_error([0.0, 1e-300, 1.0, 2.0, np.nan], [0.0, 0.0, 1.0, 1.0, 1.0])
    assert err[0] == 0 and err[1] == np.inf and err[2] == 0 and err[3] == 1 and np.isnan(err[4])


# ----------------------------------------------------------------------------------------------------
# (a) default method within a few kappa*eps; (b) every method exact at the special cases


@pytest.mark.parametrize("name", FAMILIES)
def test_default_method_within_kappa_eps(name, families, references):
    fam, ref = families[name], references[name]
    y, u = (np.asarray(a) for a in refrax_2d_yu(fam["e"], fam["r"], fam["sx"], fam["sy"]))
    assert np.isfinite(y).all() and np.isfinite(u).all(), name
    for k, approx in (("y", y), ("u", u)):
        ratio = relative_error(approx, ref[k]) / (ref[f"kappa_{k}"] * EPS)
        i = int(np.argmax(ratio))
        point = {c: float(fam[c][i]) for c in ("e", "r", "sx", "sy")}
        assert ratio[i] <= KAPPA_EPS_MAX, f"{name} {k}: {ratio[i]:.3g} kappa*eps at {point}"


def _special_sets():
    fam = stress_families(40, seed=11)["typical"]
    e, r, sx, sy = fam["e"], fam["r"], fam["sx"], fam["sy"]
    rw = np.random.default_rng(5).uniform(0.7, 0.95, e.size)
    z = np.zeros_like(e)
    return {
        "sy=0": (e, r, sx, z),
        "sx=0,r>1": (e, r, z, sy),
        "sx=0,r<1": (e, rw, z, sy),
        "e=0,r>1": (z, r, sx, sy),
        "e=0,r<1": (z, rw, sx, sy),
        "e=0,r=1": (z, np.ones_like(e), sx, sy),
        "r=1": (e, np.ones_like(e), sx, sy),
    }


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", list(_special_sets()))
def test_every_method_exact_at_special_cases(method, case):
    args = _special_sets()[case]
    ref = reference_refrax(*args)
    assert ref["ok"].all()
    y, u = (np.asarray(a) for a in refrax_2d_yu(*args, method=method))
    for k, approx in (("y", y), ("u", u)):
        exact = ref[k]
        # Allowed: SPECIAL_ULP ulp, or kappa*eps where the closed form itself is ill-conditioned (e = 0,
        # r > 1: y = s_y - |s_x|/sqrt(r² - 1) cancels, so no float64 evaluation can be within 2 ulp).
        # Exact zeros must come out exactly zero.
        allowed = np.maximum(SPECIAL_ULP * np.spacing(np.abs(exact)), ref[f"kappa_{k}"] * EPS * np.abs(exact))
        excess = np.abs(approx - exact) / allowed
        excess = np.where(exact == 0, np.where(approx == 0, 0.0, np.inf), excess)
        excess = np.where(np.isnan(excess), np.inf, excess)
        i = int(np.argmax(excess))
        assert excess[i] <= 1.0, (
            f"{method} {case} {k}: {approx[i]!r} vs {exact[i]!r} "
            f"({abs(approx[i] - exact[i]) / np.spacing(abs(exact[i])):.3g} ulp, kappa {ref[f'kappa_{k}'][i]:.3g})"
        )
