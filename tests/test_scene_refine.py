"""calib.refine_from_scene: the refractive bundle adjustment of a stereo rig over its own video (issue 20).

One small synthetic sequence (data_synth.moving_rig_tracks: 8 frames, 150 tracks, 0.3 px noise, a few gross
outliers), refined from a rig whose ports are 10 % too far and whose water is fresh (1.333) against a sea-water
truth (1.342). Shared by the tests through a module fixture: one compilation of the solver.
"""

import json

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

import flatport
from flatport import calib
from flatport import data_synth as ds
from flatport.calib._scene_schur import PointSchur

from .tolerances import SCENE_RECOVERY_SIGMAS, SCENE_SCHUR_REL

SEA = 1.342


def _with_port(rig, distance_factor=1.0, ratio=SEA):
    cams = [
        flatport.RefractiveCamera(
            c.K, c.dist, flatport.FlatPort(c.port.normal, float(c.port.distance) * distance_factor, ratio)
        )
        for c in rig.cameras
    ]
    return calib.StereoRig(cams[0], cams[1], rig.R, rig.t, rig.image_size)


@pytest.fixture(scope="module")
def sequence():
    truth_rig = _with_port(ds.stereo_rig())
    tracks = ds.moving_rig_tracks(truth_rig, 8, 150, seed=0, noise_px=0.3, outlier_fraction=0.01)
    start = _with_port(truth_rig, 1.10, 1.333)
    return tracks, start, calib.refine_from_scene(start, tracks.observations)


def test_refine_recovers_the_truth_within_its_sigma(sequence):
    tracks, start, res = sequence
    assert res.success
    truth = tracks.rig
    for c, name in enumerate(("left", "right")):
        d_true = float(truth.cameras[c].port.distance)
        d0 = float(start.cameras[c].port.distance)
        d = float(res.cameras[name].port.distance)
        assert abs(d - d_true) < SCENE_RECOVERY_SIGMAS * res.std[f"{name}_distance"]
        assert abs(d - d_true) < 0.5 * abs(d0 - d_true)  # the sequence moved it most of the way
        n_true, n = np.asarray(truth.cameras[c].port.normal), np.asarray(res.cameras[name].port.normal)
        angle = np.degrees(np.arccos(np.clip(n @ n_true / np.linalg.norm(n) / np.linalg.norm(n_true), -1, 1)))
        assert angle < SCENE_RECOVERY_SIGMAS * res.normal_std_deg[name]
    r = float(res.cameras["left"].port.ratio)
    assert float(res.cameras["right"].port.ratio) == r  # one water
    assert abs(r - SEA) < SCENE_RECOVERY_SIGMAS * res.std["ratio"]
    assert res.std["ratio"] < abs(SEA - 1.333)  # the sequence tells fresh from sea water
    # the gross outliers are the ones rejected, and sigma estimates the noise
    assert res.inliers[tracks.outliers].sum() == 0
    assert (~res.inliers[~tracks.outliers]).mean() < 0.01
    assert 0.8 * tracks.noise_px < res.sigma_px < 1.2 * tracks.noise_px


def test_refine_reports_verdicts_and_a_rig_document(sequence, tmp_path):
    _, start, res = sequence
    assert {v.kind for vs in res.verdicts.values() for v in vs.values()} == {"determined"}
    assert res.verdicts["water"]["ratio"].std == res.std["ratio"]
    assert "water ratio" in res.verdict_table()
    doc = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    back = calib.Rig.from_dict(doc["rig"])
    np.testing.assert_array_equal(back.t, res.rig.t)
    assert float(back.right.port.distance) == float(res.rig.right.port.distance)
    assert doc["n_outliers"] == int((~res.inliers).sum())
    res.rig.save(tmp_path / "refined.json")
    assert calib.StereoRig.load(tmp_path / "refined.json").baseline == pytest.approx(
        start.baseline, rel=1e-12
    )


def test_point_schur_step_equals_the_dense_damped_solve():
    """The reduced-system step against numpy's solve of (J^T J + D^2) x = J^T r + D z, on a random
    Jacobian with the bundle adjustment's structure (each row: shared columns, its frame's, its point's)."""
    rng = np.random.default_rng(3)
    G, V, P, n_obs = 4, 3, 5, 40
    frame, point = rng.integers(0, V, n_obs), rng.integers(0, P, n_obs)
    n = G + 6 * V + 3 * P
    J = np.zeros((n_obs, n))
    J[:, :G] = rng.normal(size=(n_obs, G))
    for i in range(n_obs):
        J[i, G + 6 * frame[i] : G + 6 * frame[i] + 6] = rng.normal(size=6)
        J[i, G + 6 * V + 3 * point[i] : G + 6 * V + 3 * point[i] + 3] = rng.normal(size=3)
    J[:, G] = 0.0  # a held column: the damping keeps the step defined
    D = np.sqrt(0.3) * np.ones(n)
    r, z = rng.normal(size=n_obs), rng.normal(size=n)
    op = lx.FunctionLinearOperator(
        lambda y: (jnp.asarray(J) @ y, jnp.asarray(D) * y), jax.ShapeDtypeStruct((n,), jnp.float64)
    )
    solver = PointSchur(jnp.asarray(frame), jnp.asarray(point), G, V, P)
    state = solver.init(op, {})
    x, result, _ = solver.compute(state, (jnp.asarray(r), jnp.asarray(z)), {})
    assert result == lx.RESULTS.successful
    want = np.linalg.solve(J.T @ J + np.diag(D**2), J.T @ r + D * z)
    np.testing.assert_allclose(np.asarray(x), want, rtol=0, atol=SCENE_SCHUR_REL * np.abs(want).max())


@pytest.mark.parametrize(
    ("obs", "message"),
    [
        (calib.SceneObservations([0, 0], [0, 1], [5, 5], np.zeros((3, 2))), "frame must be"),
        (calib.SceneObservations([0, 0, 0], [0, 2, 1], [5, 5, 6], np.zeros((3, 2))), "cameras 0"),
        (calib.SceneObservations([0, 0, 0], [0, 1, 0], [5, 5, 6], np.zeros((3, 2))), "seen once"),
        (calib.SceneObservations([0, 0], [0, 0], [5, 5], np.zeros((2, 2))), "twice in one image"),
        (calib.SceneObservations([0, 0], [0, 1], [5, 5], np.full((2, 2), np.nan)), "non-finite"),
    ],
)
def test_refine_rejects_bad_observations(obs, message):
    with pytest.raises(ValueError, match=message):
        calib.refine_from_scene(_with_port(ds.stereo_rig()), obs)


def test_refine_rejects_unknown_groups():
    rig = _with_port(ds.stereo_rig())
    obs = calib.SceneObservations(
        np.zeros(12, int), np.tile([0, 1], 6), np.repeat(np.arange(6), 2), np.ones((12, 2))
    )
    with pytest.raises(ValueError, match="unknown group 'focal'"):
        calib.refine_from_scene(rig, obs, free=("focal",))
    with pytest.raises(ValueError, match="names camera 'middle'"):
        calib.refine_from_scene(rig, obs, free=("middle:distance",))
