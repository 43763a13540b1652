"""flatport.io.aquacal: AquaCal's calibration.json, against AquaCal's own model (interface_model.py: the
interface point of a camera at (C_x, C_y, water_z), the normal from the water to the air; Snell's law at that
plane; OpenCV's pinhole and distortion)."""

import json

import numpy as np
import pytest

import flatport
from flatport import io
from flatport.calib import Rig
from tests import io_helpers as h
from tests import tolerances as tol

BOARD = dict(squares_x=12, squares_y=9, square_size=0.06, marker_size=0.045, dictionary="DICT_5X5_100")


def aquacal_project(doc, name, X):
    """Pixels (N, 2) of world points X (N, 3) in camera `name` of an AquaCal document, from its model."""
    cam = doc["cameras"][name]
    K, d = np.array(cam["intrinsics"]["K"]), np.array(cam["intrinsics"]["dist_coeffs"])
    R, t = np.array(cam["extrinsics"]["R"]), np.array(cam["extrinsics"]["t"])
    n = np.array(doc["interface"]["normal"])  # water -> air
    n_air, n_water = doc["interface"]["n_air"], doc["interface"]["n_water"]
    C = -R.T @ t
    P0 = np.array([C[0], C[1], cam["water_z"]])
    m = -n / np.linalg.norm(n)
    hc = m @ (P0 - C)
    X = np.asarray(X, np.float64)
    hp = (X - P0[None, :]) @ m
    foot_c, foot_p = C + m * hc, X - hp[:, None] * m[None, :]
    v = foot_p - foot_c[None, :]
    r = np.linalg.norm(v, axis=1)
    depths = np.stack([np.full_like(hp, hc), hp], axis=1)
    tan_air = h.snell_planar_offset(depths, [n_air, n_water], r)
    interface = foot_c[None, :] + v / r[:, None] * (hc * tan_air)[:, None]
    q = interface @ R.T + t[None, :]
    xd, yd = h.opencv_distort(q[:, 0] / q[:, 2], q[:, 1] / q[:, 2], d)
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


@pytest.fixture(scope="module")
def rig():
    return h.down_rig()


def _pts(rig):
    return h.scene_points(rig, n=120, centre=(0.0, 0.0, 1.6), half=(0.3, 0.2, 0.4))


def test_aquacal_round_trip_and_aquacal_model(tmp_path, rig):
    path = tmp_path / "calibration.json"
    notes = []
    io.write_aquacal(rig, path, board=BOARD, names=["a", "b", "c"], notes=notes)
    doc = json.loads(path.read_text())
    assert doc["version"] == "1.0" and list(doc["cameras"]) == ["a", "b", "c"] and doc["board"] == BOARD
    assert doc["interface"]["normal"] == [0.0, 0.0, -1.0]  # the only normal AquaCal's projector takes
    assert len(notes) == 1 and "turned by 2.06" in notes[0]  # the surface's tilt: atan(|(0.03, -0.02)|)
    wz = [doc["cameras"][k]["water_z"] for k in "abc"]
    assert np.allclose(wz, wz[0], rtol=0, atol=1e-15)  # one surface: one water_z
    Q = io.aquacal.aquacal_world_from_reference(rig)
    notes = []
    back = io.read_aquacal(path, notes=notes)
    assert "cameras a, b, c" in notes[0]
    pts = _pts(rig)
    assert len(pts) > 60
    pts_aquacal = pts @ Q.T  # the same points in AquaCal's world
    for c, name in enumerate("abc"):
        uv = h.pixels(rig, c, pts)
        assert np.abs(h.pixels(back, c, pts_aquacal) - uv).max() < tol.IO_ROUND_TRIP_PX
        assert np.abs(aquacal_project(doc, name, pts_aquacal) - uv).max() < tol.PEER_SAME_MODEL_PX


def test_aquacal_reads_a_tilted_normal_and_the_legacy_key(tmp_path, rig):
    """AquaCal's loader takes any normal and 'interface_distance' for water_z: a file in the rig's own
    (tilted-surface) frame, each camera's water_z where its vertical meets the surface."""
    m, D = io._common.port_in_reference(rig, 0)
    cams = {}
    for c in range(3):
        C = -rig.rotations[c].T @ rig.translations[c]
        cams[f"cam{c}"] = dict(
            name=f"cam{c}",
            intrinsics=dict(
                K=np.asarray(rig.cameras[c].K).tolist(),
                dist_coeffs=np.asarray(rig.cameras[c].dist).tolist(),
                image_size=list(rig.image_size),
            ),
            extrinsics=dict(R=rig.rotations[c].tolist(), t=rig.translations[c].tolist()),
            interface_distance=float((D - m[0] * C[0] - m[1] * C[1]) / m[2]),
        )
    doc = dict(version="1.0", cameras=cams, interface=dict(normal=(-m).tolist(), n_air=1.0, n_water=1.333))
    path = tmp_path / "tilted.json"
    path.write_text(json.dumps(doc))
    back = io.read_aquacal(path)
    for k in cams.values():
        k["water_z"] = k.pop("interface_distance")
    pts = _pts(rig)[:40]
    for c in range(3):
        uv = h.pixels(rig, c, pts)
        assert np.abs(h.pixels(back, c, pts) - uv).max() < tol.IO_ROUND_TRIP_PX
        assert np.abs(aquacal_project(doc, f"cam{c}", pts) - uv).max() < tol.PEER_SAME_MODEL_PX


