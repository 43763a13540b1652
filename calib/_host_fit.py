"""Levenberg–Marquardt on the host for the calibrations the native kernels take: every port one interface
(no slabs), r > 1, the native kernels built and on.

The residuals are `_residuals.rig_residuals`'s, computed with `flatport.project_numpy` (one C++ loop per
camera and batch); the Jacobian is by forward differences: the board poses' columns six at a time (a frame's
pose moves only that frame's corners), all six perturbations in one projection per camera, and each other
column through the cameras it moves. The damped normal equations are kept as frame blocks and solved by the
Schur complement over the board poses (`_Normal`): only small products and solves.

This replaces the traced optimistix solve, whose tracing and compilation (~3 s) were most of a calibration's
first call, by code that needs neither; `_solve` stays the reference and runs every other problem (and all
problems with FLATPORT_NATIVE=0). Nielsen's damping update; termination is `_solve`'s Cauchy test with the
same `LMTolerances`.
"""

import time

import numpy as np

import flatport

from ._params import DISTANCE_FLOOR, column_indices, flatten, intrinsics_K_numpy, unflatten
from ._residuals import INVALID_PENALTY_PX
from ._solve import MAX_STEPS, Fit

# Forward-difference step, relative to max(1, |x|): about sqrt(eps), which balances the O(h) truncation against
# the O(eps / h) rounding of pixel coordinates ~1e3 px (Jacobian entries to ~1e-7 relative: the LM steps and
# the sigmas need a few digits; central differences cost twice the projections for digits nobody reads).
FD_STEP = 1.5e-8
# Initial damping, relative to the largest diagonal entry of J^T J: Madsen & Nielsen's tau for a start believed
# good (1e-6; they give 1e-3 for a poor one). Every fit here starts from a pinhole or an earlier fit: on the
# AquaCal scene (3 noise draws, shared and per-camera ports) 1e-3 took 548 LM steps in all, 1e-6 about 300 and
# optimistix 539.
LAMBDA_START = 1e-6


def host_ready(prob, params):
    """Whether `prob` at `params` runs on the host: native kernels on, no slabs, r > 1 for every port."""
    if not flatport.native_kernels_enabled():
        return False
    return all(p.n_layers == 0 and float(p.log_ratio) > 0 for p in _ports(params))


def _ports(tree):
    return ([tree.shared_port] if tree.shared_port is not None else []) + [
        c.port for c in tree.cameras if c.port is not None
    ]


def residuals_and_valid(prob, params, weights):
    """`rig_residuals` at params (flat, camera-major, weighted) and each entry's validity, in numpy."""
    layout = _Layout(prob, params, params, weights)
    x = flatten(params)
    in_ref = layout.points(x)
    out = [layout.camera_residuals(x, c, in_ref) for c in range(prob.C)]
    return np.concatenate([r for r, _ in out]), np.concatenate([ok for _, ok in out])


