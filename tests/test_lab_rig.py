"""calib.calibrate_rig on the rigs labs have (issue 25): four cameras behind two glass walls seen as port groups
or one port per camera (data_synth.lab_rig), priors from measured geometry, and a newcomer's two photos through
one tank wall. Every fit must end at a cost no higher than the same model's at the truth (no worse basin);
the fit must not depend on the cameras' order; a poor fit says so.
Tolerances: LAB_TRUTH_COST_RTOL, ORDER_COST_RTOL (tests/tolerances.py).
"""

import json

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport.calib._params import PortParams
from flatport.calib._rig_input import RigProblem, check_rig_inputs
from flatport.data_synth import lab_rig_scene
from flatport.data_synth.lab_rig import GLASS, two_positions_scene
from tests.tolerances import LAB_TRUTH_COST_RTOL, ORDER_COST_RTOL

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


@pytest.mark.parametrize("which", ["grouped", "per_camera"])
def test_every_fit_ends_at_or_below_the_truth(lab, grouped, per_camera, which):
    res = grouped if which == "grouped" else per_camera
    ports = lab.ports if which == "grouped" else None
    truth = truth_ssr(lab.in_air, lab.frames, lab.cameras, lab.cam_from_ref, lab.ref_from_board, ports)
    assert res.success
    assert fit_ssr(res) <= truth * (1 + LAB_TRUTH_COST_RTOL)
    # the returned rig triangulates its own calibration points
    for name, cam in res.cameras.items():
        obj, px = lab.frames[0][name]
        _, dirs, ok = cam.backproject_with_mask(px)
        assert np.all(np.asarray(ok)) and np.all(np.isfinite(np.asarray(dirs)))


def test_port_groups_are_keyed_by_port_and_survive_the_rig_document(lab, grouped, tmp_path):
    assert set(grouped.verdicts) == {"wall_a", "wall_b"} == set(grouped.determined)
    assert grouped.port_groups == {"wall_a": ("cam1", "cam2"), "wall_b": ("cam3", "cam4")}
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
    json.dumps(grouped.to_dict())


def test_a_prior_pins_what_the_views_leave_open_and_a_wrong_one_is_flagged(lab, grouped):
    true_d = float(lab.cameras["cam1"].port.distance)
    pinned = calib.calibrate_rig(
        lab.in_air, lab.frames, ports=lab.ports, priors={"wall_a": {"distance": (true_d, 1e-4)}}, **FIT
    )
    v = pinned.verdicts["wall_a"]["distance"]
    assert v.kind == "determined" and v.source == "prior" and "prior" in v.text()
    assert abs(v.value - true_d) < 5e-4
    assert not any("prior" in w for w in pinned.warnings)
    wrong = calib.calibrate_rig(
        lab.in_air, lab.frames, ports=lab.ports, priors={"wall_a": {"thickness0": (0.012, 1e-4)}},
        ratio=1.333, layers=[GLASS],
    )  # fmt: skip
    assert any(w.startswith("wall_a:") and "contradict the prior on thickness0" in w for w in wrong.warnings)


def test_two_photos_through_a_wall_in_either_order():
    fits = []
    for far_first in (True, False):
        in_air, frames, cams, rig, poses = two_positions_scene(0, far_first=far_first)
        res = calib.calibrate_rig(in_air, frames, shared_port=True, **FIT)  # no error from any start
        truth = truth_ssr(in_air, frames, cams, rig, poses, None, shared=True)
        fits.append((res, truth))
    (a, ta), (b, tb) = fits
    assert abs(fit_ssr(a) - fit_ssr(b)) <= ORDER_COST_RTOL * max(fit_ssr(a), fit_ssr(b))
    assert fit_ssr(a) <= ta * (1 + LAB_TRUTH_COST_RTOL)


def test_a_poor_fit_says_so_and_names_the_worst_views(lab):
    frames = [{n: (o, p.copy()) for n, (o, p) in lab.frames[0].items()}]
    o, p = frames[0]["cam3"]
    p[:10] += 25.0  # ten gross mis-detections in one camera
    res = calib.calibrate_rig(lab.in_air, frames, ports=lab.ports, **FIT)
    poor = [w for w in res.warnings if w.startswith("the fit is poor")]
    assert poor and "cam3 frame 0" in poor[0] and "robust=True" in poor[0]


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
