"""Issue 11, items 1-3: a start that does not depend on luck, verdicts per parameter, identifiability from the
geometry. The 30-seed sweep is the benchmark section robust_calibration; here a few seeds.

Tolerances used here (for tests/tolerances.py):
| name            | value | why                                                                         |
|-----------------|-------|-----------------------------------------------------------------------------|
| CALIBMAR_*      | bar   | Calibmar's own pass bar: normal < 0.04 deg, abs(d - 20 mm) < 10 mm          |
| ML_SIGMAS       | 0.1   | the estimate within 0.1 sigma (CRB) of the reference ML point (issue)       |
| CRB_SIGMAS      | 4.0   | per-seed abs(error) < 4 sigma_CRB (p ~ 6e-5 per Gaussian component)         |
| SAME_MINIMUM    | 1e-3  | chi^2 by which a fit from the truth may beat the estimate (loose: 1e-6 rel) |
| PROFILE_REL     | 0.02  | profile limit vs the closed form of a quadratic profile (bisection width)   |

The reference ML point is independent of calib: scipy.optimize.least_squares on the public residuals
(`flatport.RefractiveCamera.project` of the board points moved by scipy's `Rotation.from_rotvec`, minus the
observed pixels), port and poses written out here, started at the truth (`_ls_reference`).
"""

import json

import numpy as np
import pytest
from scipy import optimize
from scipy.spatial.transform import Rotation

import flatport
from flatport import calib
from flatport.calib._identify import analyse_information
from flatport.calib._profile import ONE_SIDED_95_CHI2, profile_upper_limit
from flatport.calib._start import angle_deg, axis_from_coplanarity
from flatport.calib._verdicts import Verdict, plausibility_warnings, verdict_table
from flatport.data_synth import calibmar_flat_scene, hard_port_scene, tank_two_plane_scene
from flatport.data_synth.boards import BoardSpec
from flatport.data_synth.calib_scenes import scene_bound
from flatport.data_synth.peers import CALIBMAR_FLAT, CALIBMAR_HELD, CALIBMAR_LAYERS, CALIBMAR_RATIO
from flatport.data_synth.views import typical_camera
from tests import tolerances as tol

FREE = ("normal", "distance", "ratio")  # the hard ports' estimated groups, as the bench
ML_SIGMAS = tol.ROBUST_ML_SIGMAS
CRB_SIGMAS = tol.CRB_SIGMAS
SAME_MINIMUM = tol.ROBUST_SAME_MINIMUM
PROFILE_REL = tol.ROBUST_PROFILE_REL


def _normalised(scene):
    K = scene.K
    out = []
    for uv in scene.true_image_points:
        out.append(np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]], axis=-1))
    return out


def _normal(a, b):
    v = np.array([a, b, 1.0])
    return v / np.linalg.norm(v)


