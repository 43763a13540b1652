"""calib.calibrate_rig on the rigs labs have (issue 25): four cameras behind two glass walls seen as port groups
or one port per camera (data_synth.lab_rig), priors from measured geometry, and a newcomer's two photos through
one tank wall. Every fit must end at a cost no higher than the same model's at the truth (no worse basin);
either order of the two photos fits without an error; a poor fit says so.
Tolerance: LAB_TRUTH_COST_RTOL (tests/tolerances.py).
"""

import json

import numpy as np
import pytest

import flatport
from flatport import calib, reconstruct
from flatport.calib._params import PortParams
from flatport.calib._rig_input import RigProblem, check_rig_inputs
from flatport.data_synth import lab_rig_scene
from flatport.data_synth.lab_rig import GLASS, two_positions_scene
from tests.tolerances import LAB_TRUTH_COST_RTOL

FIT = dict(ratio=1.333, layers=[GLASS], fix=("thickness",))


def truth_ssr(in_air, frames, cameras, cam_from_ref, poses, ports, shared=False):
    """SSR [px^2] of the true rig under the fit's model (the same residuals, weights 1)."""
    inputs = check_rig_inputs(in_air, frames, [GLASS], shared, ports)
    prob = RigProblem(inputs)
    names = inputs.names
    pl = [PortParams.from_port(cameras[names[m[0]]].port) for m in inputs.port_members]
    rig = []
    if len(names) > 1:
        rv = flatport.rvecs_from_rotations(np.stack([cam_from_ref[n][0] for n in names[1:]]))
        rig = [np.concatenate([r, cam_from_ref[n][1]]) for r, n in zip(rv, names[1:], strict=True)]
    r = prob.residuals(prob.params(pl, [np.concatenate(p) for p in poses], rig))
    return float(r @ r)


def fit_ssr(res):
    n = sum(int(m.sum()) for ms in res.inliers.values() for m in ms if m is not None)
    return res.rms**2 * n


@pytest.fixture(scope="module")
def lab():
    return lab_rig_scene(0)


@pytest.fixture(scope="module")
def grouped(lab):
    return calib.calibrate_rig(lab.in_air, lab.frames, ports=lab.ports, **FIT)


@pytest.fixture(scope="module")
def per_camera(lab):
    return calib.calibrate_rig(lab.in_air, lab.frames, **FIT)


def _triangulated(res, frame, left, right):
    """The pair's own calibration corners (those both saw) triangulated by the returned rig."""
    (o_l, p_l), (o_r, p_r) = frame[left], frame[right]
    common = [(i, j) for i, a in enumerate(o_l) for j, b in enumerate(o_r) if np.array_equal(a, b)]
    i, j = np.asarray(common).T
    rig = res.rig.pair(res.names.index(left), res.names.index(right))
    return reconstruct.triangulate(rig, p_l[i], p_r[j])


@pytest.mark.slow  # minutes of fitting on 2 cores: run by .ci/run (pytest -m slow), not make test
@pytest.mark.parametrize("which", ["grouped", "per_camera"])
def test_every_fit_ends_at_or_below_the_truth(lab, grouped, per_camera, which):
    res = grouped if which == "grouped" else per_camera
    ports = lab.ports if which == "grouped" else None
    truth = truth_ssr(lab.in_air, lab.frames, lab.cameras, lab.cam_from_ref, lab.ref_from_board, ports)
    assert res.success
    assert fit_ssr(res) <= truth * (1 + LAB_TRUTH_COST_RTOL)
    # the returned rig triangulates its own calibration points, whatever its ports' verdicts
    for left, right in (("cam1", "cam2"), ("cam3", "cam4")):
        tri = _triangulated(res, lab.frames[0], left, right)
        assert np.all(np.asarray(tri.valid)) and np.all(np.isfinite(np.asarray(tri.points)))
    if which == "grouped":
        # a correct fit draws no warning (the baseline moved from the coarse start by less than 20 %)
        assert res.warnings == []
        assert {p: v["distance"].kind for p, v in res.verdicts.items()} == {
            "wall_a": "determined",
            "wall_b": "determined",
        }


