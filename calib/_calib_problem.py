"""A calibration problem: C cameras' padded observations of one target, and the helpers to build parameter
trees and masks, fit them, and analyse the fits. A mono calibration is C = 1, a stereo pair C = 2."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import flatport

from ._params import (
    CameraParams,
    PortParams,
    RigParams,
    camera_group_names,
    column_indices,
    flatten,
    get_group,
    held_mask,
    intrinsics_K_numpy,
    port_in_camera,
    reported_entries,
    with_group,
)
from ._problem import check_intrinsics, check_layers, check_views, pad_views
from ._residuals import CameraData, ResidualArgs, RigData, lens_valid_s
from ._solve import LMTolerances, jacobian, residuals_jit, run_lm
from ._uncertainty import covariance


class CalibProblem:
    """Observations of C cameras, padded to (V_pad, M) per camera, and the helpers to fit and analyse them.

    Args:
        objs: list of (M_i, 3) board points per frame (V frames). imgs: per camera, a list of (M_i, 2) pixels
            per frame, row-matched to objs. Ks, dists: per camera, nominal intrinsics and (held) distortion.
        layer_ratios: per camera, the (L,) ratios of its port's slabs (with shared_port: one (L,) array).
        shared_port: every camera looks through one interface stack given in camera 0's frame.
        tolerances: the `LMTolerances` of every fit (default: LMTolerances()).
    """

    def __init__(self, objs, imgs, Ks, dists, layer_ratios, *, shared_port=False, tolerances=None):
        self.tolerances = LMTolerances() if tolerances is None else LMTolerances(*tolerances)
        self.objs = objs
        self.imgs = tuple(imgs)
        self.C = len(self.imgs)
        padded = [pad_views(objs, im) for im in self.imgs]
        self.obj = padded[0][0]
        self.img = tuple(p[1] for p in padded)
        self.w = tuple(p[2] for p in padded)
        self.K = tuple(np.asarray(K, np.float64) for K in Ks)
        self.dist = tuple(np.asarray(d, np.float64) for d in dists)
        self.shared_port = bool(shared_port)
        if self.shared_port:
            self.shared_layer_ratios = np.asarray(layer_ratios, np.float64)
            self.layer_ratios = tuple(np.zeros(0) for _ in range(self.C))
        else:
            self.shared_layer_ratios = None
            self.layer_ratios = tuple(np.asarray(lr, np.float64) for lr in layer_ratios)
        self.s_valid = tuple(lens_valid_s(d) for d in self.dist)
        self.V = len(objs)  # real frames; the arrays hold V_pad >= V (padding: weight 0, pose held)
        self.V_pad = self.obj.shape[0]
        self.may_free_intrinsics = False  # True in a calibration with refine_intrinsics (`_solve.run_lm`)

    def n_layers(self, camera=0):
        return len(self.shared_layer_ratios if self.shared_port else self.layer_ratios[camera])

    def group_names(self, camera=0):
        return camera_group_names(self.n_layers(camera))

    @property
    def n_obs(self):
        """Number of scalar observations (2 per real corner, all cameras)."""
        return int(2 * sum(w.sum() for w in self.w))

    # ------------------------------------------------------------------------------ parameter trees

    def params(self, ports, poses, cam_from_ref=(), intrinsics=None):
        """A `RigParams`: ports (one `PortParams` per camera, or the shared one), (V, 6) board poses of the
        real frames (padding frames repeat them), (C - 1, 6) cam_from_ref, intrinsics offsets per camera
        (default zero)."""
        idx = np.arange(self.V_pad) % self.V
        if intrinsics is None:
            intrinsics = [np.zeros(4) for _ in range(self.C)]
        intr = [np.asarray(k, np.float64) for k in intrinsics]
        own = [None] * self.C if self.shared_port else list(ports)
        return RigParams(
            cameras=tuple(CameraParams(own[c], intr[c]) for c in range(self.C)),
            shared_port=ports[0] if self.shared_port else None,
            cam_from_ref=np.asarray(cam_from_ref, np.float64).reshape(self.C - 1, 6),
            ref_from_board=np.asarray(poses, np.float64)[idx],
        )

    def mask(self, free, poses=True, rig=True):
        """The free mask: `free` a sequence of group names (camera 0) or {camera: groups}; the real frames'
        board poses free if `poses`, cam_from_ref free if `rig`."""
        per_camera = {0: free} if all(isinstance(g, str) for g in free) else dict(free)
        m = held_mask(self._like())
        for c, groups in per_camera.items():
            for g in groups:
                m = with_group(m, g, True, c)
        pose_rows = np.zeros((self.V_pad, 6), bool)
        pose_rows[: self.V] = poses
        m = eqx.tree_at(lambda p: p.ref_from_board, m, pose_rows)
        return with_group(m, "cam_from_ref", bool(rig))

    def hold(self, params, groups, source, camera=0):
        """params with `groups` of `camera` set to their values in the tree `source`."""
        for g in groups:
            params = with_group(params, g, get_group(source, g, camera), camera)
        return params

    def _like(self):
        """A parameter tree of this problem's shapes (values meaningless), for masks."""
        n_ports = 1 if self.shared_port else self.C
        ports = [
            PortParams(np.zeros(2), np.zeros(()), np.zeros(()), np.zeros(self.n_layers(c)))
            for c in range(n_ports)
        ]
        return self.params(ports, np.zeros((self.V, 6)), np.zeros((self.C - 1, 6)))

    # ------------------------------------------------------------------------------------ solving

    def weights(self, weights=None):
        """Per-camera weights: None -> the padding weights; one (V_pad, M) array for a single camera."""
        if weights is None:
            return self.w
        if hasattr(weights, "shape"):
            return (np.asarray(weights),)
        return tuple(np.asarray(w) for w in weights)

    def args(self, start, free, weights=None):
        w = self.weights(weights)
        cams = tuple(
            CameraData(self.K[c], self.dist[c], self.s_valid[c], self.layer_ratios[c], self.img[c], w[c])
            for c in range(self.C)
        )
        data = RigData(self.obj, cams, self.shared_layer_ratios)
        # device_put, not jnp.asarray: that compiles a copy program for every new shape (0.1 s each)
        return jax.device_put(ResidualArgs(start, free, data))

    def fit(self, start, free, weights=None, loose=False):
        """LM from `start` with the entries of the bool tree `free` free: a `Fit` (`_solve.run_lm`)."""
        return run_lm(self.args(start, free, weights), loose, self.tolerances, self.may_free_intrinsics)

    def residuals(self, params, weights=None):
        """Flat weighted residuals (`_residuals.rig_residuals`) at params, numpy."""
        return np.asarray(residuals_jit(params, self.args(params, held_mask(params), weights)))

    def raw_residual_norms(self, params):
        """(C, V, M) unweighted residual norms [px] at params (padding rows zero)."""
        r = self.residuals(params)
        return np.linalg.norm(r.reshape(self.C, self.V_pad, -1, 2), axis=-1)[:, : self.V]

    def reported_port_cameras(self, n):
        """The camera whose port each of the n reported prefixes names: camera c for prefix c."""
        return range(n)

    def uncertainty(
        self, params, free, sigma, weights=None, prefixes=None, rig_names=None, jac=None, intrinsics=None
    ):
        """`Uncertainty` of the ports and intrinsics (prefixes per camera: "" for a single camera) and of
        cam_from_ref (rig_names: a list of 6 names per camera 1..). jac: the Jacobian at params with these
        weights, if known (a fit's `jacobian`), else computed. intrinsics: per prefix, the (camera, prefix)
        pairs whose intrinsics follow its port's entries (`_params.reported_entries`; None: its camera's)."""
        J = jacobian(params, self.args(params, free, weights)) if jac is None else jac
        prefixes = ("",) if prefixes is None else prefixes
        entries, normals = [], []
        per_port = [None] * len(prefixes) if intrinsics is None else intrinsics
        for c, prefix, intr in zip(
            self.reported_port_cameras(len(prefixes)), prefixes, per_port, strict=True
        ):
            e, (ia, ib) = reported_entries(params, prefix, c, intr)
            entries += e
            normals.append((prefix, ia, ib, np.asarray(params.port_of(c).normal_ab, np.float64)))
        rig_cols = column_indices(params).cam_from_ref
        for c, names in enumerate(rig_names or ()):
            entries += [(name, int(col), 1.0) for name, col in zip(names, rig_cols[c], strict=True)]
        return covariance(J, flatten(free), sigma, entries, normals)

    # ------------------------------------------------------------------------------------ results

    def camera(self, params, camera=0):
        """Concrete `RefractiveCamera` of a camera (numpy: no JAX dispatch for a one-off conversion)."""
        lr = self.shared_layer_ratios if self.shared_port else self.layer_ratios[camera]
        port = params.port_of(camera).to_port_numpy(lr)
        if self.shared_port and camera > 0:
            port = port_in_camera(port, jnp.asarray(params.cam_from_ref[camera - 1]))
        K = intrinsics_K_numpy(params.cameras[camera].intrinsics, self.K[camera])
        return flatport.RefractiveCamera(K, self.dist[camera], port)

    def poses(self, params):
        """rvecs, tvecs (V, 3) of the real frames' board poses."""
        p = np.asarray(params.ref_from_board)[: self.V]
        return p[:, :3].copy(), p[:, 3:].copy()


def views_and_problem(object_points, image_points, K, dist, layers, tolerances=None):
    """Validate the inputs and build a one-camera problem; returns (problem, initial thicknesses)."""
    objs, imgs = check_views(object_points, image_points)
    K, dist = check_intrinsics(K, dist)
    thick, lr = check_layers(layers)
    return CalibProblem(objs, (imgs,), (K,), (dist,), (lr,), tolerances=tolerances), thick
