"""flatport.io.colmap and flatport.io.calibmar: refractive COLMAP text models and calibmar's YAML, against
COLMAP's own FLATPORT equations (models_refrac.h: CamFromImg's two ray-plane intersections and refractions,
and IterativeProjection's Gauss-Newton on the pixel)."""

import numpy as np
import pytest

import flatport
from flatport import io
from flatport.calib import Rig
from tests import io_helpers as h
from tests import tolerances as tol


def _colmap_ray(params, refrac, uv):
    """COLMAP's CamFromImg of an OPENCV camera with FLATPORT, for pixels uv (N, 2) (COLMAP's, centre of the
    upper-left pixel at 0.5): (origins, directions) (N, 3) of the rays in the water."""
    fx, fy, cx, cy, *d = params
    xd, yd = (uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy
    x, y, e = xd.copy(), yd.copy(), 1e-7
    for _ in range(12):  # undistort: Newton with a central-difference Jacobian (converged well before 12)
        gx, gy = h.opencv_distort(x, y, d)
        ax, ay = h.opencv_distort(x + e, y, d), h.opencv_distort(x - e, y, d)
        bx, by = h.opencv_distort(x, y + e, d), h.opencv_distort(x, y - e, d)
        J = np.stack(
            [np.stack([ax[0] - ay[0], bx[0] - by[0]], -1), np.stack([ax[1] - ay[1], bx[1] - by[1]], -1)], 1
        )
        step = np.linalg.solve(J / (2 * e), np.stack([gx - xd, gy - yd], -1)[..., None])[..., 0]
        x, y = x - step[:, 0], y - step[:, 1]
    v = np.stack([x, y, np.ones_like(x)], -1)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    N, dist, thick, na, ng, nw = np.asarray(refrac[:3]), *refrac[3:]
    o = (dist / (v @ N))[:, None] * v  # the camera centre at the origin
    v = h.vector_snell(v, N, na, ng)
    o = o + ((dist + thick - o @ N) / (v @ N))[:, None] * v
    return o, h.vector_snell(v, N, ng, nw)


def colmap_project(params, refrac, X, start):
    """COLMAP pixels (N, 2) of camera-frame points X (N, 3): Gauss-Newton on each pixel until its ray passes
    through its point (COLMAP's IterativeProjection), from the pixels `start`."""
    uv = np.asarray(start, np.float64).copy()

    def residual(p):
        o, v = _colmap_ray(params, refrac, p)
        w = X - o
        return w - np.sum(w * v, axis=1, keepdims=True) * v

    for _ in range(30):
        r = residual(uv)
        J = np.stack(
            [(residual(uv + e) - residual(uv - e)) / 2e-4 for e in ([1e-4, 0.0], [0.0, 1e-4])], axis=2
        )
        JT = np.swapaxes(J, 1, 2)
        step = np.linalg.solve(JT @ J, (JT @ r[..., None]))[..., 0]
        uv = uv - step
        if np.abs(step).max() < 1e-13:
            break
    return uv


def _camera_lines(folder):
    """(model, params, FLATPORT params) per line of cameras.txt."""
    out = []
    for ln in (folder / "cameras.txt").read_text().splitlines():
        if ln and not ln.startswith("#"):
            p = ln.split()
            i = p.index("FLATPORT")
            out.append((p[1], [float(v) for v in p[4:i]], [float(v) for v in p[i + 1 :]]))
    return out


def _with_dist(rig, dist):
    cams = [flatport.RefractiveCamera(c.K, dist, c.port) for c in rig.cameras]
    return Rig(cams, rig.rotations, rig.translations, rig.image_size)


@pytest.fixture(scope="module")
def tank():
    return _with_dist(h.tank_rig(distorted=False, centred=False), [-0.12, 0.07, 3e-4, -2e-4])


def test_colmap_round_trip_and_colmap_equations(tmp_path, tank):
    rig = tank
    io.write_colmap(rig, tmp_path, names=["left", "mid", "right"])
    assert (tmp_path / "images.txt").read_text().splitlines()[3].endswith(" 1 left")
    back = io.read_colmap(tmp_path)
    pts = h.scene_points(rig, n=60)
    lines = _camera_lines(tmp_path)
    for c in range(rig.n_cameras):
        uv = h.pixels(rig, c, pts)
        assert np.abs(h.pixels(back, c, pts) - uv).max() < tol.IO_ROUND_TRIP_PX
        model, params, refrac = lines[c]
        assert model == "OPENCV" and len(params) == 8 and len(refrac) == 8
        got = (
            colmap_project(params, refrac, rig.points_in_camera(pts, c), uv + 0.5 + 0.7) - 0.5
        )  # -> OpenCV's
        assert np.abs(got - uv).max() < tol.PEER_SAME_MODEL_PX
    assert np.allclose(back.rotations, rig.rotations, rtol=0, atol=1e-15)
    assert np.allclose(back.translations, rig.translations, rtol=0, atol=1e-15)


def test_colmap_models_and_refusals(tmp_path, tank):
    full = _with_dist(tank, [-0.12, 0.07, 3e-4, -2e-4, 0.01, 0.001, 0.0, 0.0])
    io.write_colmap(full, tmp_path / "full")
    assert {m for m, _, _ in _camera_lines(tmp_path / "full")} == {"FULL_OPENCV"}
    pin = _with_dist(tank, [])
    io.write_colmap(pin, tmp_path / "pin")
    assert {m for m, _, _ in _camera_lines(tmp_path / "pin")} == {"PINHOLE"}
    pts = h.scene_points(tank, n=40)
    for rig, sub in ((full, "full"), (pin, "pin")):
        back = io.read_colmap(tmp_path / sub)
        assert (
            max(np.abs(h.pixels(back, c, pts) - h.pixels(rig, c, pts)).max() for c in range(3))
            < tol.IO_ROUND_TRIP_PX
        )
    K = np.array(tank.cameras[0].K)
    K[0, 1] = 0.5
    skew = Rig(
        [flatport.RefractiveCamera(K, [], tank.cameras[0].port)],
        tank.rotations[:1],
        tank.translations[:1],
        tank.image_size,
    )
    with pytest.raises(ValueError, match="skew .* it would be lost"):
        io.colmap.colmap_files(skew, tmp_path / "x")
    K2 = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    two = h.rig_behind_plane(
        [0, 0, 1], 0.05, 1.333, ((0.01, 1.49), (0.02, 1.6)), [K2], [[]], [[0, 0, 0]], [[0, 0, 0]], (640, 480)
    )
    with pytest.raises(ValueError, match=r"2 slabs; FLATPORT models one glass layer: slabs 2..2"):
        io.colmap.colmap_files(two, tmp_path / "x")
    with pytest.raises(ValueError, match="no image_size"):
        io.colmap.colmap_files(Rig(tank.cameras, tank.rotations, tank.translations), tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_colmap_bad_input_names_file_and_line(tmp_path, tank):
    with pytest.raises(ValueError, match="no cameras.txt"):
        io.read_colmap(tmp_path)
    io.write_colmap(tank, tmp_path)
    cams = tmp_path / "cameras.txt"
    good = cams.read_text()
    line = good.splitlines()[2]
    cases = [
        (
            good.replace("OPENCV", "FISHEYE_X", 1),
            r"cameras.txt, line 3: expected a camera model of SIMPLE_PINHOLE",
        ),
        (
            good.replace("FLATPORT", "DOMEPORT", 1),
            r"line 3: expected the refractive model FLATPORT .*, got 'DOMEPORT'",
        ),
        (
            good.replace(line, line.rsplit(" ", 1)[0]),
            r"line 3: expected 8 FLATPORT parameters .*, got '7 values'",
        ),
        (
            good.replace(line, line.split(" FLATPORT")[0]),
            "line 3: expected the refractive model FLATPORT and its 8",
        ),
    ]
    parts = line.split()
    parts[-8:-5] = ["0", "0", "0"]
    cases.append((good.replace(line, " ".join(parts)), "expected a non-zero interface normal"))
    parts = line.split()
    parts[-3] = "nan"
    cases.append((good.replace(line, " ".join(parts)), "line 3: expected an index na > 0"))
    for text, match in cases:
        cams.write_text(text)
        with pytest.raises(ValueError, match=match):
            io.read_colmap(tmp_path)
    cams.write_text(good)
    imgs = tmp_path / "images.txt"
    imgs.write_text(imgs.read_text().replace(" 2 cam2", " 9 cam2"))
    with pytest.raises(
        ValueError, match=r"images.txt, line 6: expected a CAMERA_ID of cameras.txt \(\[1, 2, 3\]\), got 9"
    ):
        io.read_colmap(tmp_path)
    imgs.unlink()
    with pytest.raises(ValueError, match="no images.txt, and cameras.txt holds 3 cameras"):
        io.read_colmap(tmp_path)


CALIBMAR_YAML = """model: SIMPLE_PINHOLE
# f, cx, cy
parameters: [864.91, 640, 512]
non_svp_model: FLATPORT
# Nx, Ny, Nz, int_dist, int_thick, na, ng, nw (Distance and thickness in m)
non_svp_parameters: [0.099015, 0.099015, 0.990148, 0.02, 0.014, 1.003, 1.473, 1.333]
width: 1280
height: 1024
# overall_rms: 0.123
# target: chessboard, 7, 6, 1
"""


def test_calibmar_reads_its_own_layout_and_round_trips(tmp_path):
    """A file laid out as calibmar's GenerateCalibrationYaml writes it (the values of its flat-port test)."""
    path = tmp_path / "calibration.yaml"
    path.write_text(CALIBMAR_YAML)
    rig = io.read_calibmar(path)
    cam = rig.cameras[0]
    assert rig.image_size == (1280, 1024) and np.allclose(
        cam.K, [[864.91, 0, 639.5], [0, 864.91, 511.5], [0, 0, 1]]
    )
    assert np.isclose(float(cam.port.ratio), 1.333 / 1.003) and np.allclose(
        cam.port.layers, [(0.014, 1.473 / 1.003)]
    )
    pts = np.c_[np.linspace(-2, 3, 9), np.linspace(2, -1, 9), np.linspace(9, 20, 9)]
    refrac = [0.099015, 0.099015, 0.990148, 0.02, 0.014, 1.003, 1.473, 1.333]
    norm = np.linalg.norm(refrac[:3])
    refrac = [*(np.array(refrac[:3]) / norm), refrac[3] / norm, *refrac[4:]]  # flatport reads N/|N|, d/|N|
    uv = np.asarray(cam.project(pts))
    got = colmap_project([864.91, 864.91, 640.0, 512.0], refrac, pts, uv + 1.0) - 0.5
    assert np.abs(got - uv).max() < tol.PEER_SAME_MODEL_PX
    out = tmp_path / "out.yaml"
    io.write_calibmar(rig, out)
    assert out.read_text().startswith(
        "model: PINHOLE\n# fx, fy, cx, cy\nparameters: [864.91, 864.91, 640.0, 512.0]\n"
    )
    assert np.abs(np.asarray(io.read_calibmar(out).cameras[0].project(pts)) - uv).max() < tol.IO_ROUND_TRIP_PX


def test_calibmar_bad_input_and_refusals(tmp_path, tank):
    path = tmp_path / "c.yaml"
    for text, match in (
        (CALIBMAR_YAML.replace("width: 1280\n", ""), "key 'width': expected the key width"),
        (
            CALIBMAR_YAML.replace("[864.91, 640, 512]", "[864.91, 640]"),
            r"line 1 \(model\): expected 3 parameters of SIMPLE_PINHOLE",
        ),
        (
            CALIBMAR_YAML.replace("non_svp_model: FLATPORT", "non_svp_model: DOMEPORT"),
            r"line 4 \(non_svp_model\): expected FLATPORT",
        ),
        (
            CALIBMAR_YAML.replace("[864.91, 640, 512]", "864.91, 640, 512"),
            r"line 3 \(parameters\): expected a list",
        ),
        (CALIBMAR_YAML.replace("height: 1024", "height: tall"), r"line 8 \(height\): expected an integer"),
        (CALIBMAR_YAML.replace("0.02, 0.014", "-0.02, 0.014"), "expected a valid flat port"),
    ):
        path.write_text(text)
        with pytest.raises(ValueError, match=match):
            io.read_calibmar(path)
    with pytest.raises(ValueError, match="holds one camera; the rig has 3"):
        io.calibmar.calibmar_text(tank)