def test_aquacal_writer_refuses(tmp_path, rig):
    with pytest.raises(ValueError, match="needs the ChArUco board"):
        io.aquacal.aquacal_document(rig, board=None)
    slab = h.rig_behind_plane(
        [0, 0, 1],
        1.0,
        1.333,
        ((0.01, 1.49),),
        [rig.cameras[0].K],
        [[]],
        [[0, 0, 0]],
        [[0, 0, 0]],
        rig.image_size,
    )
    with pytest.raises(
        ValueError, match=r"slabs .* AquaCal models one air-water surface: they would be lost"
    ):
        io.aquacal.aquacal_document(slab, board=BOARD)
    up = h.rig_behind_plane(
        [0, 0, -1], 1.0, 1.333, (), [rig.cameras[0].K], [[]], [[0, 0, 0]], [[np.pi, 0, 0]], rig.image_size
    )
    doc = io.aquacal.aquacal_document(
        up, board=BOARD
    )  # the reference frame's z up: AquaCal's world turned over
    assert np.allclose(doc["cameras"]["cam0"]["extrinsics"]["R"], np.eye(3), atol=1e-15)
    with pytest.raises(ValueError, match="names must be 1 distinct camera names"):
        io.aquacal.aquacal_document(up, board=BOARD, names=["a", "b"])
    other = h.rig_behind_plane(
        [0.2, 0, 1], 1.0, 1.333, (), [rig.cameras[0].K], [[]], [[0, 0, 0]], [[0, 0, 0]], rig.image_size
    )
    mixed = Rig(
        [rig.cameras[0], other.cameras[0]],
        [rig.rotations[0], other.rotations[0]],
        [rig.translations[0], [0.1, 0, 0]],
        rig.image_size,
    )
    with pytest.raises(ValueError, match="camera 1's port .* AquaCal has one water normal"):
        io.aquacal.aquacal_document(mixed, board=BOARD)


def test_aquacal_bad_input_names_key(tmp_path, rig):
    path = tmp_path / "calibration.json"
    io.write_aquacal(rig, path, board=BOARD)
    good = json.loads(path.read_text())

    def case(mutate, match):
        doc = json.loads(json.dumps(good))
        mutate(doc)
        path.write_text(json.dumps(doc))
        with pytest.raises(ValueError, match=match):
            io.read_aquacal(path)

    case(lambda d: d.update(version="2.0"), r"key 'version': expected '1.0'")
    case(lambda d: d.pop("interface"), r"top level: missing key 'interface'")
    case(lambda d: d["cameras"]["cam1"].pop("water_z"), r"cameras.cam1: missing key 'water_z'")
    case(
        lambda d: d["cameras"]["cam0"]["intrinsics"].update(is_fisheye=True),
        r"cameras.cam0.intrinsics.is_fisheye",
    )
    case(
        lambda d: d["cameras"]["cam2"]["extrinsics"].update(R=[[1, 0], [0, 1]]),
        r"cameras.cam2.extrinsics.R: expected finite numbers of shape \(3, 3\)",
    )
    case(
        lambda d: d["cameras"]["cam0"]["intrinsics"]["K"][0].__setitem__(0, None),
        r"cameras.cam0.intrinsics.K: expected finite numbers",
    )
    case(
        lambda d: d["cameras"]["cam0"].update(water_z=-5.0),
        r"cameras.cam0.water_z: expected the water surface beyond the camera",
    )
    path.write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        io.read_aquacal(path)


def test_aquacal_scene_of_data_synth_reads_as_one_surface(tmp_path):
    """The rig of data_synth's AquaCal scenario, written and read back: the same ports."""
    from flatport.data_synth import multicam

    cams, poses, normal, d = multicam.water_surface_rig(3)
    rig = Rig(
        list(cams.values()),
        [poses[k][0] for k in cams],
        [poses[k][1] for k in cams],
        multicam.AQUACAL_IMAGE_SIZE,
    )
    path = tmp_path / "c.json"
    io.write_aquacal(rig, path, board=BOARD)
    doc = json.loads(path.read_text())
    assert np.allclose(doc["interface"]["normal"], -normal) and np.allclose(
        [c["water_z"] for c in doc["cameras"].values()], d
    )
    back = io.read_aquacal(path)
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        assert np.allclose(a.port.normal, b.port.normal, atol=1e-15) and np.isclose(
            float(a.port.distance), float(b.port.distance), rtol=1e-14
        )
    assert isinstance(back.cameras[0], flatport.RefractiveCamera)
