"""Flat parameter vector of a housing calibration, and the refractive reprojection residuals.

One camera's block ("port block", length 8 + L for L layers):
    [a, b, d, log r, log tau_1..tau_L, k_fx, k_fy, k_cx, k_cy]
  * normal n = (a, b, 1) / |(a, b, 1)|: a minimal 2-dof chart around the optical axis (smooth, a = b = 0 is
    "normal along the axis"); valid for tilts well below 90 degrees.
  * r and the thicknesses in log space, so no iterate can make them non-positive; d in metres, clamped at
    DISTANCE_FLOOR (see there why not in log space).
  * intrinsics relative to the nominal K0: fx = fx0 (1 + k_fx), cx = cx0 + fx0 k_cx (so all entries are O(1)).
Board poses follow, one (rvec, tvec) per view, board-to-camera (OpenCV): x_cam = R(rvec) x_board + tvec.

Every parameter stays in the vector; a boolean mask says which are free. Held entries are replaced by their
value in y0 (`jnp.where`), so their Jacobian columns vanish and one compiled solver serves every nested model.
"""

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport import _config  # noqa: F401
from flatport._distortion import distort, distortion_valid_radius

from ._blockjac import blockwise

# Residual [px] of a corner whose projection does not exist at the current iterate (point behind the port,
# total internal reflection): large and constant, so LM rejects steps that lose corners.
INVALID_PENALTY_PX = 1e3
# Thickness used for a layer "absent" in a nested test: its effect on the pixels is ~1e-9 of one layer's.
ABSENT_THICKNESS = 1e-9
# d enters the vector in metres, clamped: d = max(u, DISTANCE_FLOOR). In log d the cost flattens as d -> 0:
# when the views' best d is the bound, LM crawled toward it (200 steps, ending at d ~ 1e-14 m), and a start
# that went there never came back. A smooth reflecting chart sqrt(u^2 + floor^2) reaches the bound, but
# slowly (~120 LM steps: the Gauss-Newton model misses the kink). In metres LM steps onto the floor in a few
# steps; there d's Jacobian column is zero and the fit stops. A fit can also land there by mistake (a first
# step with bad poses), so every fit that ends on the floor is checked (`_start.fit_off_the_floor`): if the
# cost falls as d rises from the floor it restarts above it. 1 um is no different from 0 for any housing:
# an estimate on the floor is "at the bound d = 0" (`_verdicts`).
DISTANCE_FLOOR = 1e-6


def block_size(n_layers):
    return 8 + n_layers


def block_names(n_layers, prefix=""):
    """Names of one port block's entries (internal coordinates)."""
    names = ["normal_a", "normal_b", "distance", "log_ratio"]
    names += [f"log_thickness{i}" for i in range(n_layers)]
    names += ["k_fx", "k_fy", "k_cx", "k_cy"]
    return [prefix + n for n in names]


def group_indices(n_layers):
    """Parameter groups of one port block -> indices, as used by `fix` and the model selection."""
    g = {"normal": [0, 1], "distance": [2], "ratio": [3]}
    for i in range(n_layers):
        g[f"thickness{i}"] = [4 + i]
    g["intrinsics"] = list(range(4 + n_layers, 8 + n_layers))
    return g


def distance_chart(distance):
    """The vector's entry for a port distance d [m] (see DISTANCE_FLOOR)."""
    return float(distance)


def distance_from_chart(u):
    """d [m] of the vector's entry u: max(u, DISTANCE_FLOOR) (traceable; a float in, a float out)."""
    if isinstance(u, (float, np.floating)):
        return max(float(u), DISTANCE_FLOOR)
    return jnp.maximum(u, DISTANCE_FLOOR)


def distance_chart_slope(u):
    """dd/du at u (numpy): 1 above the floor, 0 on it."""
    return 1.0 if float(u) > DISTANCE_FLOOR else 0.0


