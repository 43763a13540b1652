"""Cramér–Rao bound of a rig calibration at the truth: (J^T J / sigma^2)^-1 over the free port groups, the
rig's poses and every frame's board pose, J the exact Jacobian of the refractive residuals of the corners each
camera saw. The ports' bounds are marginal over the poses, which are estimated too."""

from collections.abc import Mapping, Sequence

import numpy as np

import flatport
from flatport._typing import ArrayLike, Pose

from ._params import PortParams
from ._rig_input import RigProblem, check_ports, check_rig_inputs
from ._rig_select import prefixes, rig_names
from ._threads import single_threaded_blas
from ._uncertainty import Uncertainty

FREE_DEFAULT = ("normal", "distance", "ratio", "thickness")


@single_threaded_blas
def rig_cramer_rao_bound(
    cameras: Mapping[str, flatport.RefractiveCamera], cam_from_ref: Mapping[str, tuple[ArrayLike, ArrayLike]],
    frames: Sequence[Mapping[str, tuple[ArrayLike, ArrayLike]]], ref_from_board: Sequence[Pose], sigma_px: float,
    *, shared_port: bool = False, interface: flatport.FlatPort | None = None, free: Sequence[str] = FREE_DEFAULT,
    ports: Mapping[str, Sequence[str]] | None = None,
) -> Uncertainty:  # fmt: skip
    """Cramér–Rao bound of `calibrate_rig`'s estimate at the truth, for Gaussian pixel noise.

    Args:
        cameras: name -> true `RefractiveCamera` (its port in its own frame); the first is the reference.
        cam_from_ref: name -> true (R (3, 3), t (3,)), x_cam = R x_ref + t.
        frames: as `calibrate_rig` takes them; only which corners each camera saw is used (pixels ignored).
        ref_from_board: per frame the true (rvec, tvec), x_ref = R(rvec) x_board + tvec.
        sigma_px: pixel noise per coordinate. shared_port: one interface for every camera, then `interface`
            is its true `FlatPort` in the reference frame (default: the first camera's port).
        free: groups estimated in every port ("normal", "distance", "ratio", "thickness").
        ports: port groups as `calibrate_rig` takes them (each group's port is its first camera's).
    Returns:
        `Uncertainty` with names as `RigResult.std`.
    """
    if not isinstance(cameras, dict) or not all(
        isinstance(c, flatport.RefractiveCamera) for c in cameras.values()
    ):
        raise ValueError("cameras must be a dict mapping each name to its true flatport.RefractiveCamera")
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px must be a positive pixel standard deviation, got {sigma_px!r}")
    names = list(cameras)
    missing = [n for n in names if n not in cam_from_ref]
    if missing:
        raise ValueError(f"cam_from_ref has no pose for camera {missing[0]!r}")
    in_air = {n: (np.asarray(c.K), np.asarray(c.dist)) for n, c in cameras.items()}
    groups = ports
    pnames, members = check_ports(groups, names, bool(shared_port))
    shared = bool(shared_port) or (len(pnames) == 1 and len(names) > 1)
    ports = [cameras[names[m[0]]].port for m in members]
    if shared:
        interface = ports[0] if interface is None else interface
        ports = [interface]
    layers = list(zip(np.asarray(ports[0].thicknesses), np.asarray(ports[0].layer_ratios), strict=True))
    if not shared:
        layers = {
            n: list(zip(np.asarray(p.thicknesses), np.asarray(p.layer_ratios), strict=True))
            for n, p in zip(pnames, ports, strict=True)
        }
    prob = RigProblem(check_rig_inputs(in_air, frames, layers, shared_port, groups))
    poses = np.asarray([np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in ref_from_board], np.float64)
    if poses.shape != (prob.V, 6):
        raise ValueError(f"ref_from_board must hold one (rvec, tvec) per frame ({prob.V}), got {len(poses)}")
    R0, t0 = (np.asarray(a, np.float64) for a in cam_from_ref[names[0]])
    if not (np.allclose(R0, np.eye(3), atol=1e-12) and np.allclose(t0, 0.0, atol=1e-12)):
        raise ValueError(
            f"cam_from_ref[{names[0]!r}] must be the identity: the first camera is the reference"
        )
    rv = flatport.rvecs_from_rotations([cam_from_ref[n][0] for n in names[1:]])
    rig = [np.concatenate([r, np.ravel(cam_from_ref[n][1])]) for r, n in zip(rv, names[1:], strict=True)]
    params = prob.params([PortParams.from_port(p) for p in ports], poses, rig)
    groups = {}
    for k in prob.port_cameras:
        L = prob.n_layers(k)
        gs = []
        for g in free:
            if g not in FREE_DEFAULT:
                raise ValueError(f"free: unknown group {g!r}; use normal, distance, ratio, thickness")
            gs += [f"thickness{i}" for i in range(L)] if g == "thickness" else [g]
        groups[k] = gs
    return prob.uncertainty(params, prob.mask(groups), float(sigma_px), None, prefixes(prob), rig_names(prob))
