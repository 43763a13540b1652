"""End to end on real-looking captures: rendered images (water colour and haze, vignetting, sensor grain, blur,
a hand over the board in one view) saved as JPG, BMP, 16-bit TIFF; `flatport calibrate-in-air` and
`flatport calibrate` run as a user runs them, in a temporary folder; the recovered port against the truth
within what the views allow (the Cramér–Rao bound at the truth, for the parameters the fit kept free, with the
pixel noise the fit estimated).

Tolerances (in tests/tolerances.py):
| name          | value | what                                                                              |
|---------------|-------|-----------------------------------------------------------------------------------|
| CRB_SIGMAS    | 4.0   | port error in units of its Cramér–Rao std (as test_calib_images.py)               |
| CAPTURE_RMS_PX| 0.2   | reprojection RMS on the renders (detection noise ~0.09 px on JPG q85 and BMP)      |
| INAIR_F_REL   | 5e-3  | in-air fx, fy from 8 ChArUco views vs the truth (cv2's own std is ~1e-3)          |
"""

import json
from pathlib import Path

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
    random_board_poses,
    render_capture_views,
    window_scene,
)
from tests.tolerances import CAPTURE_RMS_PX, CRB_SIGMAS, INAIR_F_REL

DATA = Path(__file__).parent / "data" / "window_648x486"


def _truth_port(truth):
    p = truth["port"]
    return flatport.FlatPort(p["normal"], p["distance"], p["ratio"], layers=[tuple(x) for x in p["layers"]])


def _check_port(res, truth, used_views, *, fixed=()):
    """|d - d_true| and the normal's angle within CRB_SIGMAS of the bound for the groups the fit kept free."""
    K, dist = np.asarray(truth["K"]), np.asarray(truth["dist"])
    spec = BoardSpec.from_dict(truth["board"])
    rv, tv = np.asarray(truth["rvecs"])[used_views], np.asarray(truth["tvecs"])[used_views]
    free = [g for g in res["determined"] if g in ("normal", "distance", "ratio") or g.startswith("thickness")]
    free = ["thickness" if g.startswith("thickness") else g for g in free]
    crb = calib.cramer_rao_bound(
        [spec.object_points()] * len(used_views), K, dist, _truth_port(truth), rv, tv, res["sigma_px"],
        free=tuple(dict.fromkeys(free)),
    )  # fmt: skip
    port = res["port"]
    if "distance" in free:
        assert abs(port["distance"] - truth["port"]["distance"]) < CRB_SIGMAS * crb.std["distance"]
    n_true = np.asarray(truth["port"]["normal"])
    angle = np.degrees(np.arccos(np.clip(np.dot(port["normal"], n_true), -1.0, 1.0)))
    assert "normal" in free and angle < CRB_SIGMAS * crb.normal_deg[""]
    return crb


def _calibrate(tmp_path, images, intrinsics, *extra):
    out = tmp_path / f"{Path(images).name}.json"
    argv = ["calibrate", "--images", str(images), "--board", "9x6", "--square", "0.025", "--intrinsics",
            str(intrinsics), "--out", str(out), "--quiet", *extra]  # fmt: skip
    assert main(argv) == 0
    return json.loads(out.read_text())


