"""The refractive bundle adjustment of a stereo rig over its own video: parameters, exact residuals and the
Levenberg-Marquardt solve (`refine_from_scene` drives it).

Frames: the world is the left camera's frame at frame 0 (that pose is held: the gauge). Frame v's rig pose is
ref_from_world (rvec, t): x_left = R(rvec) x_world + t; the right camera follows by the rig, x_right =
R_rig x_left + t_rig (cv2.stereoCalibrate's convention). Lengths in metres.

    SceneParams
      ports: (PortParams, PortParams)  each camera's port in its own frame (`_params.PortParams`); the water's
                                       ratio is one unknown, camera 0's log_ratio (camera 1's is unused)
      rig: (6,)                        right_from_left: rvec (3,), then the baseline's direction as a chart
                                       (a, b) around the start's direction, and log(baseline / start's)
      anchors: (K, 3)                  the world points of a known length's two tracks (K = 2; K = 0 without
                                       one): shared entries, kept out of the point Schur (`world_points`)
      poses: (V, 6)                    ref_from_world per frame
      points: (P, 3)                   the scene points in the world

Residuals: per camera, each observation's weighted pixel difference (N_c, 2), the exact forward projection
through the port (`_residuals.view_residuals`), then the prior rows, then the known length's two rows (none
without one). The solver's step eliminates the points (`_scene_schur.PointSchur`).

A known length couples two points: its row s (|X_a - X_b| - L) (s = sigma / sd) depends on both, which the
point Schur (one 3x3 block per point, each row on one point) cannot take. So the two tracks' points are
shared entries (`SceneParams.anchors`): their observations' rows and the length's rows depend on the shared
entries and their frame's pose only, the exact Jacobian in the reduced system; their `points` rows have no
observation and decouple, as padding points do.
"""

from functools import partial
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree

import flatport
from flatport._config import kept_executable

from ._params import PortParams, column_indices, distance_from_chart, flatten, thickness_from_chart, unflatten
from ._residuals import view_residuals
from ._scene_schur import PointSchur, normal_system, pairs, reduce_points, scene_basis
from ._solve import CALIB_COMPILER_OPTIONS, GROW_RATIO, MAX_STEPS

# The residuals and the covariance's reduced system run a few times per call: compiled at LLVM's lowest
# optimisation level, which halves their compilation. The solve keeps the default level: at level 0 it
# compiled in 14 s instead of 26 s (a loaded 2-core machine) but each solve ran ~5x slower (3 s instead of
# 0.6 s), no gain over a call's five or six solves.
SCENE_COMPILER_OPTIONS = dict(CALIB_COMPILER_OPTIONS, xla_backend_optimization_level=0)


class SceneParams(eqx.Module):
    """The unknowns of the bundle adjustment (see the module docstring). anchors: None is (0, 3) of rig's
    dtype (no known length; a mask's are bool)."""

    ports: tuple
    rig: jax.Array
    anchors: jax.Array
    poses: jax.Array
    points: jax.Array

    def __init__(self, ports, rig, poses, points, anchors=None):
        self.ports = ports
        self.rig = rig
        self.anchors = np.zeros((0, 3), np.asarray(rig).dtype) if anchors is None else anchors
        self.poses = poses
        self.points = points


class SceneData(NamedTuple):
    """Fixed inputs: per camera K (3, 3), dist, s_valid (the lens' valid squared radius), layer_ratios (L,),
    frame / point indices (N_c,), pixels (N_c, 2), weights (N_c,); the rig's start translation's unit vector
    t_hat and two unit vectors e1, e2 normal to it, the start baseline [m]; prior rows (flat column, mean,
    scale; scale 0 pads)."""

    K: tuple
    dist: tuple
    s_valid: tuple
    layer_ratios: tuple
    frame: tuple
    point: tuple
    pixels: tuple
    weights: tuple
    rig_basis: jax.Array  # (3, 3): rows t_hat, e1, e2
    baseline: jax.Array
    prior_col: jax.Array
    prior_kind: jax.Array  # 1: d (chart), 2: exp (the log-stored ratio), 3: a thickness (chart)
    prior_mean: jax.Array
    prior_scale: jax.Array
    # a known length (`SceneParams.anchors`): the two tracks' point indices (K,), L [m] and sigma_px / sd
    anchor_point: jax.Array = np.zeros(0, np.int32)
    length: jax.Array = np.float64(0.0)
    length_scale: jax.Array = np.float64(0.0)


