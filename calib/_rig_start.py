"""Start values of a rig calibration: pinhole poses per camera and frame, the rig's poses from them, the board
poses in the reference frame, and a coarse search over the port distance.

Seen through a flat port at distance d with ratio r, a point at depth h > d along the normal looks (paraxially)
as far as d + (h - d) / r, with its lateral position kept; so a pinhole pose is moved back along the camera's
axis to h = d + r (h_app - d) for each candidate d, before the rig's poses are averaged from the frames two
cameras share. Cameras that share no frame with the reference are reached through the camera that shares the
most frames with the ones already placed.
"""

import numpy as np

import flatport

from ._init import normalised_coords, robust_pinhole_pose
from ._params import PortParams, held_mask
from ._residuals import INVALID_PENALTY_PX
from ._rig_input import camera_plane, rig_cameras
from ._start import axis_from_coplanarity

OUTLIER_FLOOR_PX = 3.0  # as `_init.initial_poses`: the pinhole misfits a view through a port by a few px
# Candidate port distances for the coarse search, as fractions of the nearest apparent corner depth: a
# housing window (d << the board) to a water surface close above the board (d ~ the board's depth).
DISTANCE_FRACTIONS = (0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.65, 0.8, 0.9, 0.95)
COARSE_FITS = 2  # candidates fitted, the cheapest starts first


# ----------------------------------------------------------------------------------- rotations


def average_rotation(Rs):
    """The rotation nearest (Frobenius) to the mean of rotations (k, 3, 3)."""
    u, _, vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = u @ vt
    if np.linalg.det(R) < 0:
        R = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    return R


# ------------------------------------------------------------------------------------- poses


