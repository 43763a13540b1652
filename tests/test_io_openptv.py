"""flatport.io.openptv: OpenPTV project folders and target files, against OpenPTV's own equations."""

import numpy as np
import pytest

from flatport import io
from flatport.calib import Rig
from tests import io_helpers as h
from tests import tolerances as tol


def _numbers(path):
    return [float(v) for v in path.read_text().split()]


def openptv_project(folder, c, X_mm):
    """Pixels (N, 2) of world points X_mm (N, 3) [mm] in camera c (1-based file names) of an OpenPTV folder,
    from OpenPTV's equations (imgcoord.c flat_image_coord + img_coord, multimed.c, trafo.c)."""
    tok = (folder / "parameters" / "ptv.par").read_text().split()
    n = int(tok[0])
    rest = tok[1 + 2 * n :]
    imx, imy, pix_x, pix_y = int(rest[3]), int(rest[4]), float(rest[5]), float(rest[6])
    n1, n2, n3, d = (float(v) for v in rest[8:12])
    o = _numbers(folder / "cal" / f"cam{c}.tif.ori")
    x0, (om, ph, ka), (xh, yh, cc), G = np.array(o[0:3]), o[3:6], o[15:18], np.array(o[18:21])
    k1, k2, k3, p1, p2, scx, she = _numbers(folder / "cal" / f"cam{c}.tif.addpar")
    co, so, cp, sp, ck, sk = np.cos(om), np.sin(om), np.cos(ph), np.sin(ph), np.cos(ka), np.sin(ka)
    dm = np.array(
        [
            [cp * ck, -cp * sk, sp],
            [co * sk + so * sp * ck, co * ck - so * sp * sk, -so * cp],
            [so * sk - co * sp * ck, so * ck + co * sp * sk, co * cp],
        ]
    )
    g = G / np.linalg.norm(G)
    X = np.asarray(X_mm, np.float64)
    z0 = g @ x0 - np.linalg.norm(G)  # camera above the glass's water side
    Z = X @ g - np.linalg.norm(G)  # < 0: in the water
    foot_c, foot_p = x0 - g * z0, X - Z[:, None] * g[None, :]
    v = foot_p - foot_c[None, :]
    r = np.linalg.norm(v, axis=1)
    depths = np.stack([np.full_like(Z, z0 - d), np.full_like(Z, d), -Z], axis=1)
    tan1 = h.snell_planar_offset(depths, [n1, n2, n3], r)
    safe = np.where(r > 0, r, 1.0)
    P = foot_c[None, :] + Z[:, None] * g[None, :] + (v / safe[:, None]) * ((z0 - Z) * tan1)[:, None]
    P = np.where((r > 0)[:, None], P, X)
    q = (P - x0[None, :]) @ dm  # dm^T (P - x0), row-wise
    x, y = -cc * q[:, 0] / q[:, 2] + xh, -cc * q[:, 1] / q[:, 2] + yh
    r2 = x * x + y * y
    rad = k1 * r2 + k2 * r2**2 + k3 * r2**3
    x, y = (
        x + x * rad + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y,
        y + y * rad + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y,
    )
    x1, y1 = scx * x - np.sin(she) * y, np.cos(she) * y
    return np.stack([x1 / pix_x + imx / 2, imy / 2 - y1 / pix_y], axis=1)


@pytest.fixture(scope="module")
def centred_rig():
    return h.tank_rig(distorted=True, centred=True)


def _write(rig, folder, **kw):
    io.write_openptv(rig, folder, **kw)
    return folder


def test_openptv_round_trip_same_pixels_and_peer_equations(tmp_path, centred_rig):
    rig = centred_rig
    folder = _write(rig, tmp_path / "ptv")
    assert sorted(p.name for p in (folder / "cal").iterdir()) == [
        "cam1.tif.addpar",
        "cam1.tif.ori",
        "cam2.tif.addpar",
        "cam2.tif.ori",
        "cam3.tif.addpar",
        "cam3.tif.ori",
    ]
    back = io.read_openptv(folder)
    pts = h.scene_points(rig)
    assert len(pts) > 100 and back.image_size == rig.image_size
    for c in range(rig.n_cameras):
        uv = h.pixels(rig, c, pts)
        assert np.abs(h.pixels(back, c, pts) - uv).max() < tol.IO_ROUND_TRIP_PX
        assert np.abs(openptv_project(folder, c + 1, pts * 1000.0) - uv).max() < tol.PEER_SAME_MODEL_PX
        assert np.allclose(back.cameras[c].port.layers, rig.cameras[c].port.layers, rtol=1e-12)


