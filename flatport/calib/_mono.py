"""One camera's calibration problem: padded observations, parameter layout, fits, uncertainties."""

import jax.numpy as jnp
import numpy as np

import flatport
from flatport import _config  # noqa: F401

from ._params import block_camera_numpy, block_size, group_indices, lens_valid_s, pack_block
from ._problem import as_jnp, check_intrinsics, check_layers, check_views, pad_views
from ._solve import jacobian, mono_residuals_jit, run_lm
from ._uncertainty import covariance


class MonoProblem:
    """Observations of one camera (padded to (V, M)) and the helpers to fit and analyse them.

    y = [port block (8 + L), poses (6 V)]; see `_params` for the block.
    """

    kind = "mono"

    def __init__(self, objs, imgs, K, dist, layer_ratios):
        self.objs, self.imgs = objs, imgs
        self.obj, self.img, self.w = pad_views(objs, imgs)
        self.K = np.asarray(K, np.float64)
        self.dist = np.asarray(dist, np.float64)
        self.layer_ratios = np.asarray(layer_ratios, np.float64)
        self.L = len(self.layer_ratios)
        self.nb = block_size(self.L)
        self.V = len(objs)  # real views; the arrays hold V_pad >= V (padding: weight 0, pose held)
        self.V_pad = self.obj.shape[0]
        self.groups = group_indices(self.L)
        self.s_valid = lens_valid_s(self.dist)

    @property
    def n_params(self):
        return self.nb + 6 * self.V_pad

    @property
    def n_obs(self):
        """Number of scalar observations (2 per real corner)."""
        return int(2 * self.w.sum())

    def mask(self, free_groups, poses=True):
        m = np.zeros(self.n_params, bool)
        for g in free_groups:
            m[self.groups[g]] = True
        m[self.nb : self.nb + 6 * self.V] = poses
        return m

    def args(self, y0, mask, weights=None):
        w = self.w if weights is None else weights
        return as_jnp(y0, mask, self.obj, self.img, w, self.K, self.dist, self.s_valid, self.layer_ratios)

    def fit(self, y0, mask, weights=None, loose=False):
        return run_lm(self.kind, y0, self.args(y0, mask, weights), loose)

    def residuals_per_corner(self, fit):
        """(V, M) residual norms [px] of a fit (weights applied), padding rows zero."""
        return np.linalg.norm(fit.residuals.reshape(self.V_pad, -1, 2), axis=-1)[: self.V]

    def raw_residual_norms(self, y):
        """(V, M) unweighted residual norms [px] at y (padding rows zero)."""
        r = np.asarray(mono_residuals_jit(jnp.asarray(y), self.args(y, self.mask([]))))
        return np.linalg.norm(r.reshape(self.V_pad, -1, 2), axis=-1)[: self.V]

    def weighted_ssr(self, y, weights=None):
        """Sum of squared weighted residuals [px^2] at y (no fit)."""
        r = np.asarray(mono_residuals_jit(jnp.asarray(y), self.args(y, self.mask([]), weights)))
        return float(r @ r)

    def uncertainty(self, y, mask, sigma, weights=None):
        J = jacobian(self.kind, y, self.args(y, mask, weights))
        return covariance(J, mask, sigma, [("", 0, self.L, y[: self.nb])])

    def camera(self, y):
        """`RefractiveCamera` of y's port block (numpy: no JAX dispatch for a one-off conversion)."""
        return block_camera_numpy(np.asarray(y[: self.nb]), self.K, self.dist, self.layer_ratios)

    def poses(self, y):
        p = y[self.nb :].reshape(-1, 6)[: self.V]
        return p[:, :3].copy(), p[:, 3:].copy()

    def pack(self, block, poses):
        """Full y from a block and (V, 6) poses of the real views (padding repeats them)."""
        idx = np.arange(self.V_pad) % self.V
        return np.concatenate([block, np.asarray(poses)[idx].reshape(-1)])

    def bound(self, sigma, y, mask):
        return self.uncertainty(y, mask, sigma)


def mono_problem(object_points, K, dist, port, rvecs, tvecs, free):
    """A `MonoProblem` at the truth with a `.bound(sigma)` method (for `cramer_rao_bound`)."""
    objs = [np.asarray(o, np.float64).reshape(-1, 3) for o in object_points]
    imgs = [np.zeros((len(o), 2)) for o in objs]
    K, dist = check_intrinsics(K, dist)
    if not isinstance(port, flatport.FlatPort):
        raise ValueError(f"port must be a flatport.FlatPort, got {type(port).__name__}")
    _, lr = check_layers(port.layers)
    rv, tv = np.asarray(rvecs, np.float64), np.asarray(tvecs, np.float64)
    if rv.shape != (len(objs), 3) or tv.shape != (len(objs), 3):
        raise ValueError(f"rvecs and tvecs must have shape ({len(objs)}, 3), got {rv.shape} and {tv.shape}")
    prob = MonoProblem(objs, imgs, K, dist, lr)
    block = pack_block(
        np.asarray(port.normal), float(port.distance), float(port.ratio), np.asarray(port.thicknesses)
    )
    y = prob.pack(block, np.concatenate([rv, tv], axis=1))
    groups = []
    for g in free:
        if g == "thickness":
            groups += [f"thickness{i}" for i in range(prob.L)]
        elif g in prob.groups:
            groups.append(g)
        else:
            raise ValueError(f"free: unknown group {g!r}; use normal, distance, ratio, thickness, intrinsics")
    mask = prob.mask(groups)

    class _Bound:
        def bound(self, sigma):
            return prob.bound(float(sigma), y, mask)

    return _Bound()


def views_and_problem(object_points, image_points, K, dist, layers, names=("object_points", "image_points")):
    """Validate the inputs and build the problem; returns (problem, initial thicknesses)."""
    objs, imgs = check_views(object_points, image_points, *names)
    K, dist = check_intrinsics(K, dist)
    thick, lr = check_layers(layers)
    return MonoProblem(objs, imgs, K, dist, lr), thick
