"""Real-capture inputs without a calibration: image formats, boards (chessboard, ChArUco with a hand over it,
asymmetric circles), the capture effects of the renderer, intrinsics files, a 3D target's files and the CLI's
refusals. The end-to-end runs are in test_cli_capture.py.

Tolerances (in tests/tolerances.py):
| name             | value | what                                                                        |
|------------------|-------|-----------------------------------------------------------------------------|
| CIRCLES_PX       | 0.1   | asymmetric circle grid centroids vs the projected centres (render, blur 0.7) |
| CAPTURE_GRAIN    | 0.15  | relative error of the measured shot-noise variance (1e5 samples: ~1 %)       |
| CHARUCO_CAPTURE_PX | 0.2 | median ChArUco corner error on a water-tinted, grainy 648x486 render with a   |
|                  |       | hand over half the board (0.12 px measured, unoccluded and occluded alike)   |
"""

import dataclasses
import json
import types

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport import opencv_adapter as oa
from flatport.cli import _inputs
from flatport.cli.main import main
from flatport.data_synth import (
    BoardSpec,
    CaptureEffects,
    Hand,
    apply_capture_effects,
    hand_over_board,
    render_board_image,
)
from tests.tolerances import CAPTURE_GRAIN, CHARUCO_CAPTURE_PX, CIRCLES_PX, DETECT_RMS_PX

K = np.array([[760.0, 0.0, 323.5], [0.0, 760.0, 242.5], [0.0, 0.0, 1.0]])
SIZE = (648, 486)


def _camera(ratio=1.333):
    return flatport.RefractiveCamera(K, np.zeros(5), flatport.FlatPort([0.02, -0.01, 1.0], 0.02, ratio))


def _pose(spec, rvec, distance):
    R = np.asarray(flatport.rotation_from_rvec(np.asarray(rvec, float)))
    t = np.array([0.0, 0.0, distance]) - R @ spec.object_points().mean(axis=0)
    return np.asarray(rvec, float), t, R


def _truth_pixels(cam, spec, R, t):
    return np.asarray(cam.project(spec.object_points() @ R.T + t))


