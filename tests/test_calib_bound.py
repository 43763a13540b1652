"""The calibration's Cramér–Rao bound, checked independently of the code that computes it.

1. Against a second construction: the Fisher information J^T J / sigma^2 from a central-difference Jacobian of
   the public residuals (`flatport.RefractiveCamera.project` of the board points moved by
   `flatport.rotation_from_rvec`, minus the observed pixels), each parameter written out here; its inverse
   equals `calib.cramer_rao_bound` (one housing) and `calib.rig_cramer_rao_bound` (two cameras behind one
   shared port) to BOUND_FD_REL (1e-7; measured <= 9.3e-9). calib's bound comes from its own forward-mode Jacobian of its own residuals,
   in its own parametrisation (log ratio, charted distance): nothing is shared but the projection.
2. Against the truth, by Monte Carlo: the estimates' spread over noise draws, in units of the bound (the RMS
   of error / sigma_CRB per parameter), within 1 +- BOUND_SPREAD_TOL. The 30-seed sweeps run in the slow
   test below (`pytest -m slow tests/test_calib_bound.py`, which `.ci/run` runs after `make test`) and in the
   benchmark section `calibration_bound` (`python -m benchmarks --only calibration_bound`); the default suite
   runs one seed of each, within CRB_SIGMAS of the bound.

The scenes: `calib_bound_scenes` in benchmarks/calib_bound_bench.py (a small housing scene of 8 views of the
9 x 6 board, 0.2 px; AquaCal's two cameras above one water surface, 10 ChArUco frames, 0.3 px).
"""

import numpy as np
import pytest

import flatport
from benchmarks.calib_bound_bench import (
    SPREAD_SEEDS,
    mono_draw,
    mono_fit,
    mono_scene,
    rig_draw,
    rig_scene,
    spread,
)
from flatport import calib
from flatport.data_synth.calib_scenes import scene_bound
from tests.helpers import central_difference
from tests.tolerances import BOUND_FD_REL, BOUND_SPREAD_TOL, CRB_SIGMAS

PORT_NAMES = ("normal_a", "normal_b", "distance", "ratio")


def _chart(normal):
    """(a, b) of n = (a, b, 1) / |(a, b, 1)| (the chart calib reports the normal's std in)."""
    n = np.asarray(normal, np.float64)
    return n[0] / n[2], n[1] / n[2]


def _normal(a, b):
    v = np.array([a, b, 1.0])
    return v / np.linalg.norm(v)


def _transform(rvec, tvec, X):
    return X @ np.asarray(flatport.rotation_from_rvec(np.asarray(rvec))).T + np.asarray(tvec)


def _port_std(J, sigma_px, n_port=4):
    """Marginal std of the first n_port parameters: sqrt(diag((J^T J / sigma^2)^-1))."""
    cov = np.linalg.inv(J.T @ J / sigma_px**2)
    return np.sqrt(np.diag(cov)[:n_port])


def _mono_residuals(scene, port=None, rvecs=None, tvecs=None):
    """theta = (a, b, d, r, then rvec, tvec per view) -> all pixels of the views, flattened; and theta at the
    truth (or at the given port and poses)."""
    K, dist = np.asarray(scene.K), np.asarray(scene.dist)
    port = scene.port if port is None else port
    rvecs = scene.rvecs if rvecs is None else rvecs
    tvecs = scene.tvecs if tvecs is None else tvecs

    def f(theta):
        port = flatport.FlatPort(_normal(theta[0], theta[1]), theta[2], theta[3])
        cam = flatport.RefractiveCamera(K, dist, port)
        out = []
        for v, X in enumerate(scene.object_points):
            pose = theta[4 + 6 * v : 10 + 6 * v]
            out.append(np.asarray(cam.project(_transform(pose[:3], pose[3:], X))))
        return np.concatenate(out).ravel()

    a, b = _chart(port.normal)
    poses = [np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in zip(rvecs, tvecs, strict=True)]
    theta = np.concatenate([[a, b, float(port.distance), float(port.ratio)], *poses])
    return f, theta