def _normalised(pixels, K, dist, valid_radius):
    """Undistorted normalised coordinates (M, 2) of pixels; in numpy without distortion (no compilation)."""
    if np.any(dist):
        return normalised_coords(pixels, K, dist, valid_radius)
    y = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([(pixels[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0], y], axis=-1)


def _seen_normalised(inputs, c, valid_radius):
    """(frames camera c saw, their seen board points, their undistorted normalised coordinates)."""
    K, frames = inputs.Ks[c], inputs.frames_of(c)
    objs = [inputs.objs[v][inputs.seen[c][v]] for v in frames]
    imgs = [inputs.imgs[c][v][inputs.seen[c][v]] for v in frames]
    xy_all = _normalised(np.concatenate(imgs), K, inputs.dists[c], valid_radius[c])
    return frames, objs, np.split(xy_all, np.cumsum([len(i) for i in imgs])[:-1])


def pinhole_views(inputs, valid_radius, kept=None):
    """Per camera, {frame: (R, t, centroid)}: the pinhole board-to-camera pose of each frame it saw (DLT on
    its corners, gross pinhole outliers dropped) and its corners' centroid in the board frame. valid_radius:
    each lens' valid range (`distortion_valid_radius`). kept: a list to which, per camera, {frame: (M,) bool}
    is appended (the corners the pose kept, of every corner of the frame's union)."""
    views = []
    for c in range(inputs.C):
        K = inputs.Ks[c]
        frames, objs, xys = _seen_normalised(inputs, c, valid_radius)
        out = {}
        if kept is not None:
            kept.append({})
            kept_c = kept[-1]
        for v, obj, xy in zip(frames, objs, xys, strict=True):
            ok = np.all(np.isfinite(xy), axis=1)
            if ok.sum() < 6:
                raise ValueError(
                    f"frames[{v}][{inputs.names[c]!r}]: only {int(ok.sum())} corners lie inside the lens "
                    "model's valid range; check that camera's K and dist (in-air intrinsics)"
                )
            R, t, keep = robust_pinhole_pose(obj[ok], xy[ok], OUTLIER_FLOOR_PX / float(K[0, 0]))
            out[v] = (R, t, obj.mean(axis=0))
            if kept is not None:
                mask = np.zeros(len(inputs.objs[v]), bool)
                mask[np.flatnonzero(inputs.seen[c][v])[ok]] = keep
                kept_c[v] = mask
        views.append(out)
    return views


def port_axes(prob, valid_radius, ports):
    """{port index: `_start.AxisEstimate` or None}: each of `ports`' axis from Agrawal's coplanarity
    constraint over the frames its first camera saw, in that camera's frame (`_start`)."""
    return {k: axis_from_coplanarity(*_seen_normalised(prob.inputs, k, valid_radius)[1:]) for k in ports}


def nearest_depth(views):
    """Smallest apparent depth (along each camera's axis) of any board centroid [m]."""
    return min(float((R @ cb + t)[2]) for cam in views for R, t, cb in cam.values())


def through_port(views, distance, ratio):
    """The pinhole poses moved back as a port at `distance` (along each camera's axis) with `ratio` says."""
    out = []
    for cam in views:
        moved = {}
        for v, (R, t, cb) in cam.items():
            centre = R @ cb + t
            h = max(centre[2] - distance, 0.0)
            moved[v] = (R, t + np.array([0.0, 0.0, (ratio - 1.0) * h]), cb)
        out.append(moved)
    return out


def _relative(views, a, b, frames):
    """cam_b_from_cam_a (R, t) averaged over frames both saw."""
    Rs = [views[b][v][0] @ views[a][v][0].T for v in frames]
    R = average_rotation(Rs)
    t = np.mean([views[b][v][1] - R @ views[a][v][1] for v in frames], axis=0)
    return R, t


def rig_poses(views, names):
    """cam_from_ref (R, t) per camera (camera 0 the identity), each new camera placed from the placed camera
    it shares the most frames with. ValueError naming a camera no chain of shared frames reaches."""
    placed = {0: (np.eye(3), np.zeros(3))}
    while len(placed) < len(views):
        best = None
        for a in placed:
            for b in range(len(views)):
                if b in placed:
                    continue
                shared = sorted(set(views[a]) & set(views[b]))
                if shared and (best is None or len(shared) > len(best[2])):
                    best = (a, b, shared)
        if best is None:
            lost = [names[b] for b in range(len(views)) if b not in placed]
            raise ValueError(
                f"frames: camera {lost[0]!r} shares no frame with the reference camera {names[0]!r}, directly "
                "or through other cameras, so its pose in the rig cannot be found; add frames it sees together "
                "with a camera of the rig"
            )
        a, b, shared = best
        R_ba, t_ba = _relative(views, a, b, shared)
        R_a, t_a = placed[a]
        placed[b] = (R_ba @ R_a, R_ba @ t_a + t_ba)
    return [placed[c] for c in range(len(views))]


def board_poses(views, rig, inputs):
    """ref_from_board (R (V, 3, 3), t (V, 3)) per frame, from the camera that saw the most of its corners."""
    Rs, ts = [], []
    for v in range(len(inputs.objs)):
        c = max((c for c in range(inputs.C) if v in views[c]), key=lambda c: inputs.seen[c][v].sum())
        R_cb, t_cb, _ = views[c][v]
        R_cr, t_cr = rig[c]
        Rs.append(R_cr.T @ R_cb)
        ts.append(R_cr.T @ (t_cb - t_cr))
    return np.asarray(Rs), np.asarray(ts)


def start_params(prob, views, distance, ratio, thicknesses):
    """A `RigParams` for one candidate distance: ports on their cameras' axes (the shared one on the
    reference camera's), pinhole poses moved back through that port, the rig from them."""
    moved = through_port(views, distance, ratio)
    rig = rig_poses(moved, prob.inputs.names)
    ports = [
        PortParams.from_values([0.0, 0.0, 1.0], distance, ratio, thicknesses[i])
        for i in range(len(prob.port_cameras))
    ]
    R_board, t_board = board_poses(moved, rig, prob.inputs)
    rv = flatport.rvecs_from_rotations(
        np.concatenate([R_board, np.asarray([R for R, _ in rig[1:]]).reshape(-1, 3, 3)])
    )
    V = len(t_board)
    cam_from_ref = [np.concatenate([rv[V + c], t]) for c, (_, t) in enumerate(rig[1:])]
    return prob.params(ports, np.concatenate([rv[:V], t_board], axis=1), cam_from_ref)


def coarse_search(prob, views, ratio, thicknesses, weights=None):
    """Screen candidate distances by the cost of their start (the pinhole poses moved back through that port,
    nothing fitted), then fit the best `COARSE_FITS` with only the distances, board poses and rig free
    (normals on the axes, r at its start); return the best fit, the LM steps spent and that fit's
    cam_from_ref translations (C - 1, 3), the rig's start (for `_rig_global.fit_warnings`). (The pinhole
    poses' own rig is no start to compare with: through 6 cm of air and 6 mm of glass into water it put the
    lab rig's cameras 368 mm apart where they are 450 mm.)

    A candidate that puts a camera on the wrong side of an interface (`feasible`) is skipped, and so is a fit
    the solver could not run; the search fails only when no candidate is left (ValueError).
    The screen costs one residual evaluation per candidate, where a fit costs 6-50 LM steps; on the AquaCal
    scene every candidate's fit reached the same minimum, and the start's cost fell monotonically towards it.
    """
    zmin = nearest_depth(views)
    if not zmin > 0:
        raise ValueError("frames: a board lies behind a camera in its pinhole pose; check the in-air K")
    free = {c: ["distance"] for c in prob.port_cameras}
    starts = [start_params(prob, views, f * zmin, ratio, thicknesses) for f in DISTANCE_FRACTIONS]
    costs = []
    for p in starts:
        ssr = None
        if feasible(prob, p):
            try:
                ssr = host_ssr(prob, p, weights)
            except ValueError:  # the host kernels refuse it: the solve says (try_fit)
                ssr = None
            if ssr is None:
                fit = try_fit(prob, p, held_mask(p), weights)
                ssr = None if fit is None else fit.ssr
        ssr = np.inf if ssr is None else ssr
        costs.append(ssr if np.isfinite(ssr) else np.inf)
    mask = prob.mask(free)
    best, steps, rig = None, 0, None
    for i in np.argsort(costs)[:COARSE_FITS]:
        if not np.isfinite(costs[i]):
            continue
        fit = try_fit(prob, starts[i], mask, weights, loose=True)
        if fit is None:
            continue
        steps += fit.steps
        if np.isfinite(fit.ssr) and feasible(prob, fit.params) and (best is None or fit.ssr < best.ssr):
            best, rig = fit, np.asarray(fit.params.cam_from_ref, np.float64)[:, 3:].copy()
    if best is None:
        raise ValueError(
            "frames: no start puts every camera in front of its port (each camera's interface between it and "
            "the target); check that ports= groups cameras that look through one interface"
        )
    return best, steps, rig


def host_ssr(prob, params, weights=None):
    """The solver's SSR [px^2] at params (`_residuals.view_residuals`: a corner that does not project costs
    INVALID_PENALTY_PX per coordinate), from the cameras' own projection on the host, or None where a port
    has slabs or priors add rows (there the host projection would compile the JAX kernels, and the solve's
    program, loaded already, is cheaper). Where every port is one interface the projection is the native
    loop, one call per camera: AquaCal's 10 starts cost 21 ms each through a 2-step solve and 10 ms here
    (CPU, same process, load ~19; one call per view instead was no faster than the solve)."""
    if getattr(prob, "traced_only", False) or any(prob.n_layers(k) for k in range(prob.C)):
        return None
    w = prob.weights(weights)
    cams, _ = rig_cameras(prob, params)
    total = 0.0
    for c, cam in enumerate(cams):
        xs, ws, imgs = [], [], []
        for v, seen, x in seen_corners(prob, params, c):
            xs.append(x)
            ws.append(np.asarray(w[c])[v, : len(seen)][seen])
            imgs.append(np.asarray(prob.img[c])[v, : len(seen)][seen])
        if not xs:
            continue
        uv, ok = cam.project_with_mask(np.concatenate(xs))  # one call per camera: its overhead is most of it
        e2 = np.where(
            np.asarray(ok),
            np.sum((np.asarray(uv) - np.concatenate(imgs)) ** 2, axis=1),
            2 * INVALID_PENALTY_PX**2,
        )
        total += float(np.sum(np.concatenate(ws) ** 2 * e2))
    return total


def try_fit(prob, start, mask, weights=None, loose=False):
    """prob.fit, or None where the solver refused the iterate (a camera on the wrong side of its port
    raises in the host kernels): an infeasible candidate, skipped by the caller."""
    try:
        return prob.fit(start, mask, weights, loose=loose)
    except ValueError:
        return None


def seen_corners(prob, params, camera):
    """(frame, seen (M_v,) bool, the seen corners (k, 3) in camera `camera`'s frame [m]) for every frame
    that camera saw, at params (numpy)."""
    rvecs, tvecs = prob.poses(params)
    R_b = flatport.rotations_from_rvecs(rvecs)
    rig = np.asarray(params.cam_from_ref, np.float64)
    if camera > 0:  # every camera's rotation at once: one compiled shape
        R_c, t_c = flatport.rotations_from_rvecs(rig[:, :3])[camera - 1], rig[camera - 1, 3:]
    w = np.asarray(prob.w[camera])
    for v, (o, R, t) in enumerate(zip(prob.objs, R_b, tvecs, strict=True)):
        seen = w[v, : len(o)] > 0
        if not seen.any():
            continue
        x = o[seen] @ R.T + t
        if camera > 0:
            x = x @ R_c.T + t_c
        yield v, seen, x


def feasible(prob, params):
    """Whether every camera is on the camera side of its port's first interface (d > 0 in its own frame)
    and every corner it saw lies beyond the port's last interface (a rig the model can be)."""
    leaders = getattr(prob, "leaders", tuple(range(prob.C)))
    for c in range(prob.C):
        n, d = camera_plane(params, c, leaders, prob.shared_port)
        if not (np.isfinite(d) and d > 0):
            return False
        stack = d + float(np.sum(params.port_of(c).thicknesses_numpy()))
        if any(not np.min(x @ n) > stack for _, _, x in seen_corners(prob, params, c)):
            return False
    return True
