"""Public names no other test calls directly, each against an independent statement of what it does.

`flatport.refract_direction` against Snell's law in its geometric form (unit, coplanar with the ray and the
normal, sin(theta_out) = mu sin(theta_in)); `calib.camera_to_dict` by its round trip through JSON;
`reconstruct.point_mesh` by the mesh it builds; `data_synth.project_board` against the projection of the
posed points; `data_synth.charuco_texture` by the printed layout (black squares where they belong).
Tolerance: ROUND_TRIP_REL (rounding of a few unit-vector operations).
"""

import json

import jax
import numpy as np
import pytest

import flatport
from flatport import calib, reconstruct
from flatport.data_synth import BoardSpec, charuco_texture, checkerboard_points, project_board
from tests.tolerances import ROUND_TRIP_REL

K = np.array([[900.0, 0.0, 640.0], [0.0, 910.0, 480.0], [0.0, 0.0, 1.0]])


def _unit(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def test_refract_direction_is_snells_law():
    rng = np.random.default_rng(3)
    normal = _unit(np.array([0.1, -0.05, 1.0]))
    v = _unit(rng.normal(size=(200, 3)))
    v = np.where((v @ normal)[:, None] < 0, -v, v)  # n . v > 0, as the function requires
    for mu in (1 / 1.333, 1.0, 1.333):
        out, ok = (np.asarray(a) for a in flatport.refract_direction(v, normal, mu))
        sin_in = np.linalg.norm(np.cross(v, normal), axis=1)
        tir = mu * sin_in > 1.0
        np.testing.assert_array_equal(ok, ~tir)  # invalid exactly where the ray is totally reflected
        o, vi = out[ok], v[ok]
        np.testing.assert_allclose(np.linalg.norm(o, axis=1), 1.0, atol=ROUND_TRIP_REL)
        np.testing.assert_allclose(
            np.linalg.norm(np.cross(o, normal), axis=1), mu * sin_in[ok], atol=ROUND_TRIP_REL
        )
        coplanar = np.einsum("ij,ij->i", np.cross(vi, normal), o)
        np.testing.assert_allclose(coplanar, 0.0, atol=ROUND_TRIP_REL)
        assert np.all(o @ normal > 0)  # it goes on through the plane
        if mu == 1.0:
            np.testing.assert_allclose(o, vi, atol=ROUND_TRIP_REL)
    assert tir.any()  # mu = 1.333 (last): from the denser side, some of the 200 rays are totally reflected


def test_camera_to_dict_round_trip():
    port = flatport.FlatPort(_unit(np.array([0.02, -0.01, 1.0])), 0.047, 1.334, layers=((0.012, 1.49),))
    cam = flatport.RefractiveCamera(K, [-0.08, 0.02, 1e-4, -2e-4, 0.001], port)
    doc = json.loads(json.dumps(calib.camera_to_dict(cam)))
    assert set(doc) == {"K", "dist", "port"} and doc["port"]["layers"] == [[0.012, 1.49]]
    back = calib.camera_from_dict(doc)
    pts = np.array([[0.1, -0.05, 1.2], [-0.3, 0.2, 2.5], [0.0, 0.0, 0.8]])
    np.testing.assert_array_equal(np.asarray(back.project(pts)), np.asarray(cam.project(pts)))
    np.testing.assert_array_equal(np.asarray(back.K), np.asarray(cam.K))
    np.testing.assert_array_equal(np.asarray(back.port.normal), np.asarray(cam.port.normal))


def test_point_mesh():
    mesh = reconstruct.point_mesh()
    assert mesh.axis_names == ("points",) and mesh.size == len(jax.devices())
    assert list(reconstruct.point_mesh(jax.devices()[:1]).devices.ravel()) == jax.devices()[:1]
    with pytest.raises(TypeError, match="devices must be a sequence"):
        reconstruct.point_mesh("cpu")
    with pytest.raises(ValueError, match="at least one"):
        reconstruct.point_mesh([])


def test_project_board_is_the_projection_of_the_posed_board():
    cam = flatport.RefractiveCamera(
        K, [-0.05, 0.01, 0.0, 0.0, 0.0], flatport.FlatPort([0, 0, 1.0], 0.05, 1.333)
    )
    board = checkerboard_points(5, 4, 0.03)
    poses = [
        (np.array([0.2, -0.1, 0.05]), np.array([-0.05, 0.02, 0.9])),
        (np.zeros(3), np.array([0, 0, 1.5])),
    ]
    got = project_board(cam, board, poses)
    assert len(got) == 2
    for (rvec, tvec), uv in zip(poses, got, strict=True):
        R = np.asarray(flatport.rotation_from_rvec(rvec))
        np.testing.assert_allclose(uv, np.asarray(cam.project(board @ R.T + tvec)), rtol=0, atol=1e-9)
    behind = project_board(cam, board, [(np.zeros(3), np.array([0.0, 0.0, -1.0]))])[0]
    assert np.all(np.isnan(behind))  # behind the camera: NaN rows
    assert project_board(cam, board, []) == []


def test_charuco_texture_layout():
    spec = BoardSpec("charuco", 5, 4, 0.04, 0.03, "DICT_4X4_50")
    pps = 40
    tex = charuco_texture(spec, pixels_per_square=pps)
    assert tex.dtype == np.uint8 and tex.shape == (4 * pps, 5 * pps)
    cells = tex.reshape(4, pps, 5, pps).transpose(0, 2, 1, 3)
    inner = cells[:, :, 3:-3, 3:-3].reshape(4, 5, -1)
    black = inner.max(axis=2) < 60  # a plain black square (no marker)
    marker = (inner.min(axis=2) < 60) & (inner.max(axis=2) > 200)  # white square holding a black marker
    parity = (np.add.outer(np.arange(4), np.arange(5)) % 2).astype(bool)
    assert (np.array_equal(black, ~parity) or np.array_equal(black, parity)) and np.array_equal(
        marker, ~black
    )
