"""flatport.io.opencv_yaml: stereoCalibrate-style YAML with the ports; a file without ports is the pinhole rig
OpenCV itself projects with (cv2.projectPoints through flatport.opencv_adapter)."""

import numpy as np
import pytest

import flatport
from flatport import io, opencv_adapter
from flatport.calib import StereoRig
from tests import io_helpers as h
from tests import tolerances as tol


def test_opencv_stereo_round_trip(tmp_path):
    tank = h.tank_rig(distorted=True, centred=False)
    path = tmp_path / "stereo.yaml"
    io.write_opencv_stereo(tank.pair(0, 2), path)
    doc = opencv_adapter.read_yaml(path)
    assert {"K1", "D1", "K2", "D2", "R", "T", "port1_normal", "port2_layers", "image_width"} <= set(doc)
    back = io.read_opencv_stereo(path)
    assert isinstance(back, StereoRig) and back.image_size == tank.image_size
    pts = h.scene_points(tank, n=60)
    pair = tank.pair(0, 2)
    left_pts = tank.points_in_camera(pts, 0)
    for c in range(2):
        assert np.abs(h.pixels(back, c, left_pts) - h.pixels(pair, c, left_pts)).max() < tol.IO_ROUND_TRIP_PX


def test_opencv_plain_stereo_file_is_the_pinhole_rig(tmp_path):
    K1 = np.array([[900.0, 0, 330], [0, 905, 245], [0, 0, 1]])
    K2 = np.array([[910.0, 0, 318], [0, 908, 250], [0, 0, 1]])
    D1, D2 = np.array([[-0.1, 0.05, 1e-3, -5e-4, 0.0]]), np.array([[-0.08, 0.02, 0.0, 2e-4, 0.01]])
    R = h.rotation([0.01, -0.05, 0.002])
    T = np.array([[-0.12], [0.001], [0.004]])
    path = tmp_path / "plain.yml"
    opencv_adapter.write_yaml(path, dict(M1=K1, D1=D1, M2=K2, D2=D2, R=R, T=T))
    notes = []
    rig = io.read_opencv_stereo(path, notes=notes)
    assert len(notes) == 2 and "pinhole camera" in notes[0]
    pts = np.c_[
        np.linspace(-0.3, 0.3, 20), np.linspace(0.2, -0.2, 20), np.linspace(1.5, 4.0, 20)
    ]  # inside both images
    for c, (K, D, Rc, tc) in enumerate(((K1, D1, np.eye(3), np.zeros(3)), (K2, D2, R, T.ravel()))):
        want = opencv_adapter.project_points(pts, opencv_adapter.rodrigues(Rc), tc, K, D.ravel())
        assert np.abs(h.pixels(rig, c, pts) - want).max() < tol.PEER_SAME_MODEL_PX


def test_opencv_bad_input_and_refusals(tmp_path):
    path = tmp_path / "s.yaml"
    opencv_adapter.write_yaml(
        path, dict(K1=np.eye(3), D1=np.zeros((1, 5)), K2=np.eye(3), R=np.eye(3), T=np.zeros((3, 1)))
    )
    with pytest.raises(ValueError, match="missing key D2 .*expected OpenCV's distortion"):
        io.read_opencv_stereo(path)
    opencv_adapter.write_yaml(
        path, dict(K1=np.eye(3), D1=np.zeros((1, 5)), K2=np.eye(3), D2=np.zeros((1, 5)), T=np.zeros((3, 1)))
    )
    with pytest.raises(ValueError, match=r"missing key R \(the 3 x 3 rotation"):
        io.read_opencv_stereo(path)
    opencv_adapter.write_yaml(
        path,
        dict(
            K1=np.eye(3),
            D1=np.zeros((1, 5)),
            K2=np.eye(3),
            D2=np.zeros((1, 5)),
            R=np.eye(3) * 2,
            T=np.zeros((3, 1)),
        ),
    )
    with pytest.raises(ValueError, match="R/T"):
        io.read_opencv_stereo(path)
    opencv_adapter.write_yaml(
        path,
        dict(
            K1=np.eye(3),
            D1=np.zeros((1, 5)),
            K2=np.eye(3),
            D2=np.zeros((1, 5)),
            R=np.eye(3),
            T=np.zeros((3, 1)),
            port1_normal=np.array([[0.0], [0], [1]]),
        ),
    )
    with pytest.raises(ValueError, match="missing key.*port1_distance"):
        io.read_opencv_stereo(path)
    path.write_text("%YAML:1.0\n---\nK1: [unclosed\n")
    with pytest.raises(ValueError, match="not a valid OpenCV FileStorage"):
        io.read_opencv_stereo(path)
    tank = h.tank_rig(distorted=False)
    with pytest.raises(ValueError, match=r"holds two cameras; the rig has 3: write rig.pair\(i, j\)"):
        io.opencv_yaml.opencv_stereo_document(tank)
    assert isinstance(tank.cameras[0], flatport.RefractiveCamera)
