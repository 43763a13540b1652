"""calib.calibrate_rig: N cameras behind one shared interface or a port each, against the Cramér–Rao bound at
the truth (calib.rig_cramer_rao_bound); partial views; bad input.

Scenes: three cameras above one water surface (AquaCal's geometry, data_synth.multicam), and a stereo pair of
housings (data_synth.rig) where one camera misses a frame and sees only part of the board in another.
Tolerances: RIG_CRB_SIGMAS (tests/tolerances.py).
"""

import json
import re

import numpy as np
import pytest

from flatport import calib, reconstruct
from flatport.data_synth import checkerboard_points, multicam
from flatport.data_synth.rig import stereo_rig, stereo_views
from flatport.data_synth.views import TYPICAL_K
from tests.tolerances import (
    RIG_ABS,
    RIG_CRB_SIGMAS,
    RIG_DOC_PIXEL_REL,
    RIG_ORDER_STD_REL,
)


@pytest.fixture(scope="module")
def water_scene():
    """Three cameras 0.15 m apart, 1.03 m above the water, 8 ChArUco frames, 0.3 px."""
    cams, rig, normal, d = multicam.water_surface_rig(3, seed=5)
    frames, ids, _, poses = multicam.charuco_frames(cams, rig, 8, water_distance=d, seed=5)
    return dict(cams=cams, rig=rig, normal=normal, d=d, frames=frames, ids=ids, poses=poses)


def test_shared_interface_recovers_the_water_plane(water_scene):
    s = water_scene
    in_air = {n: (np.asarray(c.K), np.asarray(c.dist)) for n, c in s["cams"].items()}
    res = calib.calibrate_rig(in_air, s["frames"], shared_port=True, ratio=1.333)
    assert res.success and res.shared_port and set(res.determined) == {"shared"}
    free = res.determined["shared"]
    assert "distance" in free and "ratio" in res.held["shared"]
    crb = calib.rig_cramer_rao_bound(
        s["cams"], s["rig"], s["frames"], s["poses"], 0.3, shared_port=True, free=free
    )
    err = float(res.interface.distance) - s["d"]
    assert abs(err) < RIG_CRB_SIGMAS * crb.std["distance"]
    # every camera's port is the one plane seen from that camera
    for name in s["cams"]:
        R, t = res.cam_from_ref[name]
        n = R @ np.asarray(res.interface.normal)
        assert np.allclose(np.asarray(res.ports[name].normal), n, atol=1e-12)
        assert abs(float(res.ports[name].distance) - (float(res.interface.distance) + n @ t)) < 1e-12
        R_true, t_true = s["rig"][name]
        assert np.linalg.norm(t - t_true) < 0.01  # rig translations to < 1 cm
    for name in list(s["cams"])[1:]:
        for i in range(3):
            e = res.cam_from_ref[name][1][i] - s["rig"][name][1][i]
            assert abs(e) < RIG_CRB_SIGMAS * crb.std[f"{name}_t{i}"]
    assert res.rms < 2 * 0.3 and res.per_frame_rms.shape == (8, 3)
    json.dumps(res.to_dict(), allow_nan=False)  # JSON-ready (null, never NaN)
    # three cameras are not a stereo pair: triangulate names the way to one (it said "got 3 positional arguments")
    uv = np.zeros((2, 2))
    with pytest.raises(ValueError, match=r"3 cameras \('cam0', 'cam1', 'cam2'\).*result\.stereo_rig\(a, b\)"):
        reconstruct.triangulate(res, uv, uv)
    with pytest.raises(ValueError, match=r"Rig of 3 cameras: pass rig\.pair\(i, j\)"):
        reconstruct.triangulate(res.rig, uv, uv)
    reconstruct.triangulate(res.stereo_rig("cam0", "cam2"), uv, uv)  # the way it names works
    # the JSON document holds the fit: each camera rebuilt from it (calib.camera_from_dict) projects as the
    # fitted one (JSON keeps a float's repr; the rebuilt camera renormalises its port normal: one ulp measured,
    # RIG_DOC_PIXEL_REL), and the plane and rig poses are the result's
    doc = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    pts = np.array([[0.1, -0.05, 1.2], [-0.2, 0.1, 1.6]])
    for name, cam in res.cameras.items():
        back = calib.camera_from_dict(doc["cameras"][name])
        np.testing.assert_allclose(
            np.asarray(back.project(pts)), np.asarray(cam.project(pts)), rtol=RIG_DOC_PIXEL_REL, atol=0
        )
        np.testing.assert_array_equal(doc["cameras"][name]["R_from_ref"], res.cam_from_ref[name][0])
        np.testing.assert_array_equal(doc["cameras"][name]["t_from_ref"], res.cam_from_ref[name][1])
    assert doc["interface"]["distance"] == float(res.interface.distance) and doc["shared_port"] is True
    np.testing.assert_array_equal(doc["per_frame_rms_px"], res.per_frame_rms)


