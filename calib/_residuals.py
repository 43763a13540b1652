"""Refractive reprojection residuals of a rig calibration, as a function of the `RigParams` tree.

Held parameters are replaced by their start value (`tree_where` with the free mask), so their Jacobian
columns vanish and one compiled solver serves every nested model. Residuals are [camera 0's, camera 1's,
...], each (V, M, 2) weighted pixel differences flattened.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import flatport

from ._blockjac import blockwise
from ._params import RigParams, group_port, intrinsics_K, port_in_camera, tree_where
from ._priors import prior_residuals, with_prior_rows

# Residual [px] of a corner whose projection does not exist at the current iterate (point behind the port,
# total internal reflection): large and constant, so LM rejects steps that lose corners.
INVALID_PENALTY_PX = 1e3


class CameraData(NamedTuple):
    """One camera's fixed inputs: nominal K0 (3, 3), distortion (held), the lens' valid range s_valid
    (squared radius), its port's layer ratios (L,) (unused with a shared port), and its observations
    image_points (V, M, 2) with weights (V, M) (1 real, 0 padding or rejected, fractional when robust)."""

    K0: jax.Array
    dist: jax.Array
    s_valid: jax.Array
    layer_ratios: jax.Array
    image_points: jax.Array
    weights: jax.Array


class RigData(NamedTuple):
    """Board points (V, M, 3) per frame, each camera's `CameraData`, and the shared port's layer ratios
    (None when every camera has its own port)."""

    object_points: jax.Array
    cameras: tuple
    shared_layer_ratios: jax.Array | None = None
    priors: object = None  # `_priors.PriorRows`: Gaussian prior terms, rows in frame 0's block (issue 25)
    # every camera's intrinsics offsets (4,) where none is free in a solve (`_solve.run_lm`): the parameters
    # then hold (0,) leaves in their place, so that the Jacobian has no columns for them
    held_intrinsics: tuple | None = None


class ResidualArgs(NamedTuple):
    """The solver's args: start (also the value of every held entry), free (bool tree), and the data."""

    start: RigParams
    free: RigParams
    data: RigData


def pose_points(poses, obj):
    """Board points (V, M, 3) to the reference frame with poses (V, 6) = (rvec, tvec) per view."""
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
    xy_d = flatport.distort(jnp.where(ok[:, None], xy, 0.0), camera.dist)
    K = camera.K
    u = K[0, 0] * xy_d[:, 0] + K[0, 1] * xy_d[:, 1] + K[0, 2]
    v = K[1, 1] * xy_d[:, 1] + K[1, 2]
    return jnp.stack([u, v], axis=-1), ok


def lens_valid_s(dist):
    """Squared valid radius of the lens model (inf when unlimited), computed once outside the solver."""
    # device_put, not jnp.asarray: that compiles a copy program the first time
    return jax.device_put(np.float64(float(flatport.distortion_valid_radius(np.asarray(dist))) ** 2))


def view_residuals(camera, pts_cam, img, w, s_valid):
    """Weighted pixel residuals (V, M, 2) of camera-frame points (V, M, 3) against pixels (V, M, 2)."""
    V, M = img.shape[:2]
    uv, ok = project(camera, pts_cam.reshape(-1, 3), s_valid)
    uv, ok = uv.reshape(V, M, 2), ok.reshape(V, M)
    r = jnp.where(ok[..., None], uv - img, INVALID_PENALTY_PX)
    return r * w[..., None]


def camera_port(params, camera, data):
    """`FlatPort` (traceable) that camera `camera` looks through, in its own frame: its own port, its group's
    (`group_port`), or the shared one."""
    own = params.cameras[camera].port
    if own is not None:
        return own.to_port(data.cameras[camera].layer_ratios)
    if params.cameras[camera].leader >= 0:  # a port group: its leader's port (rigs, issue 25)
        return group_port(params, camera, data.cameras[params.cameras[camera].leader].layer_ratios)
    port = params.shared_port.to_port(data.shared_layer_ratios)
    return port if camera == 0 else port_in_camera(port, params.cam_from_ref[camera - 1])


def rig_camera(params, camera, data):
    """`RefractiveCamera` of camera `camera` (traceable), its port in its own frame."""
    cam_data = data.cameras[camera]
    K = intrinsics_K(camera_intrinsics(params, camera, data), cam_data.K0)
    return flatport.RefractiveCamera(K, cam_data.dist, camera_port(params, camera, data))


def camera_intrinsics(params, camera, data):
    """Camera `camera`'s intrinsics offsets (4,): its parameters', or the held ones of `data`."""
    if data.held_intrinsics is not None:
        return data.held_intrinsics[camera]
    return params.cameras[camera].intrinsics