def test_openptv_off_centre_principal_point_is_exact_without_distortion(tmp_path):
    rig = h.tank_rig(distorted=False, centred=False)
    folder = _write(rig, tmp_path / "ptv", pixel_size_mm=0.0055)
    pts = h.scene_points(rig)
    for c in range(rig.n_cameras):
        assert (
            np.abs(openptv_project(folder, c + 1, pts * 1000.0) - h.pixels(rig, c, pts)).max()
            < tol.PEER_SAME_MODEL_PX
        )


def test_openptv_off_centre_distortion_fitted_with_stated_error(tmp_path):
    rig = h.tank_rig(distorted=True, centred=False)
    with pytest.raises(ValueError, match=r"cannot be converted exactly; the best fit is off by up to"):
        io.openptv.openptv_files(rig, tmp_path / "x", max_error_px=1e-9)
    notes = []
    folder = _write(rig, tmp_path / "ptv", max_error_px=1.0, notes=notes)
    stated = [float(n.split("up to ")[1].split(" px")[0]) for n in notes]
    assert len(stated) == 3
    pts = h.scene_points(rig)
    for c in range(rig.n_cameras):
        err = np.abs(openptv_project(folder, c + 1, pts * 1000.0) - h.pixels(rig, c, pts)).max()
        assert err <= stated[c] * tol.IO_STATED_ERROR_MARGIN


def test_openptv_hand_written_project(tmp_path):
    """A project typed the way OpenPTV writes one: distortion about the sensor centre, principal point off it,
    scale and shear; read with a stated (fitted) error, and without distortion exactly."""
    (tmp_path / "parameters").mkdir()
    (tmp_path / "cal").mkdir()
    (tmp_path / "parameters" / "ptv.par").write_text(
        "2\nimg/cam1.\ncal/cam1.tif\nimg/cam2.\ncal/cam2.tif\n1\n0\n1\n1280\n1024\n0.012\n0.012\n0\n1\n1.46\n1.33\n5\n"
    )
    for c, (x0, ang) in enumerate(
        (([-150.0, 20.0, 600.0], [0.05, -0.3, 0.02]), ([140.0, -10.0, 610.0], [-0.02, 0.28, -0.01])), 1
    ):
        (tmp_path / "cal" / f"cam{c}.tif.ori").write_text(
            f"{x0[0]} {x0[1]} {x0[2]}\n    {ang[0]} {ang[1]} {ang[2]}\n\n    1 0 0\n    0 1 0\n    0 0 1\n\n"
            f"    0.11 -0.08\n    16.0\n\n    0.0 0.0 60.0\n"
        )
        (tmp_path / "cal" / f"cam{c}.tif.addpar").write_text("0 0 0 0 0 1.002 0.0015")
    rig = io.read_openptv(tmp_path)
    pts = np.c_[np.linspace(-30, 30, 25), np.linspace(20, -20, 25), np.linspace(-40, 10, 25)]
    for c in range(2):
        uv = openptv_project(tmp_path, c + 1, pts)
        assert np.abs(h.pixels(rig, c, pts / 1000.0) - uv).max() < tol.PEER_SAME_MODEL_PX
    # with distortion about the sensor centre (0.136 mm from the principal point): fitted, error stated
    for c in (1, 2):
        (tmp_path / "cal" / f"cam{c}.tif.addpar").write_text("-2e-4 1e-6 0 1e-5 -2e-5 1.002 0.0015")
    with pytest.raises(ValueError, match=r"cam1.tif.ori: its distortion about the sensor centre"):
        io.read_openptv(tmp_path, max_error_px=1e-9)
    notes = []
    rig = io.read_openptv(tmp_path, max_error_px=1.0, notes=notes)
    stated = [float(n.split("up to ")[1].split(" px")[0]) for n in notes]
    for c in range(2):
        err = np.abs(h.pixels(rig, c, pts / 1000.0) - openptv_project(tmp_path, c + 1, pts)).max()
        assert err <= stated[c] * tol.IO_STATED_ERROR_MARGIN