def rig_rt_numpy(rig, data):
    """`rig_rt` on the host (numpy), for the result."""
    R = flatport.rotations_from_rvecs(np.asarray(rig[:3]))[0]
    b = np.asarray(data.rig_basis)
    direction = b[0] + rig[3] * b[1] + rig[4] * b[2]
    return R, float(data.baseline) * np.exp(float(rig[5])) * direction / np.linalg.norm(direction)


def rig_rt(rig, data):
    """(R, t) of right_from_left from the rig entry (traceable)."""
    R = flatport.rotation_from_rvec(rig[:3])
    b = data.rig_basis
    direction = b[0] + rig[3] * b[1] + rig[4] * b[2]
    t = data.baseline * jnp.exp(rig[5]) * direction / jnp.linalg.norm(direction)
    return R, t


def camera_of(params, c, data):
    """`RefractiveCamera` of camera c (traceable), the water's ratio camera 0's."""
    p = params.ports[c]
    p = eqx.tree_at(lambda q: q.log_ratio, p, params.ports[0].log_ratio)
    return flatport.RefractiveCamera(data.K[c], data.dist[c], p.to_port(data.layer_ratios[c]))


def _prior_rows(flat, data):
    x = flat[data.prior_col]
    chart = jnp.where(data.prior_kind == 1, distance_from_chart(x), thickness_from_chart(x))
    nat = jnp.where(data.prior_kind == 2, jnp.exp(jnp.where(data.prior_kind == 2, x, 0.0)), chart)
    return (nat - data.prior_mean) * data.prior_scale


def _camera_residuals(
    port, K, dist, s_valid, layer_ratios, R_c, t_c, frame, point, pixels, weights, R_all, params, anchor_point
):
    """One camera's weighted pixel residuals (N_c, 2): the world points to the camera by the frame's pose
    and cam_from_ref (R_c, t_c), then the exact projection through its port."""
    X = world_points(params, point, anchor_point)
    x = jnp.einsum("nij,nj->ni", R_all[frame], X) + params.poses[frame, 3:]
    x = x @ R_c.T + t_c[None, :]
    return _project_residuals(port, K, dist, s_valid, layer_ratios, x, pixels, weights)


def _project_residuals(port, K, dist, s_valid, layer_ratios, x, pixels, weights):
    """Weighted pixel residuals (N, 2) of camera-frame points x (N, 3) through the port (`PortParams`)."""
    cam = flatport.RefractiveCamera(K, dist, port.to_port(layer_ratios))
    return view_residuals(cam, x[None], pixels[None], weights[None], s_valid)[0]


def _port_vector(port):
    """A camera's port entries as one vector (4 + L,): normal_ab, distance (chart), log_ratio, thickness (chart)."""
    return jnp.concatenate(
        [port.normal_ab, port.distance[None], port.log_ratio[None], jnp.ravel(port.thickness)]
    )


def _port_of_vector(v):
    return PortParams(v[:2], v[2], v[3], v[4:])


