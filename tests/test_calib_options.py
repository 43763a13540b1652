"""calib.CalibOptions, the one record of the calibration settings, and data_synth.CameraSpec, one side of
`stereo_rig`: the record and the keyword form are one call (results equal to the bit, so no tolerance), an
unknown keyword is a TypeError naming it, another type as the record is a TypeError.

Scenes: the typical scene (8 views), AquaCal's minimal scene (6 frames), a stereo rig with 6 views.
"""

import dataclasses
import json

import numpy as np
import pytest

from flatport import calib
from flatport.data_synth import CameraSpec, checkerboard_points, multicam, stereo_rig, typical_scene
from flatport.data_synth.rig import RIGHT, stereo_views


def _doc(res):
    """The result's JSON document without its wall-clock timings (json: NaN and floats written exactly)."""

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if not k.startswith("timings")}
        if isinstance(x, list | tuple):
            return [strip(v) for v in x]
        return x

    return json.dumps(strip(res.to_dict()), sort_keys=True, default=lambda o: np.asarray(o).tolist())


def _same(a, b):
    assert _doc(a) == _doc(b)
    assert np.array_equal(a.rvecs, b.rvecs) and np.array_equal(a.tvecs, b.tvecs)


def test_housing_record_and_keywords_are_one_call():
    s = typical_scene(0, n_views=8)
    args = (s.object_points, s.image_points, s.K, s.dist)
    kw = calib.calibrate_housing(*args, ratio=1.333, fix=("normal",), robust=True, select=False)
    rec = calib.calibrate_housing(
        *args, calib.CalibOptions(ratio=1.333, fix=("normal",), robust=True), select=False
    )
    _same(kw, rec)


def test_rig_record_and_keywords_are_one_call():
    sc = multicam.aquacal_minimal_scene(42, n_frames=6)
    kw = calib.calibrate_rig(sc.in_air, sc.frames, shared_port=True, ratio=1.333, robust=True)
    rec = calib.calibrate_rig(
        sc.in_air, sc.frames, calib.CalibOptions(ratio=1.333, robust=True), shared_port=True
    )
    _same(kw, rec)


def test_stereo_record_and_keywords_are_one_call():
    rig = stereo_rig(0.2)
    v = stereo_views(rig, checkerboard_points(9, 6, 0.03), 6, 2)
    args = (v.object_points, v.image_points_left, v.image_points_right)
    args += (rig.left.K, rig.left.dist, rig.right.K, rig.right.dist)
    said = []
    kw = calib.calibrate_stereo(*args, ratio=1.333, fix=("ratio",))
    rec = calib.calibrate_stereo(*args, calib.CalibOptions(ratio=1.333, fix=("ratio",), progress=said.append))
    _same(kw.rig_result, rec.rig_result)  # the joint fit, whose result StereoResult re-labels
    assert np.array_equal(kw.R, rec.R) and np.array_equal(kw.t, rec.t) and kw.std == rec.std
    assert said  # the joint fit reports its stages
    n = len(said)
    _same(kw.left, rec.left)  # each camera alone: the same settings, not reported
    assert len(said) == n


def test_unknown_keyword_and_wrong_record_type():
    objs, imgs, K = [np.zeros((6, 3))] * 3, [np.zeros((6, 2))] * 3, np.eye(3)
    with pytest.raises(TypeError, match=r"calibrate_housing\(\) got an unexpected keyword argument 'rati'"):
        calib.calibrate_housing(objs, imgs, K, None, rati=1.333)
    # calibrate_rig reads every setting of the housing's (issue 25: a mono calibration is a rig of one camera)
    with pytest.raises(TypeError, match=r"calibrate_rig\(\) got an unexpected keyword argument 'rati'"):
        calib.calibrate_rig({"a": (K, None)}, [], rati=1.333)
    with pytest.raises(TypeError, match=r"calibrate_stereo\(\) got an unexpected keyword argument 'select'"):
        calib.calibrate_stereo(objs, imgs, imgs, K, None, K, None, select=False)
    with pytest.raises(TypeError, match=r"calibrate_stereo\(\) does not read CalibOptions.layers"):
        calib.calibrate_stereo(objs, imgs, imgs, K, None, K, None, calib.CalibOptions(layers=((0.01, 1.49),)))
    with pytest.raises(TypeError, match="options must be a CalibOptions, got dict"):
        calib.calibrate_housing(objs, imgs, K, None, {"ratio": 1.333})
    with pytest.raises(TypeError, match="options must be a CalibOptions, got float"):
        calib.calibrate_rig({"a": (K, None)}, [], 1.333)
    with pytest.raises(dataclasses.FrozenInstanceError):
        calib.CalibOptions().ratio = 1.333
    # the values are still checked where the calls read them
    with pytest.raises(ValueError, match=r"^ratio must be a finite number > 0"):
        calib.calibrate_housing(objs, imgs, K, None, calib.CalibOptions(ratio=-1.0))


def test_stereo_rig_camera_spec_and_keywords_are_one_rig():
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    kw = stereo_rig(0.3, K_left=K, dist_left=None, dist_right=None, image_size=(640, 480))
    rec = stereo_rig(
        0.3, left=CameraSpec(K, None), right=dataclasses.replace(RIGHT, dist=None), image_size=(640, 480)
    )
    for a, b in ((kw.left, rec.left), (kw.right, rec.right)):
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist) and not np.any(a.dist)
        assert np.array_equal(a.port.normal, b.port.normal) and float(a.port.distance) == float(
            b.port.distance
        )
    assert np.array_equal(kw.R, rec.R) and np.array_equal(kw.t, rec.t) and kw.image_size == rec.image_size
    port = rec.left.port
    both = stereo_rig(0.2, left=CameraSpec(K, None), port_left=port, port_right=port)
    assert both.left.port is port and both.right.port is port
    with pytest.raises(TypeError, match=r"stereo_rig\(\) got an unexpected keyword argument 'K_centre'"):
        stereo_rig(0.2, K_centre=K)
    with pytest.raises(TypeError, match="left must be a data_synth.CameraSpec"):
        stereo_rig(0.2, left=(K, None))