class _Layout:
    """Where each parameter sits in the flat vector, which residual rows and cameras it moves, and the
    residuals of parts of the rig at a flat vector x."""

    def __init__(self, prob, start, free, weights):
        self.prob = prob
        self.weights = prob.weights(weights)
        self.free = flatten(free).astype(bool)
        cols = column_indices(start)
        self.pose_cols = np.asarray(cols.ref_from_board)  # (V_pad, 6)
        self.rig_cols = np.asarray(cols.cam_from_ref).reshape(-1, 6)
        self.shared = prob.shared_port
        self.port_cols = [self._port_cols(cols.port_of(c)) for c in range(prob.C)]
        self.intr_cols = [np.asarray(c.intrinsics) for c in cols.cameras]
        V_pad, M = prob.obj.shape[:2]
        self.per_camera = V_pad * M * 2
        self.frame_rows = np.arange(V_pad * M * 2).reshape(V_pad, -1)  # (V_pad, 2 M): frame v's rows
        # frame v's rows in every camera's block of the flat residuals
        self.frame_rows_all = np.arange(prob.C)[:, None, None] * self.per_camera + self.frame_rows[None]
        self.frame_rows_all = self.frame_rows_all.transpose(1, 0, 2).reshape(V_pad, -1)
        # the cameras each non-pose column moves
        self.movers = {}
        for c in range(prob.C):
            own = self._flat(self.port_cols[c]) + [int(k) for k in self.intr_cols[c]]
            rig = [int(k) for k in self.rig_cols[c - 1]] if c > 0 else []
            for k in own + rig:
                self.movers.setdefault(k, set()).add(c)

    @staticmethod
    def _port_cols(port):
        return (np.asarray(port.normal_ab), int(np.ravel(port.distance)[0]), int(np.ravel(port.log_ratio)[0]))

    @staticmethod
    def _flat(port_cols):
        ab, d, r = port_cols
        return [int(ab[0]), int(ab[1]), d, r]

    def points(self, x, poses=None):
        """Board points in the reference frame (..., V_pad, M, 3) for poses (..., V_pad, 6) (default: x's)."""
        poses = x[self.pose_cols] if poses is None else poses
        R = flatport.rotations_from_rvecs(poses[..., :3].reshape(-1, 3)).reshape(poses.shape[:-1] + (3, 3))
        return np.einsum("...vij,vmj->...vmi", R, self.prob.obj) + poses[..., None, 3:]

    def camera_model(self, x, c):
        """(K, unit normal, d, r, R, t) of camera c at x: its port in its own frame and its pose cam_from_ref."""
        ab, d_col, r_col = self.port_cols[c]
        normal = np.array([x[ab[0]], x[ab[1]], 1.0])
        normal = normal / np.sqrt(normal @ normal)
        d, ratio = max(float(x[d_col]), DISTANCE_FLOOR), float(np.exp(x[r_col]))
        R, t = np.eye(3), np.zeros(3)
        if c > 0:
            rig = x[self.rig_cols[c - 1]]
            R, t = flatport.rotations_from_rvecs(rig[:3])[0], rig[3:]
            if self.shared:  # the shared plane {n . x_ref = d} seen from camera c (`port_in_camera`)
                normal = R @ normal
                d = d + normal @ t
        K = intrinsics_K_numpy(x[self.intr_cols[c]], self.prob.K[c])
        return K, normal, d, ratio, R, t

    def camera_residuals(self, x, c, in_ref):
        """Camera c's weighted residuals and validity, flat per copy of the points: in_ref (..., V_pad, M, 3)."""
        K, normal, d, ratio, R, t = self.camera_model(x, c)
        pts = in_ref if c == 0 else in_ref @ R.T + t
        uv, ok = flatport.project_numpy(K, self.prob.dist[c], normal, d, ratio, pts.reshape(-1, 3))
        shape = pts.shape[:-1]
        ok = ok.reshape(shape)
        r = np.where(ok[..., None], uv.reshape(shape + (2,)) - self.prob.img[c], INVALID_PENALTY_PX)
        lead = shape[:-2]
        r = (r * self.weights[c][..., None]).reshape(lead + (-1,))
        return r, np.repeat(ok.reshape(lead + (-1,)), 2, axis=-1)

    def residuals(self, x):
        in_ref = self.points(x)
        out = [self.camera_residuals(x, c, in_ref) for c in range(self.prob.C)]
        return np.concatenate([r for r, _ in out]), np.concatenate([ok for _, ok in out])

    def steps(self, x, cols):
        return FD_STEP * np.maximum(1.0, np.abs(x[cols]))

    def jacobian(self, x, r0, ok0):
        """(n_residuals, n_params) forward differences at x (held columns zero)."""
        prob, J = self.prob, np.zeros((r0.size, x.size))
        n, V_pad = self.per_camera, len(self.frame_rows)
        # board poses: component k of every free frame at once, the 6 components in one batch
        pose_free = self.free[self.pose_cols]  # (V_pad, 6)
        h = self.steps(x, self.pose_cols) * pose_free
        batch = np.repeat(x[self.pose_cols][None], 6, axis=0)
        for k in range(6):
            batch[k, :, k] += h[:, k]
        in_ref = self.points(x, batch)  # (6, V_pad, M, 3)
        for c in range(prob.C):
            r, ok = self.camera_residuals(x, c, in_ref)
            base = slice(c * n, (c + 1) * n)
            r = r.reshape(6, V_pad, -1) - r0[base].reshape(V_pad, -1)
            ok = ok.reshape(6, V_pad, -1) & ok0[base].reshape(V_pad, -1)
            for k in range(6):
                for v in np.flatnonzero(pose_free[:, k]):
                    J[c * n + self.frame_rows[v], self.pose_cols[v, k]] = np.where(
                        ok[k, v], r[k, v] / h[v, k], 0.0
                    )
        # every other free column, through the cameras it moves
        base_ref = self.points(x)
        for col in np.flatnonzero(self.free):
            col = int(col)
            if col not in self.movers:
                continue
            hc = float(self.steps(x, np.array([col]))[0])
            xp = x.copy()
            xp[col] += hc
            for c in self.movers[col]:
                rows = slice(c * n, (c + 1) * n)
                rp, okp = self.camera_residuals(xp, c, base_ref)
                J[rows, col] = np.where(okp & ok0[rows], (rp - r0[rows]) / hc, 0.0)
        return J

    def normal_equations(self, J, r, m):
        """The damped normal equations over the free columns m, as `_Normal` blocks."""
        return _Normal(self, J, r, m)