def _projection_blocks(port, K, dist, s_valid, layer_ratios, x, pixels, weights):
    """Residuals (N, 2) of camera-frame points x (N, 3) and their Jacobian blocks on the port's entries
    (N, 2, 4 + L) (`_port_vector`'s order) and on x (N, 2, 3). The projection (the costly part) is
    differentiated once per port entry and camera-frame coordinate, 7 + L tangents (column compression over
    the observations: each row depends on its own point only)."""
    pv = _port_vector(port)
    n_port = pv.shape[0]

    def f(v, xc):
        return _project_residuals(_port_of_vector(v), K, dist, s_valid, layer_ratios, xc, pixels, weights)

    r, lin = jax.linearize(f, pv, x)
    eye_p, eye_x = jnp.eye(n_port, dtype=x.dtype), jnp.eye(3, dtype=x.dtype)
    tp = jnp.concatenate([eye_p, jnp.zeros((3, n_port), x.dtype)])
    tx = jnp.concatenate([jnp.zeros((n_port, 3), x.dtype), eye_x])
    tx = jnp.broadcast_to(tx[:, None, :], (n_port + 3, x.shape[0], 3))
    d = jax.vmap(lin)(tp, tx)  # (n_port + 3, N, 2)
    return r, jnp.transpose(d[:n_port], (1, 2, 0)), jnp.transpose(d[n_port:], (1, 2, 0))


def _stackable(params, data):
    """Whether both cameras' inputs have one shape (then one vmapped camera serves both: the projection is
    traced and compiled once)."""
    shapes = lambda c: jax.tree_util.tree_map(  # noqa: E731
        jnp.shape, (params.ports[c], data.dist[c], data.layer_ratios[c], data.frame[c], data.pixels[c])
    )
    return shapes(0) == shapes(1)


def _plain_residuals(params, data):
    """Flat residuals: camera 0's (N_0, 2), camera 1's (N_1, 2), then the prior rows (traceable)."""
    R_all = jax.vmap(flatport.rotation_from_rvec)(params.poses[:, :3])
    R_rig, t_rig = rig_rt(params.rig, data)
    Rs = (jnp.eye(3, dtype=R_rig.dtype), R_rig)
    ts = (jnp.zeros(3, t_rig.dtype), t_rig)
    # the water's ratio: camera 0's entry for both
    ports = _water_ports(params)
    per_camera = (ports, data.K, data.dist, data.s_valid, data.layer_ratios, Rs, ts, data.frame, data.point,
                  data.pixels, data.weights)  # fmt: skip
    if _stackable(params, data):
        stacked = [jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *x) for x in per_camera]
        r = jax.vmap(_camera_residuals, in_axes=(0,) * 11 + (None,) * 3)(
            *stacked, R_all, params, data.anchor_point
        )
        out = [r.reshape(-1)]
    else:
        out = [
            _camera_residuals(*(x[c] for x in per_camera), R_all, params, data.anchor_point).reshape(-1)
            for c in (0, 1)
        ]
    out.append(_prior_rows(_flat_params(params), data))
    out.append(length_rows(params.anchors, data))
    return jnp.concatenate(out)


def world_points(params, point, anchor_point):
    """The world points (N, 3) of observations of points `point` (N,): a known length's tracks
    (anchor_point (K,)) read `params.anchors`, every other track its row of `params.points` (traceable)."""
    X = params.points[point]
    for k in range(params.anchors.shape[0]):
        X = jnp.where((point == anchor_point[k])[:, None], params.anchors[k][None], X)
    return X


def length_rows(anchors, data):
    """The known length's rows: s (|X_a - X_b| - L) and a zero (rows come in pairs: `_scene_schur.pairs`);
    none without anchors (traceable)."""
    if anchors.shape[0] == 0:
        return jnp.zeros(0, anchors.dtype)
    r = (jnp.linalg.norm(anchors[0] - anchors[1]) - data.length) * data.length_scale
    return jnp.stack([r, jnp.zeros_like(r)])


def n_length_rows(data):
    """How many rows `length_rows` adds: 2 with a known length, else 0."""
    return 2 * int(np.shape(data.anchor_point)[0] > 0)


def _water_ports(params):
    return tuple(eqx.tree_at(lambda q: q.log_ratio, p, params.ports[0].log_ratio) for p in params.ports)


def _flat_params(params):
    return jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(params)])