@pytest.mark.slow  # minutes of fitting on 2 cores: run by .ci/run (pytest -m slow), not make test
def test_port_groups_are_keyed_by_port_and_survive_the_rig_document(lab, grouped, tmp_path):
    assert set(grouped.verdicts) == {"wall_a", "wall_b"} == set(grouped.determined)
    assert grouped.port_groups == {"wall_a": ("cam1", "cam2"), "wall_b": ("cam3", "cam4")}
    assert {k.split("_distance")[0] for k in grouped.std if k.endswith("_distance")} == {"wall_a", "wall_b"}
    # cameras of one group look through one plane: cam2's port is cam1's seen from cam2
    R, t = grouped.rig.cam_from_cam(1, 0)
    p1, p2 = grouped.cameras["cam1"].port, grouped.cameras["cam2"].port
    n = R @ np.asarray(p1.normal)
    assert np.allclose(np.asarray(p2.normal), n, atol=1e-12)
    assert abs(float(p2.distance) - (float(p1.distance) + n @ t)) < 1e-12
    path = tmp_path / "rig.json"
    grouped.rig.save(path)
    back = calib.Rig.load(path)
    assert back.port_groups == {"wall_a": (0, 1), "wall_b": (2, 3)}
    assert back.camera_names == ("cam1", "cam2", "cam3", "cam4")
    assert json.loads(json.dumps(grouped.to_dict()))["port_groups"] == {
        "wall_a": ["cam1", "cam2"],
        "wall_b": ["cam3", "cam4"],
    }


@pytest.mark.slow  # minutes of fitting on 2 cores: run by .ci/run (pytest -m slow), not make test
def test_a_prior_pins_what_the_views_leave_open_and_a_wrong_one_is_flagged(lab, grouped):
    """One fit, two priors: the glass of wall_a (6.0 +- 0.1 mm, what a lab measures; one view per camera
    adds next to nothing to it) and a distance of wall_b that the views contradict (10 of their own sigmas
    from their estimate)."""
    d_b, s_b = grouped.verdicts["wall_b"]["distance"].value, grouped.verdicts["wall_b"]["distance"].std
    priors = {"wall_a": {"thickness0": (0.0060, 1e-4)}, "wall_b": {"distance": (d_b + 10 * s_b, s_b)}}
    res = calib.calibrate_rig(
        lab.in_air, lab.frames, ports=lab.ports, priors=priors, ratio=1.333, layers=[GLASS]
    )
    glass = res.verdicts["wall_a"]["thickness0"]
    assert glass.kind == "determined" and glass.source == "prior" and "from its prior" in glass.text()
    assert abs(glass.std - 1e-4) <= 0.1 * 1e-4
    assert res.verdicts["wall_b"]["distance"].source == "views"
    flagged = [w for w in res.warnings if "contradict the prior" in w]
    assert len(flagged) == 1 and flagged[0].startswith("wall_b:") and "on distance" in flagged[0]


@pytest.mark.slow  # minutes of fitting on 2 cores: run by .ci/run (pytest -m slow), not make test
def test_two_photos_through_a_wall_in_either_order():
    fits = []
    for far_first in (True, False):
        in_air, frames, cams, rig, poses = two_positions_scene(0, far_first=far_first)
        res = calib.calibrate_rig(in_air, frames, shared_port=True, **FIT)  # no error from any start
        truth = truth_ssr(in_air, frames, cams, rig, poses, None, shared=True)
        fits.append((res, truth))
    # both orders end below the truth. (far_first draws the scene's random numbers in another order, so these
    # are two scenes, not one scene permuted; that the fit does not depend on the order of the cameras is
    # test_rig.test_the_fit_does_not_depend_on_the_order_of_the_cameras: every fit runs in name order.)
    for res, truth in fits:
        assert fit_ssr(res) <= truth * (1 + LAB_TRUTH_COST_RTOL)


