"""The lens distortion from underwater views alone: which coefficients the views determine, and what limits them.

A flat port bends rays radially about its axis, as a radial distortion does about the principal point. So from
underwater views the focal length trades with the port distance d and the ratio r, and k1 with r. After a
housing fit (`calibrate_housing(..., refine_intrinsics=True)`), `refine_distortion` frees the distortion
coefficients in turn (k1, k2, then p1 and p2 together, then k3), each given the ones kept before. A coefficient
is kept iff the views ask for it (its chi^2 drop beats BIC's dof * ln(n_obs), as in the port's model selection)
and the information determines it (finite std). Held ones keep their in-air value.

The report says, for fx, fy, cx, cy and the kept coefficients: the std, the std the views would give if the port
were known (the information with the port's parameters held), their correlations with the port's parameters
(d, r, the normal's chart, thicknesses), and which of them limit it (|corr| > 0.5, strongest first); and the
port's std of d and r with the distortion held and freed.

Parameters (this module's own layout, built from public flatport pieces so that it does not depend on the
solver's internals): z = [a, b, log d, log r, log tau_1..tau_L, k_fx, k_fy, k_cx, k_cy, k1, k2, p1, p2, k3,
poses (6 per view)], the normal (a, b, 1)/|.|, intrinsics relative to the fit's K: fx = fx0 (1 + k_fx),
cx = cx0 + fx0 k_cx. Coefficients beyond the fifth (rational, prism, tilt models) stay held.
"""

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import flatport
from flatport import _config  # noqa: F401
from flatport._typing import ViewPixels, ViewPoints

from ._blockjac import blockwise
from ._problem import pad_views
from ._result import HousingResult
from ._solve import make_solver
from ._threads import single_threaded_blas

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")
# Freed in this order, each given the ones kept before (k2 only means something with k1, k3 with k2).
CANDIDATES = (("k1", (0,)), ("k2", (1,)), ("p1, p2", (2, 3)), ("k3", (4,)))
INVALID_PENALTY_PX = 1e3  # as the housing fit: a corner that loses its projection costs a constant
COUPLING = 0.5  # |correlation| above which a port parameter is named as limiting a lens parameter
NULL_RTOL = 1e-12  # eigenvalues of the scaled information below this fraction of the largest are zero
RTOL, ATOL, MAX_STEPS = 1e-8, 1e-6, 200  # the housing fit's termination
CONTINUATIONS = 4  # further MAX_STEPS runs of a fit that ran out of steps (`_Problem.fit`)


def _core(g, poses, args):
    """Residuals (V, 2 M) of the views for the shared parameters g (13 + L) and the poses (V, 6)."""
    obj, img, w, K0, extra, lr, s_valid = args
    L = lr.shape[0]
    normal = jnp.stack([g[0], g[1], jnp.ones_like(g[0])])
    layers = tuple((jnp.exp(g[4 + i]), lr[i]) for i in range(L))
    port = flatport.FlatPort(normal, jnp.exp(g[2]), jnp.exp(g[3]), layers=layers)
    k = g[4 + L : 8 + L]
    fx, fy = K0[0, 0] * (1 + k[0]), K0[1, 1] * (1 + k[1])
    cx, cy = K0[0, 2] + K0[0, 0] * k[2], K0[1, 2] + K0[1, 1] * k[3]
    dist = jnp.concatenate([g[8 + L : 13 + L], extra])
    K = jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    K = K.at[0, 0].set(fx).at[1, 1].set(fy).at[0, 2].set(cx).at[1, 2].set(cy)
    cam = flatport.RefractiveCamera(K, dist, port)
    R = jax.vmap(flatport.rotation_from_rvec)(poses[:, :3])
    pts = jnp.einsum("vij,vmj->vmi", R, obj) + poses[:, None, 3:]
    p1, ok = cam.refrax(pts.reshape(-1, 3))
    ok = ok & (p1[:, 2] > 0)
    xy = p1[:, :2] / jnp.where(ok, p1[:, 2], 1.0)[:, None]
    ok = ok & (jnp.sum(xy * xy, axis=-1) < s_valid)
    xd = flatport.distort(jnp.where(ok[:, None], xy, 0.0), dist)
    uv = jnp.stack([fx * xd[:, 0] + cx, fy * xd[:, 1] + cy], axis=-1)
    r = jnp.where(ok[:, None], uv - img.reshape(-1, 2), INVALID_PENALTY_PX)
    return (r * w.reshape(-1)[:, None]).reshape(obj.shape[0], -1)