@pytest.mark.slow  # minutes of a loaded 2-core run: .ci/run runs it (make test's 10-minute budget)
def test_rendered_jpg_and_bmp_end_to_end(tmp_path):
    """One render of the window scene (no glass: the model the calibration fits) saved as JPG and as BMP;
    the CLI on each folder: detection report (the hand's view refused with its reason), overlays, port."""
    scene = window_scene(glass=None)
    images = render_capture_views(scene.camera, scene.board, scene.poses, scene.image_size, scene.effects,
                                  hand_view=scene.hand_view, supersample=2, seed=7)  # fmt: skip
    for fmt in ("jpg", "bmp"):
        (tmp_path / fmt).mkdir()
        for k, img in enumerate(images):
            oa.write_image(tmp_path / fmt / f"view{k:02d}.{fmt}", img, jpeg_quality=85)
    intr = tmp_path / "intrinsics.yaml"
    oa.write_yaml(intr, dict(camera_matrix=np.asarray(scene.camera.K), image_width=648, image_height=486,
                             distortion_coefficients=np.asarray(scene.camera.dist).reshape(1, -1)))  # fmt: skip
    truth = scene.truth_dict()
    used = [k for k in range(len(images)) if k != scene.hand_view]
    for fmt in ("jpg", "bmp"):
        res = _calibrate(tmp_path, tmp_path / fmt, intr, "--report", str(tmp_path / f"{fmt}_report.json"),
                         "--overlays", str(tmp_path / f"{fmt}_overlays"))  # fmt: skip
        report = json.loads((tmp_path / f"{fmt}_report.json").read_text())
        assert report == res["detection"] and report["n_views"] == len(images)
        hand = report["views"][scene.hand_view]
        assert not hand["found"] and "not found" in hand["reason"]
        assert all(v["found"] and v["corners"] == 54 for k, v in enumerate(report["views"]) if k in used)
        assert res["views"] == [f"view{k:02d}.{fmt}" for k in used]
        overlays = sorted((tmp_path / f"{fmt}_overlays").iterdir())
        assert len(overlays) == len(images) and oa.read_image_gray(overlays[0]).shape == (486, 648)
        assert res["rms_px"] < CAPTURE_RMS_PX
        _check_port(res, truth, used)
    # the in-air intrinsics must be for these images
    oa.write_yaml(tmp_path / "wrong.yaml", dict(camera_matrix=np.asarray(scene.camera.K), image_width=1280,
                                                image_height=960))  # fmt: skip
    out = tmp_path / "never.json"
    argv = ["calibrate", "--images", str(tmp_path / "bmp"), "--board", "9x6", "--square", "0.025",
            "--intrinsics", str(tmp_path / "wrong.yaml"), "--out", str(out)]  # fmt: skip
    assert main(argv) == 1 and not out.exists()


def test_tests_data_window_set(tmp_path):
    """The small set in tests/data (colour JPEG q70 through a 5 mm window): the glass held at its thickness,
    the port within the bound."""
    truth = json.loads((DATA / "truth.json").read_text())
    res = _calibrate(tmp_path, DATA / "images", DATA / "intrinsics.yaml", "--layer", "0.005:1.49", "--fix",
                     "thickness")  # fmt: skip
    used = [k for k in range(len(truth["rvecs"])) if k != truth["hand_view"]]
    assert res["views"] == [f"view{k:02d}.jpg" for k in used]
    assert res["rms_px"] < CAPTURE_RMS_PX
    _check_port(res, truth, used)
    # The glass free, as the public real-image case was run (it once came back a 355 mm slab, unflagged): an
    # estimate far from the nominal 5 mm must be held or come with a warning that names the layer.
    free = _calibrate(tmp_path, DATA / "images", DATA / "intrinsics.yaml", "--layer", "0.005:1.49")
    thickness = free["port"]["layers"][0][0]
    plausible = 0.5 * 0.005 < thickness < 3 * 0.005
    held = "thickness0" in free["held"]
    warned = any("thickness" in w or "layer" in w for w in free.get("warnings", []))
    assert plausible or held or warned, (thickness, free["held"], free.get("warnings"))


