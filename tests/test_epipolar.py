"""Refractive epipolar curves: exact at the true depth, the distance residual, the departure from a line.

Tolerances (tests/tolerances.py): EPIPOLAR_PX bounds the curve at a point's true depth against that point's
own projection (the same float64 formula, two evaluation orders); EPIPOLAR_DEPTH_REL the depth recovered by
the residual's Gauss-Newton on the inverse depth.
"""

import numpy as np
import pytest

import flatport
from flatport import reconstruct
from flatport.data_synth import stereo_rig, stereo_scene_points
from tests.tolerances import EPIPOLAR_DEPTH_REL, EPIPOLAR_PX


@pytest.fixture(scope="module")
def rig():
    return stereo_rig(baseline=0.2)


@pytest.fixture(scope="module")
def points(rig):
    return stereo_scene_points(rig, 60, depth=(0.5, 6.0), seed=3, noise_px=0.0)


def test_curve_passes_through_the_true_match(rig, points):
    z = points.points_left[:, 2]
    C = np.asarray(reconstruct.epipolar_curve(rig, points.true_pixels_left, np.stack([z, 2 * z], 1)))
    assert C.shape == (60, 2, 2)
    assert np.max(np.abs(C[:, 0] - points.true_pixels_right)) < EPIPOLAR_PX
    assert np.all(np.isfinite(C[:, 1]))


def test_curve_is_nan_in_front_of_the_port(rig):
    C = np.asarray(reconstruct.epipolar_curve(rig, [[640.0, 480.0]], [0.01, 1.0]))
    assert np.all(np.isnan(C[0, 0])) and np.all(np.isfinite(C[0, 1]))


def test_distance_is_zero_on_the_curve_and_the_offset_across_it(rig, points):
    res = reconstruct.epipolar_distance(rig, points.true_pixels_left, points.true_pixels_right)
    assert np.all(np.asarray(res.valid))
    assert np.max(np.asarray(res.distance)) < EPIPOLAR_PX
    z = points.points_left[:, 2]
    assert np.max(np.abs(np.asarray(res.depth) / z - 1)) < EPIPOLAR_DEPTH_REL
    # move each right pixel 2 px along the curve's normal there: the residual is 2 px (the curve bends by
    # far less than a pixel over the foot's neighbourhood)
    C = np.asarray(
        reconstruct.epipolar_curve(rig, points.true_pixels_left, np.stack([z * 0.999, z * 1.001], 1))
    )
    tangent = C[:, 1] - C[:, 0]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.linalg.norm(tangent, axis=1, keepdims=True)
    moved = reconstruct.epipolar_distance(rig, points.true_pixels_left, points.true_pixels_right + 2 * normal)
    np.testing.assert_allclose(np.asarray(moved.distance), 2.0, atol=1e-3)


def test_distance_beyond_the_depth_range_is_to_the_curve_end(rig, points):
    i = int(np.argmin(points.points_left[:, 2]))
    uv_l, uv_r = points.true_pixels_left[i : i + 1], points.true_pixels_right[i : i + 1]
    z = float(points.points_left[i, 2])
    res = reconstruct.epipolar_distance(rig, uv_l, uv_r, depth_range=(2 * z, 50.0))
    end = np.asarray(reconstruct.epipolar_curve(rig, uv_l, [2 * z]))[0, 0]
    assert float(res.distance[0]) == pytest.approx(np.linalg.norm(end - uv_r[0]), rel=1e-9)
    assert float(res.depth[0]) == pytest.approx(2 * z, rel=1e-12)


def test_departure_from_a_line(rig):
    corners = np.array([[640.0, 0.0], [960.0, 240.0], [640.0, 480.0]])
    dep = reconstruct.epipolar_departure(rig, corners, (0.3, 100.0), rig.image_size, undistorted=True)
    # refraction bends the curve of a pixel away from the image's middle row by pixels (7.3 and 6.5 px
    # measured); in the middle row the ray stays near the plane of the baseline and the axes: almost straight
    assert dep[0] > 4.0 and dep[1] > 4.0 and dep[2] < 0.5
    # in air (r = 1) without distortion the curve is the pinhole's epipolar line
    air = lambda cam: flatport.RefractiveCamera(cam.K, None, flatport.FlatPort(cam.port.normal, 0.05, 1.0))
    pin = stereo_rig(
        0.2, K_left=np.asarray(rig.left.K), K_right=np.asarray(rig.right.K), dist_left=None, dist_right=None
    )
    pin = type(pin)(air(pin.left), air(pin.right), pin.R, pin.t, pin.image_size)
    assert np.nanmax(reconstruct.epipolar_departure(pin, corners, (0.3, 100.0), pin.image_size)) < 1e-6


@pytest.mark.parametrize(
    "depth_range, message",
    [((2.0, 1.0), "0 < z_near < z_far"), ((-1.0, 2.0), "0 < z_near < z_far"), ((1.0,), "(z_near, z_far)")],
)
def test_bad_depth_range(rig, points, depth_range, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        reconstruct.epipolar_distance(rig, points.true_pixels_left, points.true_pixels_right, depth_range)


def test_bad_shapes(rig):
    with pytest.raises(ValueError, match="uv_left"):
        reconstruct.epipolar_curve(rig, np.zeros((3, 3)), [1.0])
    with pytest.raises(ValueError, match="depths"):
        reconstruct.epipolar_curve(rig, np.zeros((3, 2)), np.ones((2, 4)))
    with pytest.raises(ValueError, match="same number of rows"):
        reconstruct.epipolar_distance(rig, np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"\.left, \.right"):
        reconstruct.epipolar_curve(object(), np.zeros((3, 2)), [1.0])