# A view's residuals depend on the shared parameters and its own pose only: the block-arrow Jacobian takes
# 13 + L + 6 tangents, not one per parameter (as the housing fit's).
_core_blockwise = blockwise(_core)


def _residuals(z, args):
    z0, mask, *rest = args
    z = jnp.where(mask, z, z0)
    nb = 13 + rest[5].shape[0]
    return _core_blockwise(z[:nb], z[nb:].reshape(-1, 6), tuple(rest)).reshape(-1)


@jax.jit
def _solve(z0, args):
    solver = make_solver(jnp.array([RTOL, ATOL]), args[2].shape[0])  # the calibration's one engine
    sol = optx.least_squares(_residuals, solver, z0, args=args, throw=False, max_steps=MAX_STEPS)
    z = jnp.where(args[1], sol.value, z0)
    return (
        z,
        _residuals(z, args),
        sol.result == optx.RESULTS.successful,
        sol.result == optx.RESULTS.nonlinear_max_steps_reached,
    )


_jacobian = jax.jit(jax.jacfwd(_residuals))
_residuals_jit = jax.jit(_residuals)


@dataclasses.dataclass
class _Problem:
    obj: np.ndarray
    img: np.ndarray
    w: np.ndarray
    K0: np.ndarray
    extra: np.ndarray
    lr: np.ndarray
    s_valid: float
    L: int
    V: int

    @property
    def nb(self):
        return 13 + self.L

    def groups(self):
        g = {
            "normal": [0, 1],
            "distance": [2],
            "ratio": [3],
            "intrinsics": list(range(4 + self.L, 8 + self.L)),
        }
        g |= {f"thickness{i}": [4 + i] for i in range(self.L)}
        g |= {n: [8 + self.L + i] for i, n in enumerate(DIST_NAMES)}
        return g

    def mask(self, free):
        m = np.zeros(self.nb + 6 * self.obj.shape[0], bool)
        for name in free:
            m[self.groups()[name]] = True
        m[self.nb : self.nb + 6 * self.V] = True
        return m

    def args(self, z0, mask):
        return tuple(
            jnp.asarray(a)
            for a in (z0, mask, self.obj, self.img, self.w, self.K0, self.extra, self.lr, self.s_valid)
        )

    def fit(self, z0, free):
        # A trial that frees the right coefficient may have to slide far along the f-r valley that the held
        # distortion opened (from r = 1.16 back to 1.333 in test_calib_lens): out of steps, it goes on from
        # where it stopped, up to CONTINUATIONS times (a fit cut short there was held by rounding's luck).
        mask = self.mask(free)
        z = jnp.asarray(z0)
        for _ in range(1 + CONTINUATIONS):
            z, r, ok, out_of_steps = _solve(z, self.args(np.asarray(z), mask))
            if not bool(out_of_steps):
                break
        return np.asarray(z), np.asarray(r), bool(ok)

    def residuals(self, z):
        return np.asarray(_residuals_jit(jnp.asarray(z), self.args(z, self.mask([]))))

    def information(self, z, free, sigma):
        mask = self.mask(free)
        J = np.asarray(_jacobian(jnp.asarray(z), self.args(z, mask)))
        cols = np.flatnonzero(mask)
        Jf = J[:, cols]
        return Jf.T @ Jf / sigma**2, cols