@pytest.fixture(scope="module")
def two_photos():
    """The newcomer's two photos through one wall, far camera first: (problem, truth, the wall 0.10 m from the
    far camera, the near camera's true baseline (3,) [m]), the wall shared."""
    in_air, frames, cams, rig, poses = two_positions_scene(0, far_first=True)
    prob = RigProblem(check_rig_inputs(in_air, frames, [GLASS], True))
    rv = flatport.rvecs_from_rotations(rig["near"][0][None])[0]
    far = cams["far"].port

    def params(port):
        return prob.params([port], [np.concatenate(p) for p in poses], [np.concatenate([rv, rig["near"][1]])])

    wrong = PortParams.from_values(np.asarray(far.normal), 0.10, 1.333, [GLASS[0]])
    return prob, params(PortParams.from_port(far)), params(wrong), rig["near"][1]


def test_a_camera_on_the_wrong_side_of_the_wall_is_infeasible_not_an_error(two_photos):
    """A candidate wall 0.10 m from the far camera (the reference) puts the near one (0.22 m nearer the wall)
    behind it. It is infeasible, for the start's checks and for the floor's validity check alike, and neither
    raises (the coarse search raised "distance must be finite and > 0, got -0.229" from inside, issue 25
    item 7)."""
    from flatport.calib._rig_global import valid_cameras
    from flatport.calib._rig_start import feasible

    prob, truth, wrong, _ = two_photos
    assert feasible(prob, truth) and valid_cameras(prob, truth)
    assert not feasible(prob, wrong) and not valid_cameras(prob, wrong)


def test_a_baseline_that_moved_from_its_start_is_a_warning(two_photos):
    """More than 20 % (`_rig_global.BASELINE_RTOL`) between the coarse start's baseline and the fit's is a
    warning naming the camera; 11 % is not. The fit here is the truth of the two photos (residuals 0)."""
    from types import SimpleNamespace

    from flatport.calib._rig_global import BASELINE_RTOL, fit_warnings

    prob, truth, _, t = two_photos
    raw = np.zeros((prob.C, prob.V, prob.w[0].shape[1]))
    inliers = np.stack([w[: prob.V] > 0 for w in prob.w])
    warn = [
        fit_warnings(prob, SimpleNamespace(params=truth), raw, inliers, f * t[None], [], {}, False)
        for f in (0.7, 0.9)
    ]
    assert BASELINE_RTOL == 0.2 and warn[1] == []
    assert len(warn[0]) == 1 and warn[0][0].startswith("near: its baseline to far moved")
    assert "+43 %" in warn[0][0]


@pytest.mark.slow  # minutes of fitting on 2 cores: run by .ci/run (pytest -m slow), not make test
def test_a_poor_fit_says_so_and_names_the_worst_views():
    in_air, frames, *_ = two_positions_scene(0)
    frames = [{n: (o, p.copy()) for n, (o, p) in frames[0].items()}]
    name = list(in_air)[1]
    frames[0][name][1][:6] += 25.0  # six gross mis-detections in one camera
    res = calib.calibrate_rig(in_air, frames, shared_port=True, **FIT)
    poor = [w for w in res.warnings if w.startswith("the fit is poor")]
    assert poor and f"worst views: {name} frame 0" in poor[0] and "robust=True" in poor[0]
    assert f"worst corners: {name} frame 0 corner" in poor[0]


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(ports={"a": ("cam1", "cam9"), "b": ("cam2", "cam3", "cam4")}), "cam9"),
        (dict(ports={"a": ("cam1", "cam2"), "b": ("cam2", "cam3", "cam4")}), "two ports"),
        (dict(ports={"a": ("cam1", "cam2")}), "behind no port"),
        (dict(ports=["cam1"]), "ports must be a dict"),
        (dict(ports={"a": ("cam1", "cam2"), "b": ("cam3", "cam4")}, priors={"c": {}}), "port 'c'"),
        (dict(priors={"cam1": {"distance": (0.05, 0.0)}}), "sd finite and > 0"),
        (dict(priors={"cam1": {"distance": (float("nan"), 0.01)}}), "mean must be finite"),
        (dict(priors={"cam1": {"distance": (-0.05, 0.01)}}), "must be > 0"),
        (dict(priors={"cam1": {"tilt": (0.05, 0.01)}}), "unknown group"),
        (dict(priors={"cam1": {"distance": 0.05}}), "pair"),
    ],
)
def test_bad_ports_and_priors_name_the_entry(lab, kw, match):
    with pytest.raises(ValueError, match=match):
        calib.calibrate_rig(lab.in_air, lab.frames, **kw, **FIT)