def with_held_intrinsics(params, data):
    """params with the held intrinsics of `data` in place of their (0,) leaves (params as they are without)."""
    if data.held_intrinsics is None:
        return params
    cams = tuple(
        eqx.tree_at(lambda c: c.intrinsics, c, k)
        for c, k in zip(params.cameras, data.held_intrinsics, strict=True)
    )
    return eqx.tree_at(lambda p: p.cameras, params, cams)


def _signature(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(jnp.shape(x) for x in leaves)


def _stacked_core(shared, poses, data, ports):
    """`_rig_core` with the projection vmapped over the cameras: traced and compiled once, not once per camera
    (a rig of C cameras compiles about as fast as one camera). The ports (`camera_port`, each in its camera's
    frame) are built per camera, a few small operations each, so that own ports, port groups and a shared
    port all stack (the lab rig's port groups compiled four projections before: its empty-cache call took
    26.8 CPU s, now 15.4; warm 1.16 -> 0.87 s). Camera 0 gets the identity pose, which rotation_from_rvec
    maps to exactly the identity."""
    points_in_ref = pose_points(poses, data.object_points)
    V = poses.shape[0]
    stack = lambda *xs: jnp.stack(xs)  # noqa: E731
    rigs = jnp.concatenate([jnp.zeros((1, 6), poses.dtype), shared.cam_from_ref])
    intrinsics = jnp.stack([camera_intrinsics(shared, c, data) for c in range(len(data.cameras))])
    cams = jax.tree_util.tree_map(stack, *data.cameras)
    fps = jax.tree_util.tree_map(stack, *ports)

    def one(rig, intr, fp, cam_data):
        R = flatport.rotation_from_rvec(rig[:3])
        pts = jnp.einsum("ij,vmj->vmi", R, points_in_ref) + rig[None, None, 3:]
        cam = flatport.RefractiveCamera(intrinsics_K(intr, cam_data.K0), cam_data.dist, fp)
        r = view_residuals(cam, pts, cam_data.image_points, cam_data.weights, cam_data.s_valid)
        return r.reshape(V, -1)

    r = jax.vmap(one)(rigs, intrinsics, fps, cams)  # (C, V, S)
    return jnp.transpose(r, (1, 0, 2)).reshape(V, -1)


def _rig_core(shared, poses, data):
    """Residuals (V, C S) of all cameras, grouped by view (the block structure `blockwise` uses)."""
    C = len(data.cameras)
    ports = [camera_port(shared, c, data) for c in range(C)]
    # every camera's port and data of one shape: one vmapped camera serves all
    if C > 1 and len({_signature((p, d)) for p, d in zip(ports, data.cameras, strict=True)}) == 1:
        return _stacked_core(shared, poses, data, ports)
    points_in_ref = pose_points(poses, data.object_points)
    V = poses.shape[0]
    out = []
    for c, cam_data in enumerate(data.cameras):
        pts = points_in_ref
        if c > 0:
            rig = shared.cam_from_ref[c - 1]
            R = flatport.rotation_from_rvec(rig[:3])
            pts = jnp.einsum("ij,vmj->vmi", R, points_in_ref) + rig[None, None, 3:]
        K = intrinsics_K(camera_intrinsics(shared, c, data), cam_data.K0)
        cam = flatport.RefractiveCamera(K, cam_data.dist, ports[c])
        r = view_residuals(cam, pts, cam_data.image_points, cam_data.weights, cam_data.s_valid)
        out.append(r.reshape(V, -1))
    return out[0] if len(out) == 1 else jnp.concatenate(out, axis=1)


_rig_blockwise = blockwise(_rig_core)


def _rig_residuals_with(core, params, args):
    # core's rows are frame-major; the flat residual vector is camera-major (2 C V M,)
    params = tree_where(args.free, params, args.start)
    poses = params.ref_from_board
    r = core(params.without_board_poses(), poses, args.data)
    r = r.reshape(poses.shape[0], len(args.data.cameras), -1)
    if args.data.priors is not None:
        r = with_prior_rows(r, prior_residuals(with_held_intrinsics(params, args.data), args.data.priors))
    return r.transpose(1, 0, 2).reshape(-1)


def rig_residuals(params, args):
    """Flat residuals (2 C V M,) at params (held entries taken from args.start); args a `ResidualArgs`."""
    return _rig_residuals_with(_rig_blockwise, params, args)


def plain_rig_residuals(params, args):
    """`rig_residuals` without the block-structured JVP (the reference its tests compare with)."""
    return _rig_residuals_with(_rig_core, params, args)