def _covariance(info):
    """Pseudo-inverse of a PSD information via correlation scaling; per row, True where undetermined."""
    dg = np.sqrt(np.clip(np.diag(info), 0, None))
    ds = np.where(dg > 0, dg, 1.0)
    w, V = np.linalg.eigh(info / ds[:, None] / ds[None, :])
    null = w <= NULL_RTOL * max(w.max(), 1e-300)
    cov = ((V[:, ~null] / w[~null]) @ V[:, ~null].T) / ds[:, None] / ds[None, :]
    undetermined = (dg <= 0) | ((np.abs(V[:, null]) > 1e-3).any(axis=1) if null.any() else False)
    return cov, undetermined


def _start(result):
    cam = result.camera
    port = cam.port
    n = np.asarray(port.normal, np.float64)
    L = len(port.thicknesses)
    d_in = np.asarray(cam.dist, np.float64).reshape(-1)
    d5 = np.zeros(5)
    d5[: min(5, d_in.size)] = d_in[:5]
    block = [n[0] / n[2], n[1] / n[2], np.log(float(port.distance)), np.log(float(port.ratio))]
    block += list(np.log(np.asarray(port.thicknesses, np.float64))) + [0.0] * 4 + list(d5)
    return np.asarray(block), L, d_in[5:], d5


@single_threaded_blas
def refine_distortion(
    result: HousingResult,
    object_points: ViewPoints,
    image_points: ViewPixels,
    progress: Callable[[str], None] | None = None,
) -> HousingResult:
    """Free the distortion coefficients the underwater views determine, starting from a housing fit.

    Args:
        result: the `HousingResult` of `calibrate_housing` on these views (usually with refine_intrinsics); if
            its solve did not converge (a wrong distortion can leave f and r sliding along their valley), the
            fit with the distortion held is continued here first.
        object_points, image_points: the views it was fitted to (lists of (M_i, 3) [m] and (M_i, 2) [px]).
        progress: optional callable(str).
    Returns:
        A new `HousingResult`: camera with the refined K and distortion, poses, rms, sigma, std (port, intrinsics
        fx/fy/cx/cy [px] and the kept coefficients), their correlations, and `lens`: the report (kept, held
        with the reason, the nested tests, couplings; see the module docstring).
    """
    say = progress or (lambda _m: None)
    objs = [np.asarray(o, np.float64) for o in object_points]
    imgs = [np.asarray(p, np.float64) for p in image_points]
    if len(objs) != len(result.rvecs):
        raise ValueError(f"object_points has {len(objs)} views but the result has {len(result.rvecs)}")
    obj, img, w = pad_views(objs, imgs)
    for v, m in enumerate(result.inliers):
        w[v, : len(m)] *= np.asarray(m, np.float64)
    block, L, extra, d5 = _start(result)
    dist0 = np.concatenate([d5, extra])
    s_valid = float(flatport.distortion_valid_radius(jnp.asarray(dist0))) ** 2
    prob = _Problem(obj, img, w, result.K, extra, np.asarray(result.port.layer_ratios, np.float64), s_valid, L,
                    len(objs))  # fmt: skip
    idx = np.arange(obj.shape[0]) % len(objs)
    poses = np.concatenate([result.rvecs, result.tvecs], axis=1)[idx].reshape(-1)
    z = np.concatenate([block, poses])
    n_obs = int(2 * (w > 0).sum())
    base_free = [g for g in result.determined if g in prob.groups()]
    free = list(base_free)

    def sigma_of(r, free_):
        return float(np.sqrt(r @ r / max(n_obs - int(prob.mask(free_).sum()), 1)))

    if result.success:  # the housing fit is this model's optimum with the distortion held (same model)
        r, ok = prob.residuals(z), True
    else:  # e.g. it ran out of steps along the f-r valley a wrong distortion opens: go on from where it was
        z, r, ok = prob.fit(z, free)
    tests, held = [], {}
    for name, entries in CANDIDATES:
        names = [DIST_NAMES[i] for i in entries]
        trial = free + names
        z_t, r_t, ok_t = prob.fit(z, trial)
        sig = sigma_of(r_t, trial)
        dchi2 = float((r @ r - r_t @ r_t) / sig**2)
        threshold = float(len(entries) * np.log(n_obs))
        info, cols = prob.information(z_t, trial, sig)
        _, undet = _covariance(info)
        pos = [int(np.flatnonzero(cols == prob.groups()[n][0])[0]) for n in names]
        determined = not any(undet[p] for p in pos)
        keep = bool(ok_t and dchi2 > threshold and determined)
        tests.append(dict(group=name, test="BIC", delta_chi2=dchi2, threshold=threshold, determined=determined,
                          kept=keep))  # fmt: skip
        say(f"distortion {name}: chi2 drop {dchi2:.1f} vs {threshold:.1f}{'' if determined else ', undetermined'}"
            f" -> {'freed' if keep else 'held'}")  # fmt: skip
        if keep:
            free, z, r, ok = trial, z_t, r_t, ok_t
        else:
            why = "not significant (BIC)" if determined else "not determined by the views (null information)"
            for n, i in zip(names, entries, strict=True):
                held[n] = (float(d5[i]), f"held at the in-air value: {why}")
    sigma = sigma_of(r, free)
    report = _couplings(prob, z, free, sigma, base_free)
    report.update(kept=[n for n in DIST_NAMES if n in free], held=held, tests=tests)
    return _result(result, prob, z, r, ok, free, sigma, report)