class _Normal:
    """J^T J and J^T r over the free columns, block-arrow: per frame its pose block U (6, 6) and its coupling
    W (6, S) to the S columns every frame shares (ports, rig poses, intrinsics), and their block Vs (S, S).
    A damped step eliminates the pose blocks (the Schur complement, as in bundle adjustment): only 6x6 and
    S x S systems, no large product or solve (OpenBLAS's threads made those 5-30x slower on a loaded 2-core
    machine)."""

    def __init__(self, layout, J, r, m):
        self.m = m
        self.shared = np.array([k for k in np.flatnonzero(m) if k in layout.movers], int)
        frames = [v for v in range(len(layout.frame_rows)) if m[layout.pose_cols[v]].any()]
        self.frames = frames
        self.pose_cols = layout.pose_cols[frames] if frames else np.zeros((0, 6), int)
        self.pose_free = m[self.pose_cols]
        S = self.shared.size
        Fn = len(frames)
        self.U, self.W = np.zeros((Fn, 6, 6)), np.zeros((Fn, 6, S))
        self.gv, self.Vs, self.gs = np.zeros((Fn, 6)), np.zeros((S, S)), np.zeros(S)
        for i, v in enumerate(frames):
            rows = layout.frame_rows_all[v]
            P = J[np.ix_(rows, self.pose_cols[i])] * self.pose_free[i]
            Q = J[np.ix_(rows, self.shared)]
            rv = r[rows]
            self.U[i], self.W[i], self.gv[i] = P.T @ P, P.T @ Q, P.T @ rv
            self.Vs += Q.T @ Q
            self.gs += Q.T @ rv
        # pose entries without a free column (none in practice: a frame's pose is free or held whole) get an
        # identity row, so their step is zero
        held = ~self.pose_free
        self.U[held[:, :, None] & np.eye(6, dtype=bool)[None]] = 1.0

    def max_diagonal(self):
        diag = [np.diagonal(self.U, axis1=1, axis2=2)[self.pose_free], np.diag(self.Vs)]
        return max((float(np.max(d)) for d in diag if d.size), default=1.0)

    def gradient(self):
        """J^T r in the order of the free flat columns."""
        return self._scatter(self.gv, self.gs)

    def _scatter(self, per_frame, shared):
        out = np.zeros(self.m.size)
        out[self.pose_cols[self.pose_free]] = per_frame[self.pose_free]
        out[self.shared] = shared
        return out[self.m]

    def step(self, lam):
        """The damped Gauss-Newton step -(J^T J + lam I)^-1 J^T r (free columns), and delta^T J^T J delta."""
        Ud = self.U + lam * np.eye(6)[None]
        X = np.linalg.solve(Ud, np.concatenate([self.W, self.gv[..., None]], axis=2))  # (F, 6, S + 1)
        Uw, Ug = X[..., :-1], X[..., -1]
        red = self.Vs + lam * np.eye(self.shared.size) - np.einsum("fis,fit->st", self.W, Uw)
        rhs = -self.gs + np.einsum("fis,fi->s", self.W, Ug)
        ds = np.linalg.solve(red, rhs) if self.shared.size else np.zeros(0)
        dv = -Ug - np.einsum("fis,s->fi", Uw, ds)
        dv = dv * self.pose_free
        quad = np.einsum("fi,fij,fj->", dv, self.U * self.pose_free[:, None, :], dv)
        quad += 2.0 * np.einsum("fi,fis,s->", dv, self.W, ds) + ds @ self.Vs @ ds
        return self._scatter(dv, ds), float(quad)


def run_lm_host(prob, start, free, weights=None, loose=False, tolerances=None):
    """`_solve.run_lm` of the same problem on the host: a `Fit` (params with numpy leaves, held entries at
    their start value; residuals and the Jacobian at the solution, held columns zero)."""
    t0 = time.perf_counter()
    tl = prob.tolerances if tolerances is None else tolerances
    rtol, atol = (tl.loose_rtol, tl.loose_atol) if loose else (tl.rtol, tl.atol)
    P = _Layout(prob, start, free, weights)
    m = P.free
    x = flatten(start)
    r, ok = P.residuals(x)
    J = P.jacobian(x, r, ok)
    cost = r @ r
    lam, nu = None, 2.0
    success, steps = False, 0
    while steps < MAX_STEPS and m.any():
        steps += 1
        normal = P.normal_equations(J, r, m)
        g = normal.gradient()
        if lam is None:
            lam = LAMBDA_START * max(normal.max_diagonal(), 1e-300)
        try:
            step, quad = normal.step(lam)
        except np.linalg.LinAlgError:
            lam, nu = lam * nu, nu * 2.0
            continue
        x_new = x.copy()
        x_new[m] += step
        r_new, ok_new = P.residuals(x_new)
        cost_new = r_new @ r_new
        predicted = -(2.0 * g @ step + quad)
        small_step = bool(np.all(np.abs(step) <= atol + rtol * np.abs(x[m])))
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if np.isfinite(cost_new) and rho > 0:
            small_change = bool(np.all(np.abs(r_new - r) <= atol + rtol * np.abs(r_new)))
            x, r, ok, cost = x_new, r_new, ok_new, cost_new
            J = P.jacobian(x, r, ok)
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if small_step and small_change:
                success = True
                break
        elif small_step:  # the model's step is below the tolerance: no better point within it
            success = True
            break
        else:
            lam, nu = lam * nu, nu * 2.0
    success = success or not m.any()
    J[:, ~m] = 0.0
    message = "" if success else "max_steps_reached"
    return Fit(unflatten(start, x), r, success, message, steps, time.perf_counter() - t0, J)