def test_openptv_bad_input_names_file_and_line(tmp_path, centred_rig):
    with pytest.raises(ValueError, match="no parameters/ptv.par"):
        io.read_openptv(tmp_path)
    with pytest.raises(ValueError, match="not a folder"):
        io.read_openptv(tmp_path / "missing")
    folder = _write(centred_rig, tmp_path / "ptv")
    ori = folder / "cal" / "cam2.tif.ori"
    good = ori.read_text()
    ori.write_text(good.replace("\n\n", "\nbanana\n", 1))
    with pytest.raises(
        ValueError,
        match=r"cam2.tif.ori, line 3: expected rotation matrix entry 1,1 \(a number\), got 'banana'",
    ):
        io.read_openptv(folder)
    ori.write_text(" ".join(good.split()[:10]))
    with pytest.raises(
        ValueError,
        match=r"cam2.tif.ori, line 1: expected rotation matrix entry 2,2 \(the file ends before it\)",
    ):
        io.read_openptv(folder)
    ori.write_text(good.replace(good.split()[-3], "nan", 1))
    with pytest.raises(ValueError, match="a finite number"):
        io.read_openptv(folder)
    nums = good.split()
    nums[-3:] = ["0", "0", "0"]
    ori.write_text(" ".join(nums))
    with pytest.raises(ValueError, match="expected a non-zero glass vector"):
        io.read_openptv(folder)
    nums[-3:] = ["0", "0", "-2000"]  # the glass beyond the camera: the camera in the water
    ori.write_text(" ".join(nums))
    with pytest.raises(ValueError, match="expected the camera on the air side of the glass"):
        io.read_openptv(folder)
    ori.unlink()
    with pytest.raises(ValueError, match=r"num_cams is 3 but .* holds 2 \.ori file"):
        io.read_openptv(folder)
    par = folder / "parameters" / "ptv.par"
    par.write_text(par.read_text().replace("1280", "-5"))
    with pytest.raises(ValueError, match=r"ptv.par, imx: expected imx > 0, got -5"):
        io.read_openptv(folder)


def test_openptv_writer_refuses_what_it_cannot_hold(tmp_path, centred_rig):
    rig = centred_rig
    two = h.rig_behind_plane(
        [0, 0, 1],
        -0.25,
        1.333,
        ((0.01, 1.49), (0.02, 1.6)),
        [rig.cameras[0].K],
        [[]],
        [[0, 0, -0.8]],
        [[0, 0, 0]],
        (640, 480),
    )
    with pytest.raises(ValueError, match="has 2 slabs; OpenPTV's ptv.par holds one glass layer"):
        io.openptv.openptv_files(two, tmp_path)
    mixed = Rig([rig.cameras[0], two.cameras[0]], rig.rotations[:2], rig.translations[:2], rig.image_size)
    with pytest.raises(ValueError, match="camera 1's port"):
        io.openptv.openptv_files(mixed, tmp_path)
    camera_side = h.rig_behind_plane(
        [0, 0, 1], 0.3, 1.333, ((0.01, 1.49),), [rig.cameras[0].K], [[]], [[0, 0, 0]], [[0, 0, 0]], (640, 480)
    )
    with pytest.raises(ValueError, match="origin is 310 mm on the camera side of its glass"):
        io.openptv.openptv_files(camera_side, tmp_path)
    with pytest.raises(ValueError, match="no image_size"):
        io.openptv.openptv_files(Rig(rig.cameras, rig.rotations, rig.translations), tmp_path)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="pixel_size_mm must be > 0"):
            io.openptv.openptv_files(rig, tmp_path, pixel_size_mm=bad)
    assert not any(tmp_path.iterdir())  # nothing written by a refusal


def test_openptv_target_round_trip_and_bad_lines(tmp_path):
    pts = np.array([[0.0, 0.0, 0.0], [0.04, 0.0, -0.01], [0.04, 0.025, 0.0125]])
    path = tmp_path / "calblock.txt"
    io.write_openptv_target(path, pts, ids=[3, 7, 11])
    assert path.read_text().splitlines()[1] == "7 40.0 0.0 -10.0"
    ids, back = io.read_openptv_target(path)
    assert ids.tolist() == [3, 7, 11] and np.array_equal(back, pts)
    path.write_text("1 0 0 0\n2 5.0 x 1\n")
    with pytest.raises(
        ValueError, match=r"calblock.txt, line 2: expected Y \[mm\] of point 2 \(a number\), got 'x'"
    ):
        io.read_openptv_target(path)
    path.write_text("1 0 0 0\n1 5 5 5\n")
    with pytest.raises(ValueError, match="unique point ids"):
        io.read_openptv_target(path)
    path.write_text("")
    with pytest.raises(ValueError, match="an empty file"):
        io.read_openptv_target(path)
    for bad in (np.zeros((3, 2)), np.full((2, 3), np.nan)):
        with pytest.raises(ValueError, match=r"points must be finite \(N, 3\)"):
            io.openptv.openptv_target_text(bad)