def test_read_image_every_format(tmp_path):
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (30, 40)).astype(np.uint8)
    rgb = np.stack([grey, grey // 2, 255 - grey], axis=-1).astype(np.uint8)
    for name in ("g.png", "g.bmp", "g.tif", "g.pgm"):
        oa.write_image(tmp_path / name, grey)
        np.testing.assert_array_equal(oa.read_image_gray(tmp_path / name), grey)
    oa.write_image(tmp_path / "c.png", rgb)
    y = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert (
        np.max(np.abs(oa.read_image_gray(tmp_path / "c.png").astype(float) - y)) <= 1.0
    )  # cvtColor's weights
    # 16-bit: a 12-bit range is stretched onto 0..255 (linear)
    deep = (grey.astype(np.uint16) * 16).astype(np.uint16)
    for name in ("d.png", "d.tif"):
        oa.write_image(tmp_path / name, deep)
        got = oa.read_image_gray(tmp_path / name).astype(float)
        want = (deep - deep.min()) * 255.0 / (deep.max() - deep.min())
        assert np.max(np.abs(got - want)) <= 0.5
    oa.write_image(tmp_path / "q.jpg", grey, jpeg_quality=90)
    assert np.mean(np.abs(oa.read_image_gray(tmp_path / "q.jpg").astype(float) - grey)) < 12
    (tmp_path / "notes.txt").write_text("not an image")
    assert oa.can_read_image(tmp_path / "g.bmp") and not oa.can_read_image(tmp_path / "notes.txt")
    with pytest.raises(ValueError, match="could not read"):
        oa.read_image_gray(tmp_path / "notes.txt")
    with pytest.raises(ValueError, match="`image`"):
        oa.write_image(tmp_path / "x.png", np.zeros((4, 4), np.float64))


def test_intrinsics_files(tmp_path):
    dist = np.array([-0.18, 0.12, 1e-3, -2e-3, 0.01])
    for name in ("a.yaml", "a.xml"):
        oa.write_yaml(tmp_path / name, dict(camera_matrix=K, distortion_coefficients=dist.reshape(-1, 1),
                                            image_width=648, image_height=486))  # fmt: skip
        got = _inputs.read_intrinsics(tmp_path / name)
        np.testing.assert_array_equal(got["K"], K)
        np.testing.assert_array_equal(got["dist"], dist)
        assert got["image_size"] == (648, 486)
    (tmp_path / "s.json").write_text(
        json.dumps(dict(K1=K.tolist(), dist1=[], K2=K.tolist(), dist2=dist.tolist()))
    )
    st = _inputs.read_intrinsics(tmp_path / "s.json", stereo=True)
    assert st["dist1"].size == 0 and np.array_equal(st["dist2"], dist)
    oa.write_yaml(tmp_path / "s.yaml", dict(M1=K, D1=dist, M2=K, D2=dist))  # OpenCV's stereo sample names
    assert np.array_equal(_inputs.read_intrinsics(tmp_path / "s.yaml", stereo=True)["K2"], K)
    (tmp_path / "bad.yaml").write_text("%YAML:1.0\ncamera_matrix: [1, 2\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        _inputs.read_intrinsics(tmp_path / "bad.yaml")
    oa.write_yaml(tmp_path / "nok.yaml", dict(dist=dist))
    with pytest.raises(ValueError, match="no camera matrix"):
        _inputs.read_intrinsics(tmp_path / "nok.yaml")


def test_board_options():
    def ns(board, square=0.03, marker=None, dictionary=None):
        return types.SimpleNamespace(board=board, square=square, marker=marker, dictionary=dictionary)

    assert _inputs.board_from_args(ns("9x6")).kind == "checkerboard"
    c = _inputs.board_from_args(ns("charuco:5x7", 0.04, 0.03))
    assert (c.kind, c.dictionary, c.pattern_size) == ("charuco", "DICT_4X4_50", (4, 6))
    a = _inputs.board_from_args(ns("acircles:4x11", 0.02))
    assert a.kind == "acircles" and a.object_points().shape == (44, 3)
    for bad, match in (
        (ns("hexagons:4x4"), "unknown kind"),
        (ns("9by6"), "COLSxROWS"),
        (ns("9x6", None), "--square"),
        (ns("charuco:5x7", 0.04), "--marker"),
        (ns("charuco:5x7", 0.04, 0.03, "DICT_9X9_1"), "dictionary"),
        (ns("9x6", 0.03, 0.02), "do not apply"),
    ):
        with pytest.raises(ValueError, match=match):
            _inputs.board_from_args(bad)


def test_acircles_render_and_detect():
    spec = BoardSpec("acircles", 4, 11, 0.02)
    np.testing.assert_allclose(spec.object_points()[4], [0.02, 0.02, 0.0])  # row 1 starts half a step in
    cam = _camera()
    for rvec in ([0.3, 0.2, 0.0], [0.2, -0.3, 2.0]):
        rvec, t, R = _pose(spec, rvec, 0.9)
        img = render_board_image(
            cam, spec, rvec, t, image_size=SIZE, supersample=3, blur_px=0.7, noise_std=1.0
        )
        det = calib.detect_board(img, spec, "c")
        assert det.found and det.n_corners == 44
        err = np.linalg.norm(det.image_points - _truth_pixels(cam, spec, R, t), axis=1)
        assert np.max(err) < CIRCLES_PX
    blank = np.full(SIZE[::-1], 128, np.uint8)
    miss = calib.detect_board(blank, spec, "blank")
    assert not miss.found and "circle grid" in miss.reason


def test_hand_over_board_chessboard_refused_charuco_partial():
    """A hand over the board: the chessboard view is reported not found with the reason; the ChArUco view
    keeps the corners it sees, by id, at their true positions."""
    cam = _camera()
    eff = CaptureEffects(vignetting=0.3, colour=(0.55, 0.85, 1.0), haze=0.1, full_well=2000.0, read_noise=1.0)
    chess = BoardSpec("checkerboard", 9, 6, 0.025)
    rvec, t, R = _pose(chess, [0.3, -0.2, 0.1], 0.6)
    hand = dataclasses.replace(eff, hand=hand_over_board(cam, chess, rvec, t))
    for e, found in ((eff, True), (hand, False)):
        rgb = render_board_image(cam, chess, rvec, t, image_size=SIZE, supersample=2, blur_px=0.8, effects=e)
        assert rgb.shape == (*SIZE[::-1], 3)
        det = calib.detect_views([_grey(rgb)], chess, ["v"])[0]
        assert det.found == found
        if found:
            err = np.linalg.norm(det.image_points - _truth_pixels(cam, chess, R, t), axis=1)
            assert np.sqrt(np.mean(err**2)) < DETECT_RMS_PX
        else:
            assert "not found" in det.reason and "ChArUco" in det.reason
    charuco = BoardSpec("charuco", 7, 5, 0.03, 0.022, "DICT_4X4_50")
    rvec, t, R = _pose(charuco, [0.25, 0.3, 0.05], 0.6)
    e = dataclasses.replace(eff, hand=hand_over_board(cam, charuco, rvec, t, cover=0.3))
    rgb = render_board_image(cam, charuco, rvec, t, image_size=SIZE, supersample=2, blur_px=0.8, effects=e)
    det = calib.detect_views([_grey(rgb)], charuco, ["v"])[0]
    n_all = len(charuco.object_points())
    assert det.found and 6 <= det.n_corners < n_all and det.note.startswith("partial")
    truth = _truth_pixels(cam, charuco, R, t)[det.ids]
    assert np.median(np.linalg.norm(det.image_points - truth, axis=1)) < CHARUCO_CAPTURE_PX
    np.testing.assert_array_equal(det.object_points, charuco.object_points()[det.ids])


def _grey(rgb):
    return np.rint(rgb @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)


def test_capture_effects():
    flat = np.full((200, 300), 200.0)
    vig = apply_capture_effects(flat, CaptureEffects(vignetting=0.4))
    assert vig.dtype == np.uint8 and vig.shape == flat.shape
    assert abs(int(vig[100, 150]) - 200) <= 1 and abs(int(vig[0, 0]) - 120) <= 1  # corners lose 40 %
    col = apply_capture_effects(flat, CaptureEffects(colour=(0.5, 0.8, 1.0)))
    assert col.shape == (200, 300, 3) and tuple(col[5, 5]) == (100, 160, 200)
    # shot noise: variance 255 I / full_well grey levels^2
    big = np.full((400, 250), 100.0)
    noisy = apply_capture_effects(big, CaptureEffects(full_well=1000.0), seed=3).astype(float)
    want = 255.0 * 100.0 / 1000.0
    assert abs(noisy.var() / want - 1.0) < CAPTURE_GRAIN
    hand = Hand((150.0, 100.0), 60.0, angle_deg=0.0)
    cover = hand.coverage(300, 200)
    assert cover[100, 150] == 1.0 and cover[0, 0] == 0.0 and 0.05 < cover.mean() < 0.3
    occluded = apply_capture_effects(flat, CaptureEffects(hand=hand))
    assert abs(int(occluded[100, 150]) - round(np.mean(hand.colour))) <= 1
    with pytest.raises(ValueError, match="vignetting"):
        CaptureEffects(vignetting=1.5)
    with pytest.raises(ValueError, match="colour"):
        CaptureEffects(colour=(1.0, 1.0))


def test_target_files(tmp_path):
    """A known 3D target: points with ids; pixels per view as 'u v' rows (nan unseen) or 'id u v' rows."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.2, 0.2, (12, 3))
    ids = np.arange(100, 112)
    np.savetxt(tmp_path / "target.csv", np.c_[ids, pts], delimiter=",", header="id,x,y,z", comments="")
    uv = rng.uniform(0, 600, (12, 2))
    view0 = uv.copy()
    view0[3] = np.nan
    pix = tmp_path / "pix"
    pix.mkdir()
    np.savetxt(pix / "v0.txt", view0)
    np.savetxt(pix / "v1.txt", np.c_[ids[::-1], uv[::-1]])
    np.savetxt(pix / "v2.txt", np.c_[ids[:4], uv[:4]])
    objs, imgs, names, dets = _inputs.read_target(tmp_path / "target.csv", [pix])
    assert names == ["v0.txt", "v1.txt"] and not dets[2].found and "only 4" in dets[2].reason
    np.testing.assert_array_equal(objs[0], np.delete(pts, 3, axis=0))
    np.testing.assert_array_equal(imgs[1], uv[::-1])
    np.testing.assert_array_equal(objs[1], pts[::-1])
    np.savetxt(pix / "v3.txt", np.c_[[999.0], [1.0], [2.0]])
    with pytest.raises(ValueError, match="id 999"):
        _inputs.read_target(tmp_path / "target.csv", [pix / "v3.txt"])


def test_cli_refusals(tmp_path, capsys):
    """One line, non-zero exit, nothing written: the old 'no .png images' refusal now names what OpenCV reads."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "a.txt").write_text("x")
    intr = tmp_path / "intr.yaml"
    oa.write_yaml(intr, dict(camera_matrix=K, distortion_coefficients=np.zeros((1, 5))))
    out = tmp_path / "r.json"
    base = ["calibrate", "--out", str(out), "--intrinsics", str(intr), "--square", "0.025"]
    cases = (
        (["--images", str(folder), "--board", "9x6"], "no images OpenCV can read"),
        (["--images", str(tmp_path / "nope"), "--board", "9x6"], "not a folder"),
        (["--images", str(folder)], "--board"),
        (["--images", str(folder), "--corners", str(intr), "--board", "9x6"], "exactly one of"),
        (["--target", str(intr)], "--pixels"),
        (["--corners", str(intr), "--overlays", str(tmp_path / "ov")], "--overlays needs --images"),
    )
    for extra, match in cases:
        assert main(base + extra) == 1
        err = capsys.readouterr().err.strip()
        assert match in err and "\n" not in err
        assert not out.exists()
    oa.write_image(folder / "blank.bmp", np.full((486, 648), 128, np.uint8))
    assert main(["calibrate-in-air", "--images", str(folder), "--board", "9x6", "--square", "0.025",
                 "--out", str(out)]) == 1  # fmt: skip
    assert "found in 0 of 1 images" in capsys.readouterr().err and not out.exists()