def test_calibrate_in_air_charuco_16bit(tmp_path):
    """`flatport calibrate-in-air` on ChArUco renders in air, saved as 16-bit TIFF, one view half hidden by a
    hand (its corners used by id): K and dist near the truth; the YAML reads back through --intrinsics."""
    K = np.array([[760.0, 0.0, 323.5], [0.0, 765.0, 242.5], [0.0, 0.0, 1.0]])
    dist = np.array([-0.18, 0.12, 0.0, 0.0, 0.0])
    cam = flatport.RefractiveCamera(K, dist, flatport.FlatPort([0.0, 0.0, 1.0], 0.01, 1.0))  # air: r = 1
    spec = BoardSpec("charuco", 7, 5, 0.04, 0.03, "DICT_4X4_50")
    poses = random_board_poses(8, cam, spec.outline_points(), 3, distance=(0.45, 0.9), image_size=(648, 486))
    eff = CaptureEffects(vignetting=0.25, full_well=3000.0, read_noise=1.0)
    images = render_capture_views(cam, spec, poses, (648, 486), eff, hand_view=1, supersample=2, seed=2)
    folder = tmp_path / "air"
    folder.mkdir()
    for k, img in enumerate(images):
        oa.write_image(folder / f"air{k}.tif", img.astype(np.uint16) * 257)
    argv = ["calibrate-in-air", "--images", str(folder), "--board", "charuco:7x5", "--square", "0.04",
            "--marker", "0.03", "--out", str(tmp_path / "intr.json"), "--yaml", str(tmp_path / "intr.yaml"),
            "--quiet"]  # fmt: skip
    assert main(argv) == 0
    got = json.loads((tmp_path / "intr.json").read_text())
    views = got["detection"]["views"]
    assert views[1]["found"] and views[1]["note"].startswith("partial")
    assert all(v["found"] for v in views) and len(got["views"]) == 8
    Kg = np.asarray(got["K"])
    assert abs(Kg[0, 0] / K[0, 0] - 1) < INAIR_F_REL and abs(Kg[1, 1] / K[1, 1] - 1) < INAIR_F_REL
    assert got["rms_px"] < CAPTURE_RMS_PX
    back = _inputs.read_intrinsics(tmp_path / "intr.yaml")
    np.testing.assert_allclose(back["K"], Kg, rtol=1e-12)
    np.testing.assert_allclose(back["dist"], got["dist"], rtol=1e-12)
    assert back["image_size"] == (648, 486)