def _columns(params):
    """`column_indices` from the leaves' shapes (params may be traced)."""
    return column_indices(jax.tree_util.tree_map(lambda x: np.zeros(jnp.shape(x)), params))


def _port_columns(params, c):
    """The flat columns of camera c's `_port_vector` entries (its log_ratio is the water's: camera 0's)."""
    cols = _columns(params)
    pc = cols.ports[c]
    return np.concatenate(
        [
            np.ravel(pc.normal_ab),
            [int(pc.distance)],
            [int(cols.ports[0].log_ratio)],
            np.ravel(pc.thickness),
        ]
    ).astype(np.int32)


def _selection(cols, G):
    """(k, G) one-hot rows: entry i of a block goes to flat column cols[i]."""
    sel = np.zeros((len(cols), G))
    sel[np.arange(len(cols)), cols] = 1.0
    return sel


def residuals_and_jacobian(params, data):
    """(flat residuals, compressed Jacobian (rows, G + 9)) of `scene_residuals`: per row its derivatives on
    the G shared entries (ports, rig), on its frame's pose (6) and on its point (3) (traceable). The
    projection's blocks come from `_projection_blocks`; the rigid motions before it by the chain rule: x_ref = R_v X + t_v, x_cam = R_c x_ref + t_c
    (the rig's for the right camera, the identity for the left)."""
    G = n_shared(params)
    R_all = jax.vmap(flatport.rotation_from_rvec)(params.poses[:, :3])
    dR_all = jax.vmap(jax.jacfwd(flatport.rotation_from_rvec))(params.poses[:, :3])  # (V, 3, 3, 3)
    (R_rig, t_rig), (dR_rig, dt_rig) = rig_rt(params.rig, data), jax.jacfwd(rig_rt)(params.rig, data)
    dtype = R_rig.dtype
    ports = _water_ports(params)
    X, x_ref, x = [], [], []
    for c in (0, 1):
        X.append(world_points(params, data.point[c], data.anchor_point))
        x_ref.append(jnp.einsum("nij,nj->ni", R_all[data.frame[c]], X[c]) + params.poses[data.frame[c], 3:])
    x = [x_ref[0], x_ref[1] @ R_rig.T + t_rig[None, :]]
    per_camera = (ports, data.K, data.dist, data.s_valid, data.layer_ratios, x, data.pixels, data.weights)
    # camera by camera: vmapped over the two cameras, the linearised projection ran 7x slower (0.15 against
    # 0.021 CPU s at 30 frames x 1,500 tracks)
    blocks = [_projection_blocks(*(a[c] for a in per_camera)) for c in (0, 1)]
    cols = _columns(params)
    sel_rig = jnp.asarray(_selection(np.ravel(cols.rig), G), dtype)
    rows_r, rows_J = [], []
    for c, (r, J_port, J_x) in enumerate(blocks):
        frame = data.frame[c]
        JR = J_x @ R_rig if c == 1 else J_x  # on the point in the reference frame
        J_point = JR @ R_all[frame]
        T = jnp.einsum("nijk,nj->nik", dR_all[frame], X[c])  # d(R_v X)/d rvec_v
        J_pose = jnp.concatenate([JR @ T, JR], axis=2)
        Jg = J_port @ jnp.asarray(_selection(_port_columns(params, c), G), dtype)
        if c == 1:
            Jg = Jg + (J_x @ (jnp.einsum("ijk,nj->nik", dR_rig, x_ref[c]) + dt_rig[None])) @ sel_rig
        # a known length's tracks: their point is a shared entry (its columns in the reduced system)
        anchor_cols = np.asarray(cols.anchors).reshape(-1, 3)
        for k in range(anchor_cols.shape[0]):
            on = (data.point[c] == data.anchor_point[k])[:, None, None]
            Jg = Jg + jnp.where(on, J_point, 0.0) @ jnp.asarray(_selection(anchor_cols[k], G), dtype)
            J_point = jnp.where(on, 0.0, J_point)
        rows_r.append(r.reshape(-1))
        rows_J.append(jnp.concatenate([Jg, J_pose, J_point], axis=2).reshape(-1, G + 9))
    flat = _flat_params(params)
    prior = lambda g: _prior_rows(jnp.concatenate([g, flat[G:]]), data)  # noqa: E731
    J_prior = jax.jacfwd(prior)(flat[:G])
    rows_r.append(prior(flat[:G]))
    rows_J.append(jnp.concatenate([J_prior, jnp.zeros((J_prior.shape[0], 9), dtype)], axis=1))
    a_cols = np.ravel(cols.anchors).astype(np.int32)
    length = lambda g: length_rows(g[a_cols].reshape(-1, 3), data)  # noqa: E731
    J_length = jax.jacfwd(length)(flat[:G])
    rows_r.append(length(flat[:G]))
    rows_J.append(jnp.concatenate([J_length, jnp.zeros((J_length.shape[0], 9), dtype)], axis=1))
    return jnp.concatenate(rows_r), jnp.concatenate(rows_J)