def pack_block(normal, distance, ratio, thicknesses):
    """Port values -> block (intrinsics offsets zero). normal need not be unit; it must have n_z > 0."""
    n = np.asarray(normal, np.float64)
    if n[2] <= 0:
        raise ValueError("normal must point forward (n_z > 0): the port is in front of the camera")
    thick = np.maximum(np.asarray(thicknesses, np.float64).reshape(-1), ABSENT_THICKNESS)
    head = [n[0] / n[2], n[1] / n[2], distance_chart(distance), np.log(ratio)]
    return np.concatenate([head, np.log(thick), np.zeros(4)])


def block_port(block, layer_ratios):
    """FlatPort of a block (traceable)."""
    L = layer_ratios.shape[0]
    normal = jnp.stack([block[0], block[1], jnp.ones_like(block[0])])
    thick = jnp.exp(block[4 : 4 + L])
    layers = tuple((thick[i], layer_ratios[i]) for i in range(L))
    return flatport.FlatPort(normal, distance_from_chart(block[2]), jnp.exp(block[3]), layers=layers)


def block_K(block, K0):
    k = block[-4:]
    fx0, fy0 = K0[0, 0], K0[1, 1]
    return (
        K0.at[0, 0]
        .set(fx0 * (1 + k[0]))
        .at[1, 1]
        .set(fy0 * (1 + k[1]))
        .at[0, 2]
        .set(K0[0, 2] + fx0 * k[2])
        .at[1, 2]
        .set(K0[1, 2] + fy0 * k[3])
    )


def block_camera(block, K0, dist, layer_ratios):
    """RefractiveCamera of a block (traceable)."""
    return flatport.RefractiveCamera(block_K(block, K0), dist, block_port(block, layer_ratios))


def block_camera_numpy(block, K0, dist, layer_ratios):
    """Concrete `RefractiveCamera` of a block, computed in numpy (same formulas as `block_camera`)."""
    block = np.asarray(block, np.float64)
    L = len(layer_ratios)
    thick = np.exp(block[4 : 4 + L])
    port = flatport.FlatPort(
        np.array([block[0], block[1], 1.0]),
        float(distance_from_chart(block[2])),
        float(np.exp(block[3])),
        layers=[(float(t), float(r)) for t, r in zip(thick, layer_ratios, strict=True)],
    )
    k = block[-4:]
    K = np.array(K0, np.float64)
    fx0, fy0 = K[0, 0], K[1, 1]
    K[0, 0], K[1, 1] = fx0 * (1 + k[0]), fy0 * (1 + k[1])
    K[0, 2], K[1, 2] = K[0, 2] + fx0 * k[2], K[1, 2] + fy0 * k[3]
    return flatport.RefractiveCamera(K, dist, port)


def pose_points(poses, obj):
    """Board points (V, M, 3) to the camera frame with poses (V, 6) = (rvec, tvec) per view."""
    R = jax.vmap(flatport.rotation_from_rvec)(poses[:, :3])
    return jnp.einsum("vij,vmj->vmi", R, obj) + poses[:, None, 3:]


def project(camera, points, s_valid):
    """Pixels (N, 2) and validity (N,) of camera-frame points (N, 3): `RefractiveCamera.project_with_mask`
    with the lens' valid range s_valid = (valid radius)^2 given, since the distortion is held during a
    calibration and computing that range inside the residual makes compilation several times slower."""
    p1, ok = camera.refrax(points)
    z = p1[:, 2]
    ok = ok & (z > 0)
    xy = p1[:, :2] / jnp.where(ok, z, 1.0)[:, None]
    ok = ok & (jnp.sum(xy * xy, axis=-1) < s_valid)
    xy_d = distort(jnp.where(ok[:, None], xy, 0.0), camera.dist)
    K = camera.K
    u = K[0, 0] * xy_d[:, 0] + K[0, 1] * xy_d[:, 1] + K[0, 2]
    v = K[1, 1] * xy_d[:, 1] + K[1, 2]
    return jnp.stack([u, v], axis=-1), ok