def test_known_3d_target_files(tmp_path):
    """A known non-planar target (two planes 60 mm apart) as a points file with ids, one pixel file per view
    ('id u v' rows, a few points unseen): `flatport calibrate --target --pixels`, the port within the bound."""
    scene = window_scene(glass=None, n_views=13)
    board = scene.board.object_points()
    target = board + np.where(board[:, :1] > 0.1, 0.06, 0.0) * np.array([0.0, 0.0, 1.0])
    ids = np.arange(1000, 1000 + len(target))
    np.savetxt(tmp_path / "target.txt", np.c_[ids, target], header="id x y z [m]")
    pix = tmp_path / "pixels"
    pix.mkdir()
    rng = np.random.default_rng(4)
    objs, rv, tv = [], [], []
    for k, (rvec, tvec) in enumerate(scene.poses):
        R = np.asarray(flatport.rotation_from_rvec(np.asarray(rvec)))
        uv = np.asarray(scene.camera.project(target @ R.T + np.asarray(tvec)))
        uv = uv + rng.normal(0.0, 0.1, uv.shape)
        seen = np.all(np.isfinite(uv), axis=1) & (rng.uniform(size=len(uv)) > 0.1)
        np.savetxt(pix / f"view{k:02d}.txt", np.c_[ids[seen], uv[seen]])
        objs.append(target[seen])
        rv.append(rvec)
        tv.append(tvec)
    intr = tmp_path / "intr.json"
    intr.write_text(
        json.dumps(dict(K=np.asarray(scene.camera.K).tolist(), dist=list(np.asarray(scene.camera.dist))))
    )
    out = tmp_path / "r.json"
    argv = ["calibrate", "--target", str(tmp_path / "target.txt"), "--pixels", str(pix), "--intrinsics",
            str(intr), "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(out.read_text())
    assert res["detection"]["n_found"] == 13 and res["views"][0] == "view00.txt"
    free = tuple(g for g in res["determined"] if g in ("normal", "distance", "ratio"))
    crb = calib.cramer_rao_bound(objs, scene.camera.K, scene.camera.dist, scene.camera.port, np.asarray(rv),
                                 np.asarray(tv), 0.1, free=free)  # fmt: skip
    assert "distance" in free and "normal" in free
    assert abs(res["port"]["distance"] - float(scene.camera.port.distance)) < CRB_SIGMAS * crb.std["distance"]
    n_true = np.asarray(scene.camera.port.normal)
    angle = np.degrees(np.arccos(np.clip(np.dot(res["port"]["normal"], n_true), -1.0, 1.0)))
    assert angle < CRB_SIGMAS * crb.normal_deg[""]


def test_stereo_charuco_views_pair_by_name_and_id(tmp_path):
    """calibrate-stereo's image pairing: views matched by file name, ChArUco corners by the ids both cameras
    saw (a hand hides part of the board in the right camera only)."""
    from flatport.cli import calibrate_stereo as cli_calibrate

    spec = BoardSpec("charuco", 7, 5, 0.03, 0.022, "DICT_4X4_50")
    cam = flatport.RefractiveCamera(np.asarray(window_scene(n_views=1).camera.K), np.zeros(5),
                                    flatport.FlatPort([0.0, 0.0, 1.0], 0.02, 1.333))  # fmt: skip
    poses = random_board_poses(2, cam, spec.outline_points(), 9, distance=(0.5, 0.7), image_size=(648, 486))
    eff = CaptureEffects(full_well=3000.0)
    left = render_capture_views(cam, spec, poses, (648, 486), eff, supersample=2)
    right = render_capture_views(cam, spec, poses, (648, 486), eff, hand_view=1, supersample=2, seed=1)
    for side, imgs, names in (("left", left, ("a.png", "b.png")), ("right", right, ("a.jpg", "b.png"))):
        (tmp_path / side).mkdir()
        for img, name in zip(imgs, names, strict=True):
            oa.write_image(tmp_path / side / name, img)
    args = _inputs_namespace(tmp_path)
    objs, il, ir, report, sides = cli_calibrate._stereo_image_views(args, lambda _m: None)
    assert report["used_in_both"] == ["b.png"]  # a.png has no right partner
    det_r = report["right"]["views"][1]
    assert det_r["found"] and det_r["note"].startswith("partial")
    assert len(objs[0]) == det_r["corners"] and il[0].shape == ir[0].shape == (len(objs[0]), 2)
    cut = sides["detections"]["left"][1]  # the used left view, cut to the corners both cameras saw
    assert cut.name == "b.png" and np.array_equal(cut.image_points, il[0])
    # overlays of a rig (here the truth: both renders share the camera and the poses, R = I, t = 0)
    import types

    rig = types.SimpleNamespace(left=cam, right=cam)
    res = types.SimpleNamespace(rig=rig, R=np.eye(3), t=np.zeros(3), rvecs=[poses[1][0]], tvecs=[poses[1][1]])
    from flatport.cli import _io

    outputs = _io.Outputs()  # the command queues the overlays with its other outputs and writes them together

    def queue(path, image):
        outputs.add_file(path, lambda tmp: oa.write_image(tmp, image))

    cli_calibrate._stereo_overlays(tmp_path / "ov", res, objs, sides, 20.0, queue)
    outputs.commit()
    names = {p.relative_to(tmp_path / "ov").as_posix() for p in (tmp_path / "ov").rglob("*.png")}
    assert names == {"left/a_png.png", "left/b_png.png", "right/a_jpg.png", "right/b_png.png"}


def _inputs_namespace(folder):
    import types

    return types.SimpleNamespace(images=folder, board="charuco:7x5", square=0.03, marker=0.022,
                                 dictionary=None, overlays=None)  # fmt: skip