def _ls_reference(scene, layers, ratio=None):
    """The least-squares point nearest the truth, by scipy (MINPACK's Levenberg-Marquardt) on the public
    residuals: theta = (a, b, log d[, r], then rvec, tvec per view), n = (a, b, 1) / |(a, b, 1)|; ratio given:
    held there. The Jacobian by central differences, a view's pose columns perturbed together with the other
    views' (a view's pixels see only its own pose). Returns dict(normal, distance, ratio, ssr [px^2])."""
    K, dist = np.asarray(scene.K), np.asarray(scene.dist)
    objs = [np.asarray(o, np.float64) for o in scene.object_points]
    obs = np.concatenate([np.asarray(p, np.float64) for p in scene.image_points]).ravel()
    n_port = 3 if ratio is not None else 4
    rows = np.repeat(np.arange(len(objs)), [2 * len(X) for X in objs])  # the view of each residual

    def port_of(theta):
        r = ratio if ratio is not None else theta[3]
        return flatport.FlatPort(_normal(theta[0], theta[1]), np.exp(theta[2]), r, layers=layers)

    def residuals(theta):
        cam = flatport.RefractiveCamera(K, dist, port_of(theta))
        moved = []
        for v, X in enumerate(objs):
            pose = theta[n_port + 6 * v : n_port + 6 * v + 6]
            moved.append(X @ Rotation.from_rotvec(pose[:3]).as_matrix().T + pose[3:])
        return np.asarray(cam.project(np.concatenate(moved))).ravel() - obs

    def jacobian(theta):
        J = np.zeros((obs.size, theta.size))
        for cols in [[c] for c in range(n_port)] + [list(range(n_port + k, theta.size, 6)) for k in range(6)]:
            h = 1e-6 * np.maximum(1.0, np.abs(theta[cols]))
            step = np.zeros_like(theta)
            step[cols] = h
            diff = residuals(theta + step) - residuals(theta - step)
            for c, hc in zip(cols, h, strict=True):
                J[:, c] = (
                    np.where(rows == (c - n_port) // 6, diff, 0.0) / (2 * hc)
                    if c >= n_port
                    else diff / (2 * hc)
                )
        return J

    n = np.asarray(scene.port.normal, np.float64)
    start = [n[0] / n[2], n[1] / n[2], np.log(float(scene.port.distance))]
    start += [] if ratio is not None else [float(scene.port.ratio)]
    poses = [
        np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in zip(scene.rvecs, scene.tvecs, strict=True)
    ]
    fit = optimize.least_squares(residuals, np.concatenate([start, *poses]), jac=jacobian, method="lm",
                                 xtol=1e-12, ftol=1e-12, gtol=1e-12)  # fmt: skip
    port = port_of(fit.x)
    return dict(normal=np.asarray(port.normal), distance=float(port.distance), ratio=float(port.ratio),
                ssr=float(2.0 * fit.cost))  # fmt: skip


# ------------------------------------------------------------------------------------------ the start


def test_coplanarity_axis_exact_on_noiseless_views():
    """Agrawal's coplanarity constraint is exact: the linear axis equals the port normal on noiseless views
    (calibmar's 8.1 deg tilted port, no distortion), whatever d and the glass are."""
    scene = calibmar_flat_scene(0, noise_px=0.0)
    axis = axis_from_coplanarity(scene.object_points, _normalised(scene))
    assert angle_deg(axis.normal, scene.port.normal) < 1e-6
    assert axis.residual < 1e-9 and axis.strength > 0.1


def test_calibmar_flat_port_meets_their_bar_at_the_ml_point():
    """Calibmar's BasicHousingCalibrationFlat from its parameters: the 8.1 deg port the old coarse search
    drove to d = 1e-14 m. Their bar holds, and the estimate is the ML point (within 0.1 sigma) that scipy's
    least_squares finds from the truth on the public residuals."""
    scene = calibmar_flat_scene(0)
    res = calib.calibrate_housing(
        scene.object_points, scene.image_points, scene.K, scene.dist, **CALIBMAR_HELD
    )
    crb = scene_bound(scene, free=("normal", "distance"))
    d = float(res.port.distance)
    assert angle_deg(res.port.normal, scene.port.normal) < CALIBMAR_FLAT["bar_normal_deg"]
    assert abs(d - CALIBMAR_FLAT["distance"]) < CALIBMAR_FLAT["bar_distance"]
    ml = _ls_reference(scene, CALIBMAR_LAYERS, ratio=CALIBMAR_RATIO)
    assert angle_deg(res.port.normal, ml["normal"]) < ML_SIGMAS * crb.normal_deg[""]
    assert abs(d - ml["distance"]) < ML_SIGMAS * crb.std["distance"]
    assert res.verdicts["distance"].kind == "determined"


@pytest.mark.parametrize("seed", [0, 3])
def test_hard_ports_within_the_bound(seed):
    """A window 1 mm from the lens (seed 0) and a 13.5 deg tilt (seed 3), thick glass: errors within 4 sigma
    of the bound, and the estimate is at least as good as a fit started at the truth."""
    hp, scene = hard_port_scene(seed)
    layers = ((hp.glass, float(hp.port.layer_ratios[0])),)
    res = calib.calibrate_housing(
        scene.object_points,
        scene.image_points,
        scene.K,
        scene.dist,
        layers=layers,
        fix=("thickness",),
        select=False,
    )
    crb = scene_bound(scene, free=FREE)
    assert angle_deg(res.port.normal, scene.port.normal) < CRB_SIGMAS * crb.normal_deg[""]
    assert abs(float(res.port.distance) - hp.distance) < CRB_SIGMAS * crb.std["distance"]
    assert abs(float(res.port.ratio) - float(scene.port.ratio)) < CRB_SIGMAS * crb.std["ratio"]
    truth = _ls_reference(scene, layers)  # normal, distance and ratio free, as FREE
    n = sum(len(o) for o in scene.object_points)
    assert (truth["ssr"] - res.rms**2 * n) / scene.noise_px**2 > -SAME_MINIMUM


# ------------------------------------------------------------------------------------------- verdicts


def test_profile_limit_of_a_quadratic_profile():
    """delta(v) = ((v - m) / s)^2 with the estimate m on the bound 0: the limit is s sqrt(2.706)."""
    s = 0.004
    lim = profile_upper_limit(lambda v: (v / s) ** 2, 0.0, 0.0, s, 1.0)
    assert lim.limit == pytest.approx(s * np.sqrt(ONE_SIDED_95_CHI2), rel=PROFILE_REL)
    # an estimate inside: the bound's delta is reported, the limit lies above the estimate
    lim = profile_upper_limit(lambda v: ((v - 0.003) / s) ** 2, 0.003, 0.0, s, 1.0)
    assert lim.delta_at_bound == pytest.approx((0.003 / s) ** 2)
    assert lim.limit == pytest.approx(0.003 + s * np.sqrt(ONE_SIDED_95_CHI2), rel=PROFILE_REL)
    # a flat profile has no upper limit below max_value
    assert not np.isfinite(profile_upper_limit(lambda v: 0.0, 0.01, 0.0, 0.01, 1.0).limit)


def test_verdict_texts_table_and_warnings():
    v = {
        "normal": Verdict("normal", "determined", [0.0, 0.0, 1.0], std=0.02),
        "distance": Verdict("distance", "at_bound", 1e-6, std=np.inf, bound=0.0, limit=0.006, reason="on it"),
        "ratio": Verdict("ratio", "held", 1.333, reason="fixed by the caller"),
    }
    assert v["distance"].text().startswith("d < 6 mm")
    assert "d < 6 mm" in verdict_table(v, ["x"]) and "warning: x" in verdict_table(v, ["x"])
    with pytest.raises(ValueError, match="kind must be one of"):
        Verdict("ratio", "maybe", 1.0)
    w = plausibility_warnings({"ratio": 1.25, "thickness0": 0.355}, [0.005], 1.333, ["ratio", "thickness0"])
    assert len(w) == 2 and "outside [1.3, 1.36]" in w[0] and "355 mm" in w[1]
    assert plausibility_warnings({"ratio": 1.25}, [], 1.333, []) == []  # held: not an estimate
    assert plausibility_warnings({"ratio": 1.25}, [], 1.0, ["ratio"]) == []  # not water


def test_distance_at_the_bound_gets_a_one_sided_limit(tmp_path):
    """A window 1 mm from the lens with sigma_d ~ 7 mm: d sits on its bound, the verdict gives the profile
    limit (not 'undetermined' held at 2e-14 m), the JSON carries it and the limit covers the truth."""
    hp, scene = hard_port_scene(6)
    res = calib.calibrate_housing(
        scene.object_points,
        scene.image_points,
        scene.K,
        scene.dist,
        layers=((hp.glass, 1.49),),
        fix=("thickness",),
    )
    v = res.verdicts["distance"]
    assert v.kind == "at_bound" and v.bound == 0.0
    assert hp.distance < v.limit < 0.05
    doc = json.loads(json.dumps(res.to_dict()))
    assert doc["verdicts"]["distance"]["verdict"] == "at_bound"
    assert doc["verdicts"]["distance"]["text"].startswith("d < ")
    assert "at bound" in res.verdict_table()


# ------------------------------------------------------------------------------------ identifiability


def test_one_view_of_a_two_plane_target_through_a_tank():
    """Agrawal's case: one view, 144 corners on two planes, air | 260 mm water | air. The water thickness is
    recovered; the tank's distance is not determined by any views (a slab between equal media) and is held."""
    scene = tank_two_plane_scene(0)
    res = calib.calibrate_housing(
        scene.object_points, scene.image_points, scene.K, scene.dist, ratio=1.0, layers=((0.2, 1.333),)
    )
    crb = scene_bound(scene, free=("normal", "thickness"))
    assert res.verdicts["thickness0"].kind == "determined"
    assert abs(float(res.port.thicknesses[0]) - 0.26) < CRB_SIGMAS * crb.std["thickness0"]
    assert angle_deg(res.port.normal, scene.port.normal) < CRB_SIGMAS * crb.normal_deg[""]
    assert res.verdicts["distance"].kind == "not_determined"


def test_a_planar_board_seen_once():
    """One view of a planar board (9 x 6, 0.8 m, tilted 30 deg): its information has full rank, so it is
    accepted (no view count); the normal comes out within the bound, and what the view does not pin down
    gets a verdict instead of a refusal."""
    cam = typical_camera()
    board = BoardSpec().object_points()
    board = board - board.mean(axis=0)
    R = np.asarray(
        flatport.rotation_from_rvec(np.radians(30.0) * np.array([1.0, 0.5, 0.0]) / np.hypot(1, 0.5))
    )
    t = np.array([0.0, 0.0, 0.8])
    img = np.asarray(cam.project(board @ R.T + t)) + np.random.default_rng(5).normal(0, 0.2, (len(board), 2))
    res = calib.calibrate_housing([board], [img], cam.K, cam.dist)
    crb = calib.cramer_rao_bound(
        [board], cam.K, cam.dist, cam.port, np.asarray(flatport.rvec_from_rotation(R))[None], t[None], 0.2,
        free=("normal", "distance", "ratio"),
    )  # fmt: skip
    assert res.success and set(res.verdicts) == {"normal", "distance", "ratio"}
    assert angle_deg(res.port.normal, cam.port.normal) < CRB_SIGMAS * crb.normal_deg[""]
    assert res.verdicts["distance"].kind in ("determined", "at_bound")
    assert not any("degenerate views" in w for w in res.warnings)  # one view is not "all boards parallel"


def test_a_line_of_corners_is_refused_naming_the_rank():
    cam = typical_camera()
    # 54 corners, as many as the planar board above: the same padded shape reuses its compiled solver
    line = np.stack([np.linspace(0.0, 0.3, 54), np.zeros(54), np.zeros(54)], axis=1)
    uv = np.asarray(cam.project(line + np.array([-0.15, 0.0, 0.8])))
    with pytest.raises(ValueError, match="do not determine the board poses.*information rank"):
        calib.calibrate_housing([line], [uv], cam.K, cam.dist)


def test_information_report_names_the_null_direction():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(50, 3))
    J = np.column_stack([J, J[:, 1] - 2 * J[:, 2], np.zeros(50)])
    ident = analyse_information(J, ["a", "b", "c", "d", "e"])
    assert ident.rank == 3 and ident.n == 5 and not np.isfinite(ident.condition)
    assert ident.zero == ("e",)
    assert set(ident.null[0]) == {"b", "c", "d"}
    assert "rank 3 of 5" in ident.describe() and "no effect on the pixels: e" in ident.describe()
