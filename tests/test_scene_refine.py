"""calib.refine_from_scene: the refractive bundle adjustment of a stereo rig over its own video (issue 20).

One small synthetic sequence (data_synth.moving_rig_tracks: 8 frames, 150 tracks, 0.3 px noise, 1 % gross
outliers) of a rig whose ports are tilted 3 and 2 degrees, in sea water (1.342), refined from what a user
knows without a board: the housing's nominal specs (normals along the optical axes, d 10 mm too far, fresh
water 1.333). A second sequence, a far scene passed along the axis, has the same padded shapes (8 frames, 192
points, 768 observations per camera), so both share one compilation of the solver.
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
from flatport.calib._scene import PROFILE_RISE
from flatport.calib._scene_schur import PointSchur

from .helpers import scene_jacobians
from .tolerances import (
    SCENE_CLI_REL,
    SCENE_JACOBIAN_REL,
    SCENE_PROFILE_QUADRATIC_ABS,
    SCENE_RECOVERY_SIGMAS,
    SCENE_SCHUR_REL,
)

SEA = 1.342


def _with_ports(rig, normals, distances_m, ratio):
    cams = [
        flatport.RefractiveCamera(c.K, c.dist, flatport.FlatPort(n, d, ratio))
        for c, n, d in zip(rig.cameras, normals, distances_m, strict=True)
    ]
    return calib.StereoRig(cams[0], cams[1], rig.R, rig.t, rig.image_size)


TRUTH_NORMALS = (ds.tilted_normal(3.0, 30.0), ds.tilted_normal(2.0, 200.0))
TRUTH_D = (0.050, 0.047)
AXIS = ((0.0, 0.0, 1.0),) * 2
NOMINAL_D = tuple(d + 0.010 for d in TRUTH_D)


@pytest.fixture(scope="module")
def truth_rig():
    return _with_ports(ds.stereo_rig(), TRUTH_NORMALS, TRUTH_D, SEA)


@pytest.fixture(scope="module")
def nominal_rig(truth_rig):
    return _with_ports(truth_rig, AXIS, NOMINAL_D, 1.333)


@pytest.fixture(scope="module")
def sequence(truth_rig, nominal_rig):
    tracks = ds.moving_rig_tracks(truth_rig, 8, 150, seed=0, noise_px=0.3, outlier_fraction=0.01)
    return tracks, nominal_rig, calib.refine_from_scene(nominal_rig, tracks.observations)


def test_refine_recovers_the_truth_within_its_sigma(sequence):
    tracks, start, res = sequence
    assert res.success
    truth = tracks.rig
    for c, name in enumerate(("left", "right")):
        d_true = float(truth.cameras[c].port.distance)
        d0 = float(start.cameras[c].port.distance)
        d = float(res.cameras[name].port.distance)
        assert abs(d - d_true) < SCENE_RECOVERY_SIGMAS * res.std[f"{name}_distance"]
        assert abs(d - d_true) < 0.3 * abs(d0 - d_true)  # the sequence moved it most of the way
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
    # each free scalar group's profile at -/+ 2 sigma rises on both sides, as the quadratic's 4
    for port, g in (("left", "distance"), ("right", "distance"), ("water", "ratio")):
        v = res.verdicts[port][g]
        (lo, d_lo), (hi, d_hi) = v.profile
        assert lo < v.value < hi
        assert min(d_lo, d_hi) >= PROFILE_RISE
        assert max(abs(d_lo - 4.0), abs(d_hi - 4.0)) < SCENE_PROFILE_QUADRATIC_ABS
    assert res.verdicts["left"]["normal"].profile == ()
    doc = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert len(doc["verdicts"]["water"]["ratio"]["profile"]) == 2
    back = calib.Rig.from_dict(doc["rig"])
    np.testing.assert_array_equal(back.t, res.rig.t)
    assert float(back.right.port.distance) == float(res.rig.right.port.distance)
    assert doc["n_outliers"] == int((~res.inliers).sum())
    res.rig.save(tmp_path / "refined.json")
    assert calib.StereoRig.load(tmp_path / "refined.json").baseline == pytest.approx(
        start.baseline, rel=1e-12
    )


def test_cli_refine_writes_the_refined_rig_and_a_report(sequence, tmp_path, capsys):
    """`flatport refine` on the same tracks (CSV) and start (JSON): the same refinement, the table printed."""
    from flatport.cli.main import main
    from flatport.cli.refine import write_tracks_csv

    tracks, start, res = sequence
    start.save(tmp_path / "start.json")
    write_tracks_csv(tmp_path / "tracks.csv", tracks.observations)
    out, png = tmp_path / "refined.json", tmp_path / "report.png"
    argv = ["refine", "--rig", str(tmp_path / "start.json"), "--tracks", str(tmp_path / "tracks.csv")]
    assert main([*argv, "--out", str(out), "--report", str(png), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    rig = calib.Rig.from_dict(doc["rig"])
    for c, name in enumerate(("left", "right")):
        want = float(res.cameras[name].port.distance)
        assert float(rig.cameras[c].port.distance) == pytest.approx(want, rel=SCENE_CLI_REL)
    assert doc["result"]["verdicts"]["water"]["ratio"]["verdict"] == "determined"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a bad tracks file: one line on stderr, exit 1, nothing written
    (tmp_path / "bad.csv").write_text("frame,camera,track,u\n0,0,1,2\n")
    capsys.readouterr()
    bad = ["refine", "--rig", str(tmp_path / "start.json"), "--tracks", str(tmp_path / "bad.csv")]
    assert main([*bad, "--out", str(tmp_path / "never.json")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "header frame,camera,track,u,v" in err
    assert not (tmp_path / "never.json").exists()
    images = [
        "refine",
        "--rig",
        str(tmp_path / "start.json"),
        "--left",
        str(tmp_path / "L*.png"),
        "--right",
        "R",
    ]
    assert main([*images, "--out", str(tmp_path / "never.json")]) == 1
    assert "no file matches" in capsys.readouterr().err


@pytest.mark.slow  # minutes of a loaded 2-core run: .ci/run runs it (make test's 10-minute budget)
def test_refine_says_what_the_sequence_does_not_determine(truth_rig):
    """A far scene (15-20 m) passed straight along the axis: the ports' distances barely move a pixel, so
    the verdict says d is not determined and holds it at the start; the normals and the water still are.
    (Started from the true normals: at 17 m a 3 degree error bends the rays more than the stereo parallax,
    and no start triangulation exists.)"""
    tracks = ds.moving_rig_tracks(
        truth_rig, 5, 140, seed=1, noise_px=0.3, depth=(15.0, 20.0), sweep_m=0.0, advance_m=0.6, turn_deg=0.0
    )
    start = _with_ports(truth_rig, TRUTH_NORMALS, NOMINAL_D, 1.333)
    res = calib.refine_from_scene(start, tracks.observations)
    for c, name in enumerate(("left", "right")):
        v = res.verdicts[name]["distance"]
        assert v.kind == "not_determined"
        assert v.value == NOMINAL_D[c] == float(res.cameras[name].port.distance)
        # its profile at the fit with d free (-/+ a quarter of d) is flat on both sides, the reason says so
        (lo, d_lo), (hi, d_hi) = v.profile
        assert lo < hi
        assert max(abs(d_lo), abs(d_hi)) < PROFILE_RISE
        assert "its profile at the free fit" in v.reason
        assert res.verdicts[name]["normal"].kind == "determined"
        assert any(w.startswith(f"{name} distance: the sequence does not determine it") for w in res.warnings)
    assert res.verdicts["water"]["ratio"].kind == "determined"
    assert "not determined" in res.verdict_table()
    # a prior from the board calibration (Gaussian terms) determines what the sequence does not
    sd = 0.002
    priors = {name: {"distance": (TRUTH_D[c], sd)} for c, name in enumerate(("left", "right"))}
    res = calib.refine_from_scene(start, tracks.observations, priors=priors)
    for c, name in enumerate(("left", "right")):
        assert res.verdicts[name]["distance"].kind == "determined"
        assert res.std[f"{name}_distance"] <= sd
        assert abs(float(res.cameras[name].port.distance) - TRUTH_D[c]) < SCENE_RECOVERY_SIGMAS * sd


def test_point_schur_step_equals_the_dense_damped_solve():
    """The reduced-system step against numpy's solve of (J^T J + D^2) x = J^T r + D z, on a random
    Jacobian with the bundle adjustment's structure (each row: shared columns, its frame's, its point's; an
    observation's two rows share its frame and point)."""
    rng = np.random.default_rng(3)
    G, V, P, n_obs = 4, 3, 5, 40
    frame, point = (np.repeat(rng.integers(0, k, n_obs // 2), 2) for k in (V, P))
    n = G + 6 * V + 3 * P
    J = np.zeros((n_obs, n))
    J[:, :G] = rng.normal(size=(n_obs, G))
    for i in range(n_obs):
        J[i, G + 6 * frame[i] : G + 6 * frame[i] + 6] = rng.normal(size=6)
        J[i, G + 6 * V + 3 * point[i] : G + 6 * V + 3 * point[i] + 3] = rng.normal(size=3)
    J[:, G] = 0.0  # a held column: the damping keeps the step defined
    D = np.sqrt(0.3) * np.ones(n)
    r, z = rng.normal(size=n_obs), rng.normal(size=n)

    @jax.jit
    def step(J, D, r, z, frame, point):
        op = lx.FunctionLinearOperator(lambda y: (J @ y, D * y), jax.ShapeDtypeStruct((n,), jnp.float64))
        solver = PointSchur(frame, point, G, V, P)
        x, result, _ = solver.compute(solver.init(op, {}), (r, z), {})
        return x, result == lx.RESULTS.successful

    x, ok = step(*(jnp.asarray(a) for a in (J, D, r, z, frame, point)))
    assert bool(ok)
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
        calib.refine_from_scene(ds.stereo_rig(), obs)


def test_refine_rejects_unknown_groups():
    rig = ds.stereo_rig()
    obs = calib.SceneObservations(
        np.zeros(12, int), np.tile([0, 1], 6), np.repeat(np.arange(6), 2), np.ones((12, 2))
    )
    with pytest.raises(ValueError, match="unknown group 'focal'"):
        calib.refine_from_scene(rig, obs, free=("focal",))
    with pytest.raises(ValueError, match="names camera 'middle'"):
        calib.refine_from_scene(rig, obs, free=("middle:distance",))


@pytest.mark.slow  # two compilations of the projection's derivatives: ~11 CPU s (make test's 10-minute budget)
def test_observation_jacobian_equals_forward_ad_of_the_residuals(truth_rig):
    """The solver's Jacobian, built observation by observation (the projection differentiated on its port
    entries and camera-frame point, the rigid motions by the chain rule), against forward AD through the whole
    residual function read with the G + 9 compressed tangents; a slab on one camera only (the two cameras
    then differ in shape), the rig's pose perturbed and a prior row."""

    from flatport.calib import _scene_problem as sp
    from flatport.calib._params import PortParams
    from flatport.calib._residuals import lens_valid_s

    rng = np.random.default_rng(5)
    V, P, n = 3, 8, 16
    cams = truth_rig.cameras
    ports = (PortParams.from_values(TRUTH_NORMALS[0], 0.05, SEA, [0.008]), PortParams.from_port(cams[1].port))
    layer_ratios = (np.array([1.49]), np.zeros(0))
    poses = np.concatenate([rng.normal(0, 0.05, (V, 3)), rng.normal(0, 0.05, (V, 3))], axis=1)
    points = np.column_stack([rng.uniform(-0.4, 0.4, (P, 2)), rng.uniform(1.5, 2.5, P)])
    params = sp.SceneParams(ports, np.array([0.01, -0.02, 0.005, 0.01, -0.01, 0.02]), poses, points)
    frame = tuple(rng.integers(0, V, n).astype(np.int32) for _ in (0, 1))
    point = tuple(rng.integers(0, P, n).astype(np.int32) for _ in (0, 1))
    t_hat = truth_rig.t / np.linalg.norm(truth_rig.t)
    e1 = np.cross(t_hat, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    data = sp.SceneData(
        K=tuple(np.asarray(c.K) for c in cams), dist=tuple(np.asarray(c.dist) for c in cams),
        s_valid=tuple(lens_valid_s(np.asarray(c.dist)) for c in cams), layer_ratios=layer_ratios,
        frame=frame, point=point, pixels=tuple(rng.uniform(0, 1000, (n, 2)) for _ in (0, 1)),
        weights=tuple(rng.uniform(0.5, 1.0, n) for _ in (0, 1)),
        rig_basis=np.stack([t_hat, e1, np.cross(t_hat, e1)]), baseline=np.float64(truth_rig.baseline),
        prior_col=np.array([2, 0], np.int32), prior_kind=np.array([1, 0], np.int32),
        prior_mean=np.array([0.05, 0.0]), prior_scale=np.array([100.0, 0.0]),
    )  # fmt: skip
    G, r, Jc, r_ad, J_ad = scene_jacobians(params, data, V, P)
    assert np.all(np.abs(r[: 4 * n]) < 1e3 * 0.99)  # every projection exists (no penalty rows)
    assert np.abs(J_ad[:, :G]).max(axis=0)[[0, 2, 4, G - 1]].min() > 0  # a normal, d, thickness, the rig
    scale = np.abs(J_ad).max()
    np.testing.assert_allclose(r, r_ad, rtol=0, atol=SCENE_JACOBIAN_REL * np.abs(r_ad).max())
    np.testing.assert_allclose(Jc, J_ad, rtol=0, atol=SCENE_JACOBIAN_REL * scale)