@jax.custom_jvp
def scene_residuals(params, data):
    """Flat residuals: camera 0's (N_0, 2), camera 1's (N_1, 2), then the prior rows (traceable). Its
    derivative is the compressed Jacobian of `residuals_and_jacobian` applied to the tangent (the same
    derivative, computed observation by observation)."""
    return _plain_residuals(params, data)


@scene_residuals.defjvp
def _scene_residuals_jvp(primals, tangents):
    params, data = primals
    dparams = tangents[0]
    r, Jc = residuals_and_jacobian(params, data)
    G = n_shared(params)
    J2, frame, point = pairs(Jc, *_row_indices_traced(data))
    shared = (dparams.ports, dparams.rig, dparams.anchors)
    dg = jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(shared)])
    # one gather per observation (not per row): reading the Jacobian with G + 9 tangents then took 0.064
    # CPU s instead of 0.145 (30 frames x 1,500 tracks)
    local = jnp.concatenate([dparams.poses[frame], dparams.points[point]], axis=1)  # (rows / 2, 9)
    dr = Jc[:, :G] @ dg + jnp.einsum("nrk,nk->nr", J2[..., G:], local).reshape(-1)
    return r, dr


def _row_indices_traced(data):
    extra = data.prior_col.shape[0] + n_length_rows(data)
    frame = jnp.concatenate([jnp.repeat(f, 2) for f in data.frame] + [jnp.zeros(extra, jnp.int32)])
    point = jnp.concatenate([jnp.repeat(p, 2) for p in data.point] + [jnp.zeros(extra, jnp.int32)])
    return frame, point


def row_indices(data):
    """(frame, point) of every residual row (prior and length rows: 0, 0; their pose and point columns are
    zero)."""
    extra = len(data.prior_col) + n_length_rows(data)
    frame = np.concatenate([np.repeat(np.asarray(f), 2) for f in data.frame] + [np.zeros(extra, int)])
    point = np.concatenate([np.repeat(np.asarray(p), 2) for p in data.point] + [np.zeros(extra, int)])
    return frame.astype(np.int32), point.astype(np.int32)


class SceneArgs(NamedTuple):
    start: SceneParams  # also the value of every held entry
    free: SceneParams  # bool leaves
    data: SceneData
    frame: jax.Array  # (rows,) each residual row's frame
    point: jax.Array  # (rows,) each residual row's point


def n_shared(params):
    """G: the entries before the poses in the flat vector (ports, rig and a known length's anchors)."""
    shared = (params.ports, params.rig, params.anchors)
    return sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(shared))


def _flat(args):
    y0, unravel = ravel_pytree(args.start)
    free, _ = ravel_pytree(args.free)
    y0s = y0

    def fn(y, a):
        return scene_residuals(unravel(jnp.where(free, y, y0s)), a.data)

    return fn, y0


