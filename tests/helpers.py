"""What the tests share: finite differences, tilted normals, rigs and the truth of synthetic scenes."""

import numpy as np

from flatport import _native, calib
from flatport.calib._params import PortParams
from flatport.data_synth import views


def central_difference(f, x, h=1e-6, relative=False):
    """Jacobian of f at x by central differences, shaped f(x).shape + x.shape. The step along x_k is h, or
    h * max(1, |x_k|) with relative=True (truncation ~ step^2, rounding ~ eps / step)."""
    x = np.asarray(x, np.float64)
    flat = x.reshape(-1)
    cols = []
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = h * max(1.0, abs(flat[k])) if relative else h
        hi = np.asarray(f((flat + e).reshape(x.shape)))
        lo = np.asarray(f((flat - e).reshape(x.shape)))
        cols.append((hi - lo) / (2 * e[k]))
    return np.stack(cols, axis=-1).reshape(cols[0].shape + x.shape)


def tilted_normal(tilt_deg, azimuth_deg=30.0):
    """(3,) unit normal tilted from the optical axis by tilt_deg towards azimuth_deg (data_synth's)."""
    return views.tilted_normal(tilt_deg, azimuth_deg)


def calibrated_rig(rig):
    """The `calib.StereoRig` a calibration writes for a synthetic rig: the same cameras and pose, no image size."""
    return calib.StereoRig(rig.left, rig.right, rig.R, rig.t)


def scene_poses(scene):
    """(V, 6) true board-to-camera poses (rvec, tvec) of a data_synth scene."""
    return np.array([np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in scene.poses])


def truth_params(prob, scene):
    """The one-camera `RigParams` of a problem at the scene's truth (port, poses; intrinsics offsets 0)."""
    return prob.params([PortParams.from_port(scene.port)], scene_poses(scene))


def native_and_reference(fn):
    """fn() with the native kernels on (flatport._native.ENABLED), then with them off (the JAX reference)."""
    saved = _native.ENABLED
    try:
        _native.ENABLED = True
        native = fn()
        _native.ENABLED = False
        reference = fn()
    finally:
        _native.ENABLED = saved
    return native, reference


def scene_jacobians(params, data, n_views, n_points):
    """The scene problem's residuals and Jacobian (`residuals_and_jacobian`) at `params`, and the same from forward
    AD of its plain residuals along the compressed tangents (`scene_basis`): (G, r, J, r_ad, J_ad) in numpy, G
    the count of shared columns."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from flatport.calib import _scene_problem as sp
    from flatport.calib._scene_schur import scene_basis

    y, unravel = ravel_pytree(jax.tree_util.tree_map(jnp.asarray, params))
    G = sp.n_shared(params)
    basis = jnp.asarray(scene_basis(G, n_views, n_points))

    @jax.jit
    def both(y):
        r, Jc = sp.residuals_and_jacobian(unravel(y), data)
        r_ad, lin = jax.linearize(lambda x: sp._plain_residuals(unravel(x), data), y)
        return r, Jc, r_ad, jax.vmap(lin)(basis).T

    return (G, *(np.asarray(a) for a in both(y)))