_INTR = ("fx", "fy", "cx", "cy")


def _scale(prob, z, name):
    """d natural / d internal of a named parameter (natural: d, r, tau [m or plain], fx..cy [px], dist)."""
    if name in ("distance", "ratio") or name.startswith("thickness"):
        return float(np.exp(z[_index(prob, name)]))
    if name in _INTR:
        return float(prob.K0[0, 0] if name in ("fx", "cx") else prob.K0[1, 1])
    return 1.0


def _param_names(prob, free):
    names = []
    for g in free:
        if g == "intrinsics":
            names += list(_INTR)
        elif g == "normal":
            names += ["normal_a", "normal_b"]
        else:
            names.append(g)
    return names


def _index(prob, name):
    g = prob.groups()
    if name in _INTR:
        return g["intrinsics"][_INTR.index(name)]
    if name in ("normal_a", "normal_b"):
        return g["normal"][0 if name == "normal_a" else 1]
    return g[name][0]


def _couplings(prob, z, free, sigma, base_free):
    """Std, std with the port known, and correlations with d and r of each lens parameter; the port's std
    with the distortion held (`base_free`) and freed."""
    info, cols = prob.information(z, free, sigma)
    cov, undet = _covariance(info)
    names = _param_names(prob, free)
    pos = {n: int(np.flatnonzero(cols == _index(prob, n))[0]) for n in names}
    scale = {n: _scale(prob, z, n) for n in names}
    port_names = [
        n for n in names if n in ("distance", "ratio", "normal_a", "normal_b") or n.startswith("thick")
    ]
    lens_names = [n for n in names if n in _INTR or n in DIST_NAMES]
    keep = [i for i in range(len(cols)) if i not in {pos[n] for n in port_names}]
    cov_known, _ = _covariance(info[np.ix_(keep, keep)])
    where_known = {i: k for k, i in enumerate(keep)}

    def std(n):
        return np.inf if undet[pos[n]] else float(np.sqrt(max(cov[pos[n], pos[n]], 0.0)) * scale[n])

    def corr(a, b):
        i, j = pos[a], pos[b]
        return float(cov[i, j] / np.sqrt(max(cov[i, i] * cov[j, j], 1e-300)))

    lens = {}
    for n in lens_names:
        k = where_known[pos[n]]
        entry = dict(std=std(n), std_port_known=float(np.sqrt(max(cov_known[k, k], 0.0)) * scale[n]))
        entry["corr"] = {p: corr(n, p) for p in port_names}
        limiting = sorted(
            ((abs(corr(n, p)), p) for p in port_names if abs(corr(n, p)) > COUPLING), reverse=True
        )
        entry["limited_by"] = [p for _, p in limiting]
        lens[n] = entry
    info_h, cols_h = prob.information(z, base_free, sigma)
    cov_h, undet_h = _covariance(info_h)
    port = {}
    for n in ("distance", "ratio"):
        if n in pos:
            i_h = int(np.flatnonzero(cols_h == _index(prob, n))[0])
            held_std = np.inf if undet_h[i_h] else float(np.sqrt(max(cov_h[i_h, i_h], 0.0)) * scale[n])
            port[n] = dict(std_distortion_held=held_std, std_distortion_free=std(n))
    return dict(lens=lens, port=port, _cov=cov, _pos=pos, _scale=scale, _undet=undet)