@partial(jax.jit, compiler_options=CALIB_COMPILER_OPTIONS)
def _solve(args, tol):
    fn, y0 = _flat(args)
    G, V, P = n_shared(args.start), args.start.poses.shape[0], args.start.points.shape[0]
    solver = optx.LevenbergMarquardt(
        rtol=tol[0], atol=tol[1], linear_solver=PointSchur(args.frame, args.point, G, V, P)
    )
    solver = eqx.tree_at(lambda s: s.search, solver, optx.ClassicalTrustRegion(high_cutoff=GROW_RATIO))
    sol = optx.least_squares(fn, solver, y0, args=args, throw=False, max_steps=MAX_STEPS)
    f_info = sol.state.f_info
    compressed = jax.vmap(f_info.jac.mv)(jnp.asarray(scene_basis(G, V, P))).T
    return sol.value, sol.result._value, sol.stats["num_steps"], f_info.residual, compressed


@partial(jax.jit, static_argnums=(3, 4, 5), compiler_options=SCENE_COMPILER_OPTIONS)
def _reduced_information(Jc, frame, point, G, V, P, dg2, dp2, dx2):
    """S = A - B C^-1 B' of the undamped normal equations (held columns given 1 on the diagonal, where their
    rows and columns are zero: they decouple), the information on the shared entries and poses marginal over
    the points."""
    A, B, C = normal_system(Jc, frame, point, G, V, P, dg2, dp2, dx2)
    return reduce_points(A, B, C)[0]


@partial(jax.jit, compiler_options=SCENE_COMPILER_OPTIONS)
def _residuals_at(params, data):
    return (scene_residuals(params, data),)


# A new process with the persistent compilation cache on (the `flatport` command turns it on) loads these two
# programs instead of tracing them (`kept_executable`): tracing the solve costs about what compiling it does
_solve_kept = kept_executable(_solve, CALIB_COMPILER_OPTIONS)
_residuals_kept = kept_executable(_residuals_at, SCENE_COMPILER_OPTIONS)


def residuals(params, data):
    return np.asarray(_residuals_kept(params, data)[0])


class SceneFit(NamedTuple):
    params: SceneParams  # numpy leaves, held entries at their start
    residuals: np.ndarray
    compressed: np.ndarray  # (rows, G + 9) Jacobian at params (held columns zero)
    success: bool
    message: str
    steps: int


def solve(args, tol):
    """LM from args.start (held entries at their start value): a `SceneFit`."""
    free, y0 = flatten(args.free), flatten(args.start)
    y, code, steps, r, Jc = _solve_kept(jax.device_put(args), np.asarray(tol, np.float64))
    params = unflatten(args.start, np.where(free, np.asarray(y), y0))
    code = int(code)
    success = code == int(optx.RESULTS.successful._value)
    message = "" if success else optx.RESULTS._index_to_message[code]
    return SceneFit(params, np.asarray(r), np.asarray(Jc), success, message, int(steps))


def reduced_information(fit, args):
    """(n_a, n_a) information (J^T J, unscaled) on [shared entries, poses], marginal over the points; held
    columns (and padding frames) decouple with 1 on the diagonal."""
    start = args.start
    G, V, P = n_shared(start), start.poses.shape[0], start.points.shape[0]
    free = flatten(args.free)
    held_g = (~free[:G]).astype(float)
    held_p = (~free[G : G + 6 * V]).astype(float).reshape(V, 6)
    # points without two inlier rays (padding, rejected tracks): their columns decouple too
    Jx = fit.compressed[:, G + 6 :]
    cx = np.zeros(P)
    np.add.at(cx, np.asarray(args.point), np.sum(Jx * Jx, axis=1))
    dead = (cx == 0).astype(float)
    dx2 = np.repeat(dead[:, None], 3, axis=1)
    S = _reduced_information(fit.compressed, args.frame, args.point, G, V, P, held_g, held_p, dx2)
    return np.asarray(S), free[: G + 6 * V]
