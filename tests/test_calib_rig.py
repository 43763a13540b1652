"""calib.Rig (C cameras) and calib.StereoRig (its two-camera case): poses between cameras, JSON round trips,
bad input. Exact algebra up to rounding: RIG_ABS (tests/tolerances.py)."""

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport.data_synth import stereo_rig
from flatport.data_synth.views import typical_camera
from tests.tolerances import RIG_ABS


def _rotation(rvec):
    return np.asarray(flatport.rotation_from_rvec(np.asarray(rvec, np.float64)))


@pytest.fixture(scope="module")
def three():
    cam = typical_camera()
    Rs = [np.eye(3), _rotation([0.0, 0.05, 0.01]), _rotation([0.02, -0.04, 0.0])]
    ts = [np.zeros(3), np.array([-0.1, 0.0, 0.002]), np.array([0.1, 0.01, 0.0])]
    return calib.Rig([cam, cam, cam], Rs, ts, image_size=(1280, 960))


def test_pair_and_points_agree(three):
    pts = np.array([[0.1, -0.2, 1.5], [0.0, 0.0, 3.0]])
    pair = three.pair(1, 2)
    assert isinstance(pair, calib.StereoRig) and isinstance(pair, calib.Rig)
    assert np.allclose(
        pair.to_right(three.points_in_camera(pts, 1)), three.points_in_camera(pts, 2), atol=RIG_ABS
    )
    rvec, tvec = np.array([0.3, -0.1, 0.2]), np.array([0.05, 0.0, 1.2])
    r2, t2 = three.board_pose_in_camera(rvec, tvec, 2)
    board = np.array([[0.0, 0.0, 0.0], [0.03, 0.06, 0.0]])
    direct = three.points_in_camera(board @ _rotation(rvec).T + tvec, 2)
    assert np.allclose(board @ _rotation(r2).T + t2, direct, atol=RIG_ABS)
    assert pair.image_size == (1280, 960) and pair.baseline == pytest.approx(np.linalg.norm(pair.t))


def test_json_round_trips(tmp_path, three):
    three.save(tmp_path / "rig.json")
    back = calib.Rig.load(tmp_path / "rig.json")
    assert type(back) is calib.Rig and back.n_cameras == 3 and back.image_size == (1280, 960)
    assert np.array_equal(back.rotations, three.rotations) and np.array_equal(
        back.translations, three.translations
    )
    syn = stereo_rig(0.2)
    syn.save(tmp_path / "stereo.json")
    for loaded in (calib.StereoRig.load(tmp_path / "stereo.json"), calib.Rig.load(tmp_path / "stereo.json")):
        assert isinstance(loaded, calib.StereoRig)
        assert np.array_equal(loaded.R, syn.R) and np.array_equal(loaded.t, syn.t)
        pts = np.array([[0.1, -0.05, 1.2]])
        assert np.array_equal(np.asarray(loaded.right.project(pts)), np.asarray(syn.right.project(pts)))
    # a calibrated rig has no image size, and its file has no image_size key (unchanged format)
    bare = calib.StereoRig(syn.left, syn.right, syn.R, syn.t)
    assert bare.image_size is None and "image_size" not in bare.to_dict()
    assert set(bare.to_dict()) == {"schema", "left", "right", "R", "t"}


def test_bad_input(three):
    cam = three.cameras[0]
    with pytest.raises(ValueError, match="R must be a rotation matrix"):
        calib.StereoRig(cam, cam, 2 * np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="t must have shape"):
        calib.StereoRig(cam, cam, np.eye(3), np.zeros(2))
    with pytest.raises(TypeError, match=r"cameras\[1\] must be a flatport.RefractiveCamera"):
        calib.Rig([cam, "camera"], [np.eye(3)] * 2, [np.zeros(3)] * 2)
    with pytest.raises(ValueError, match="2 cameras need 2 rotations"):
        calib.Rig([cam, cam], [np.eye(3)], [np.zeros(3)] * 2)
    with pytest.raises(ValueError, match="reflection"):
        calib.Rig([cam, cam], [np.eye(3), np.diag([1.0, 1.0, -1.0])], [np.zeros(3)] * 2)
    with pytest.raises(ValueError, match="not a rig file"):
        calib.Rig.from_dict({"schema": "other"})
    with pytest.raises(ValueError, match=r"rig: missing key\(s\) translations"):
        calib.Rig.from_dict({k: v for k, v in three.to_dict().items() if k != "translations"})