@pytest.fixture(scope="module")
def pair_scene():
    rig = stereo_rig(0.2)
    board = checkerboard_points(7, 5, 0.04)
    views = stereo_views(rig, board, 6, seed=3, noise_px=0.2)
    frames = []
    for v, obj in enumerate(views.object_points):
        left = (obj, views.image_points_left[v])
        right = (obj, views.image_points_right[v])
        if v == 0:
            frames.append({"left": left})  # the right camera missed this frame
        elif v == 1:
            keep = np.arange(len(obj)) % 3 != 0  # the left camera saw two thirds of the board
            frames.append({"left": (obj[keep], left[1][keep]), "right": right})
        else:
            frames.append({"left": left, "right": right})
    return rig, views, frames


@pytest.fixture(scope="module")
def pair_fit(pair_scene):
    rig, _, frames = pair_scene
    in_air = {"left": (rig.left.K, rig.left.dist), "right": (rig.right.K, rig.right.dist)}
    return calib.calibrate_rig(in_air, frames, ratio=1.333)


def test_port_per_camera_with_partial_views(pair_scene, pair_fit):
    rig, views, frames = pair_scene
    res = pair_fit
    assert res.success and not res.shared_port and res.interface is None
    assert np.isnan(res.per_frame_rms[0, 1]) and np.isfinite(res.per_frame_rms[0, 0])
    assert res.inliers["right"][0] is None and len(res.inliers["left"][1]) == sum(np.arange(35) % 3 != 0)
    truth = {"left": rig.left.port, "right": rig.right.port}
    # against the Cramer-Rao bound at the truth (not the fit's own std), the groups either fit kept free
    crb = calib.rig_cramer_rao_bound(
        {"left": rig.left, "right": rig.right},
        {"left": (np.eye(3), np.zeros(3)), "right": (rig.R, rig.t)},
        frames,
        views.poses_left,
        views.noise_px,
        free=sorted(set(res.determined["left"]) | set(res.determined["right"])),
    )
    for name in ("left", "right"):
        err = float(res.ports[name].distance) - float(truth[name].distance)
        assert abs(err) < RIG_CRB_SIGMAS * crb.std[f"{name}_distance"]
    pair = res.stereo_rig("left", "right")
    assert np.degrees(np.arccos(np.clip((np.trace(pair.R @ rig.R.T) - 1) / 2, -1, 1))) < 0.1
    assert np.linalg.norm(pair.t - rig.t) < 0.002


def test_the_fit_does_not_depend_on_the_order_of_the_cameras(pair_scene, pair_fit):
    """The pair given right camera first (the reference): every fit runs in the order of the names, so the
    same rig, ports and verdicts come back, in the caller's order and reference frame (issue 25 item 7)."""
    rig, _, frames = pair_scene
    res = calib.calibrate_rig(
        {"right": (rig.right.K, rig.right.dist), "left": (rig.left.K, rig.left.dist)}, frames, ratio=1.333
    )
    assert res.names == ("right", "left") and res.determined == pair_fit.determined
    assert abs(res.rms - pair_fit.rms) < RIG_ABS
    for name in ("left", "right"):
        a, b = res.ports[name], pair_fit.ports[name]
        assert abs(float(a.distance) - float(b.distance)) < RIG_ABS
        assert np.allclose(np.asarray(a.normal), np.asarray(b.normal), atol=RIG_ABS, rtol=0)
        assert {g: v.kind for g, v in res.verdicts[name].items()} == {
            g: v.kind for g, v in pair_fit.verdicts[name].items()
        }
    # the ports' std (the rig's entries are relative to another reference camera)
    ports = [k for k in pair_fit.std if not re.search(r"_(rvec|t)\d$", k)]
    assert ports and all(abs(res.std[k] / pair_fit.std[k] - 1) < RIG_ORDER_STD_REL for k in ports)
    R, t = res.rig.cam_from_cam(1, 0)  # left_from_right, given right first
    R0, t0 = pair_fit.rig.cam_from_cam(0, 1)
    assert np.allclose(R, R0, atol=RIG_ABS, rtol=0) and np.allclose(t, t0, atol=RIG_ABS, rtol=0)
    assert res.warnings == pair_fit.warnings