def lens_valid_s(dist):
    """Squared valid radius of the lens model (inf when unlimited), computed once outside the solver."""
    return jnp.asarray(float(distortion_valid_radius(jnp.asarray(dist))) ** 2)


def view_residuals(camera, pts_cam, img, w, s_valid):
    """Weighted pixel residuals (V, M, 2) of camera-frame points (V, M, 3) against pixels (V, M, 2)."""
    V, M = img.shape[:2]
    uv, ok = project(camera, pts_cam.reshape(-1, 3), s_valid)
    uv, ok = uv.reshape(V, M, 2), ok.reshape(V, M)
    r = jnp.where(ok[..., None], uv - img, INVALID_PENALTY_PX)
    return r * w[..., None]


def _mono_core(block, poses, args):
    obj, img, w, K0, dist, s_valid, lr = args
    cam = block_camera(block, K0, dist, lr)
    r = view_residuals(cam, pose_points(poses, obj), img, w, s_valid)
    return r.reshape(r.shape[0], -1)


_mono_blockwise = blockwise(_mono_core)


def mono_residuals(y, args):
    """Flat residuals (2 V M,) of a mono calibration; y = [block, poses (6 V)]; args see `mono_args`."""
    y0, mask, *rest = args
    y = jnp.where(mask, y, y0)
    nb = block_size(rest[-1].shape[0])
    return _mono_blockwise(y[:nb], y[nb:].reshape(-1, 6), tuple(rest)).reshape(-1)


def _stereo_core(g, poses, args):
    obj, img_l, img_r, w_l, w_r, K1, d1, s1, lr1, K2, d2, s2, lr2 = args
    n1, n2 = block_size(lr1.shape[0]), block_size(lr2.shape[0])
    cam1 = block_camera(g[:n1], K1, d1, lr1)
    cam2 = block_camera(g[n1 : n1 + n2], K2, d2, lr2)
    rig = g[n1 + n2 :]
    p_left = pose_points(poses, obj)
    R = flatport.rotation_from_rvec(rig[:3])
    p_right = jnp.einsum("ij,vmj->vmi", R, p_left) + rig[3:]
    V = poses.shape[0]
    r1 = view_residuals(cam1, p_left, img_l, w_l, s1).reshape(V, -1)
    r2 = view_residuals(cam2, p_right, img_r, w_r, s2).reshape(V, -1)
    return jnp.concatenate([r1, r2], axis=1)


_stereo_blockwise = blockwise(_stereo_core)


def stereo_residuals(y, args):
    """Flat residuals of a rig: y = [left block, right block, right_from_left (rvec, t), poses (6 V)];
    [all left residuals, then all right ones].

    Poses are board-to-left-camera; the right camera sees x_right = R x_left + t.
    """
    y0, mask, *rest = args
    y = jnp.where(mask, y, y0)
    n = block_size(rest[8].shape[0]) + block_size(rest[12].shape[0]) + 6
    poses = y[n:].reshape(-1, 6)
    r = _stereo_blockwise(y[:n], poses, tuple(rest))
    return r.reshape(poses.shape[0], 2, -1).transpose(1, 0, 2).reshape(-1)


def natural_block(block):
    """Block (internal) -> natural values [a, b, d, r, tau..., fx/fx0 - 1, ...] (traceable).

    Only the logs and d's chart change; the normal chart (a, b) and the intrinsics offsets
    stay as they are.
    """
    L = block.shape[0] - 8
    d = distance_from_chart(block[2:3])
    return jnp.concatenate([block[:2], d, jnp.exp(block[3 : 4 + L]), block[4 + L :]])


def natural_names(n_layers, prefix=""):
    names = ["normal_a", "normal_b", "distance", "ratio"]
    names += [f"thickness{i}" for i in range(n_layers)]
    names += ["k_fx", "k_fy", "k_cx", "k_cy"]
    return [prefix + n for n in names]