def _result(result, prob, z, r, ok, free, sigma, report):
    L = prob.L
    cam_port = flatport.FlatPort(
        np.array([z[0], z[1], 1.0]), float(np.exp(z[2])), float(np.exp(z[3])),
        layers=[(float(np.exp(z[4 + i])), float(prob.lr[i])) for i in range(L)],
    )  # fmt: skip
    k = z[4 + L : 8 + L]
    K = np.array(prob.K0, np.float64)
    K[0, 0], K[1, 1] = K[0, 0] * (1 + k[0]), K[1, 1] * (1 + k[1])
    K[0, 2], K[1, 2] = prob.K0[0, 2] + prob.K0[0, 0] * k[2], prob.K0[1, 2] + prob.K0[1, 1] * k[3]
    dist = np.concatenate([z[8 + L : 13 + L], prob.extra])
    camera = flatport.RefractiveCamera(K, dist, cam_port)
    poses = z[prob.nb :].reshape(-1, 6)[: prob.V]
    res = np.linalg.norm(r.reshape(prob.obj.shape[0], -1, 2), axis=-1)[: prob.V]
    real = prob.w[: prob.V] > 0
    per_view = np.array([np.sqrt(np.mean(res[v][real[v]] ** 2)) for v in range(prob.V)])
    uncertainty = _uncertainty(z, *(report.pop(k) for k in ("_cov", "_pos", "_scale", "_undet")))
    kept = report["kept"]
    say_free = tuple(dict.fromkeys([*result.determined, *(["distortion"] if kept else [])]))
    return dataclasses.replace(
        result,
        camera=camera,
        rvecs=poses[:, :3].copy(),
        tvecs=poses[:, 3:].copy(),
        rms=float(np.sqrt(np.sum(res[real] ** 2) / real.sum())),
        per_view_rms=per_view,
        sigma_px=sigma,
        **uncertainty,
        determined=say_free,
        success=bool(ok),
        result="successful" if ok else "distortion refinement did not converge",
        lens=report,
    )


def _uncertainty(z, cov, pos, scale, undet):
    """HousingResult's std, normal_std_deg, corr_names and corr of the joint fit: cov over the parameters at
    positions pos (name -> index), scale (name -> factor to natural units), undet: per index, whether the views leave it undetermined."""
    names = tuple(pos)
    idx = [pos[n] for n in names]
    g = np.array([scale[n] for n in names])
    C = cov[np.ix_(idx, idx)] * g[:, None] * g[None, :]
    sd = np.sqrt(np.clip(np.diag(C), 0, None))
    std = {n: (np.inf if undet[pos[n]] else float(sd[i])) for i, n in enumerate(names)}
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = C / sd[:, None] / sd[None, :]
    normal_deg = np.inf
    if "normal_a" in pos and not (undet[pos["normal_a"]] or undet[pos["normal_b"]]):
        v = np.array([z[0], z[1], 1.0])
        n = v / np.linalg.norm(v)
        Gn = ((np.eye(3) - np.outer(n, n)) / np.linalg.norm(v))[:, :2]
        Cn = cov[np.ix_([pos["normal_a"], pos["normal_b"]], [pos["normal_a"], pos["normal_b"]])]
        normal_deg = float(np.degrees(np.sqrt(np.trace(Gn @ Cn @ Gn.T))))
    return dict(std=std, normal_std_deg=normal_deg, corr_names=names, corr=corr)