def _frames_ok():
    obj = np.c_[np.random.default_rng(0).uniform(0, 0.2, (8, 2)), np.zeros(8)]
    px = np.random.default_rng(1).uniform(100, 900, (8, 2))
    return obj, px


CAMS = {"a": (TYPICAL_K, np.zeros(5)), "b": (TYPICAL_K, np.zeros(5))}


@pytest.mark.parametrize(
    "cameras, frames, match",
    [
        ({}, [{"a": _frames_ok()}], "cameras must be a non-empty dict"),
        ({"a": TYPICAL_K}, [{"a": _frames_ok()}], r"cameras\['a'\] must be a \(K, dist\) pair"),
        (CAMS, [], "frames must be a non-empty list"),
        (
            CAMS,
            [{"a": _frames_ok(), "b": _frames_ok()}, {"c": _frames_ok()}],
            r"frames\[1\] names camera 'c'",
        ),
        (CAMS, [{"a": _frames_ok(), "b": _frames_ok()}, {}], r"frames\[1\] has no camera"),
        (
            CAMS,
            [{"a": (np.zeros((8, 2)), np.zeros((8, 2)))}],
            r"frames\[0\]\['a'\] object_points must have shape",
        ),
        (
            CAMS,
            [{"a": (np.zeros((8, 3)), np.zeros((8, 3)))}],
            r"frames\[0\]\['a'\] image_points must have shape",
        ),
        (
            CAMS,
            [{"a": (_frames_ok()[0], _frames_ok()[1][:7])}],
            "object_points has 8 rows but image_points has 7",
        ),
        (CAMS, [{"a": _frames_ok()}], r"cameras\['b'\] appears in no frame"),
        (CAMS, [{"a": _frames_ok()}, {"b": _frames_ok()}], "camera 'b' shares no frame with the reference"),
    ],
)
def test_bad_input_names_the_argument(cameras, frames, match):
    with pytest.raises(ValueError, match=match):
        calib.calibrate_rig(cameras, frames)


def test_bad_options_name_the_argument():
    frames = [{"a": _frames_ok(), "b": _frames_ok()}]
    with pytest.raises(ValueError, match="fix: unknown parameter 'tilt'"):
        calib.calibrate_rig(CAMS, frames, fix=("tilt",))
    with pytest.raises(ValueError, match="layers: with shared_port=True give one sequence"):
        calib.calibrate_rig(CAMS, frames, shared_port=True, layers={"a": ((0.01, 1.5),)})
    with pytest.raises(ValueError, match="layers names camera 'z'"):
        calib.calibrate_rig(CAMS, frames, layers={"z": ((0.01, 1.5),)})
    # the housing's settings, checked for a rig as for a housing (every one is read: issue 25)
    # intrinsics belong to cameras (a shared port too): a camera's name keys them, never a port's
    with pytest.raises(ValueError, match=r"refine_intrinsics names 'shared', not in cameras \(known: a, b\)"):
        calib.calibrate_rig(CAMS, frames, shared_port=True, refine_intrinsics={"shared": True})
    with pytest.raises(ValueError, match=r"^nominal_distance must be a finite number > 0"):
        calib.calibrate_rig(CAMS, frames, nominal_distance=-0.05)
    with pytest.raises(ValueError, match="nominal_distance names port 'z'"):
        calib.calibrate_rig(CAMS, frames, nominal_distance={"z": 0.05})


@pytest.mark.slow  # a fit with the intrinsics free compiles its own solver: ~30 s on 2 loaded cores
def test_refine_intrinsics_per_camera(pair_scene):
    """The right camera's in-air fx and fy 1 % off (10 px): refine_intrinsics estimates each camera's fx, fy,
    cx, cy with its port; the right camera's fx and fy move towards the truth and end within RIG_CRB_SIGMAS
    of their reported std (measured: 7.3 px of fy's 10 left, 1.7 std)."""
    rig, _, frames = pair_scene
    K = np.asarray(rig.right.K).copy()
    K[0, 0] *= 1.01
    K[1, 1] *= 1.01
    in_air = {"left": (rig.left.K, rig.left.dist), "right": (K, rig.right.dist)}
    res = calib.calibrate_rig(in_air, frames, ratio=1.333, refine_intrinsics=True)
    assert all("intrinsics" in res.determined[n] for n in ("left", "right"))
    for i, name in enumerate(("right_k_fx", "right_k_fy")):
        err = float(res.cameras["right"].K[i, i] - rig.right.K[i, i])
        assert abs(err) < K[i, i] - rig.right.K[i, i]
        assert abs(err) < RIG_CRB_SIGMAS * K[i, i] * res.std[name]