def _rig_residuals(scene):
    """theta = (a, b, d, r of the shared plane in the reference frame, then rvec, t of each other camera's
    cam_from_ref, then rvec, tvec of each frame's ref_from_board) -> every camera's pixels, flattened. A
    camera sees the plane {n . X = d} of the reference frame as n_c = R_c n, d_c = d + n_c . t_c."""
    names = list(scene.cameras)
    others = names[1:]
    n_frames = len(scene.frames)

    def f(theta):
        n, d, r = _normal(theta[0], theta[1]), theta[2], theta[3]
        cam_pose = {names[0]: (np.eye(3), np.zeros(3))}
        for k, name in enumerate(others):
            p = theta[4 + 6 * k : 10 + 6 * k]
            cam_pose[name] = (np.asarray(flatport.rotation_from_rvec(p[:3])), p[3:])
        base = 4 + 6 * len(others)
        cams = {}
        for name in names:
            R, t = cam_pose[name]
            nc = R @ n
            port = flatport.FlatPort(nc, d + nc @ t, r)
            cams[name] = flatport.RefractiveCamera(scene.cameras[name].K, scene.cameras[name].dist, port)
        out = []
        for i, frame in enumerate(scene.frames):
            pose = theta[base + 6 * i : base + 6 * i + 6]
            for name in names:
                if name in frame:
                    X_ref = _transform(pose[:3], pose[3:], frame[name][0])
                    R, t = cam_pose[name]
                    out.append(np.asarray(cams[name].project(X_ref @ R.T + t)))
        return np.concatenate(out).ravel()

    a, b = _chart(scene.interface_normal)
    rig = [
        np.concatenate(
            [np.asarray(flatport.rvec_from_rotation(scene.cam_from_ref[n][0])), scene.cam_from_ref[n][1]]
        )
        for n in others
    ]
    frames = [np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in scene.ref_from_board]
    assert len(frames) == n_frames
    port = [a, b, float(scene.interface_distance), float(scene.ratio)]
    return f, np.concatenate([port, *rig, *frames])


def _assert_close_rel(got, want, what, tol=BOUND_FD_REL):
    rel = np.abs(np.asarray(got) / np.asarray(want) - 1.0)
    print(what, "relative difference per parameter", dict(zip(PORT_NAMES, rel.tolist(), strict=True)))
    assert np.all(rel < tol), (what, rel)


def test_mono_bound_equals_the_central_difference_bound():
    scene = mono_scene(0)
    f, theta = _mono_residuals(scene)
    np.testing.assert_allclose(f(theta), np.concatenate(scene.true_image_points).ravel(), atol=1e-9)
    J = central_difference(f, theta, h=1e-6, relative=True)
    crb = scene_bound(scene, free=("normal", "distance", "ratio"))
    _assert_close_rel(_port_std(J, scene.noise_px), [crb.std[n] for n in PORT_NAMES], "mono")


def test_shared_port_bound_equals_the_central_difference_bound():
    scene = rig_scene()
    f, theta = _rig_residuals(scene)
    truth = np.concatenate([px for frame in scene.true_image_points for px in frame.values()]).ravel()
    np.testing.assert_allclose(f(theta), truth, atol=1e-9)
    J = central_difference(f, theta, h=1e-6, relative=True)
    crb = calib.rig_cramer_rao_bound(
        scene.cameras,
        scene.cam_from_ref,
        scene.frames,
        scene.ref_from_board,
        scene.noise_px,
        shared_port=True,
        free=("normal", "distance", "ratio"),
    )
    _assert_close_rel(_port_std(J, scene.noise_px), [crb.std[n] for n in PORT_NAMES], "shared port")


@pytest.fixture(scope="module")
def mono_seed0():
    return mono_fit(0)


def test_reported_std_equals_the_central_difference_covariance_at_the_estimate(mono_seed0):
    """The fit's reported std: the same construction at the estimate, with the pixel sigma the fit
    estimated (res.sigma_px), from the public projection. The fit reports it from its exact JAX Jacobian
    (one engine, calib/_solve.py), so the central differences' own error is the bar: BOUND_FD_REL."""
    scene, res = mono_seed0
    f, theta = _mono_residuals(scene, res.port, res.rvecs, res.tvecs)
    J = central_difference(f, theta, h=1e-6, relative=True)
    std = [res.std[n] for n in PORT_NAMES]
    _assert_close_rel(_port_std(J, res.sigma_px), std, "reported std", tol=BOUND_FD_REL)


@pytest.mark.parametrize("draw", [mono_draw, rig_draw], ids=["mono", "shared_port"])
def test_one_seed_within_the_bound(draw, mono_seed0):
    """The default suite's seed of each sweep: every error within CRB_SIGMAS of the bound."""
    z = draw(0, mono_seed0) if draw is mono_draw else draw(0)
    assert np.all(np.abs(list(z.values())) < CRB_SIGMAS), z


@pytest.mark.slow
@pytest.mark.parametrize("draw", [mono_draw, rig_draw], ids=["mono", "shared_port"])
def test_spread_over_seeds_is_the_bound(draw):
    """SPREAD_SEEDS noise draws: the RMS of error / sigma_CRB of every parameter within 1 +- BOUND_SPREAD_TOL
    (for 30 Gaussian draws the RMS of unit variables has a standard error of ~0.13)."""
    rms = spread([draw(seed) for seed in range(SPREAD_SEEDS)])
    print(draw.__name__, "RMS of error / sigma_CRB over", SPREAD_SEEDS, "seeds:", rms)
    for name, value in rms.items():
        assert abs(value - 1.0) < BOUND_SPREAD_TOL, (name, value)
