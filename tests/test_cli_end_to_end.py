"""Two commands end to end, as a user runs them: `flatport demo --quick` (every stage, every output file) and
`flatport calibrate-stereo --images` on rendered 640 x 480 board pairs, whose rig is checked against the truth
within CRB_SIGMAS of the stereo Cramér–Rao bound at the truth (for the groups the fit kept free, at the pixel
noise it estimated, as tests/test_cli_capture.py does for one camera).
"""

import json

import numpy as np
import pytest

from flatport import calib, opencv_adapter
from flatport.cli.main import main
from flatport.data_synth import BoardSpec, render_board_image, scaled_rig, stereo_rig, stereo_views
from flatport.data_synth.calib_scenes import port_errors
from tests.tolerances import CRB_SIGMAS, DETECTION_SIGMA_PX

DEMO_FILES = {"summary.json", "rig.json", "rig.yaml", "points.ply", "demo.png", "dense_depth.png",
              "dense_cloud.ply", "dense_left.png", "view0_left.png"}  # fmt: skip


def test_demo_quick_writes_every_output(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--views", "5", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == DEMO_FILES
    summary = json.loads((out / "summary.json").read_text())
    assert summary["quick"] and summary["detection_rms_px"] < DETECTION_SIGMA_PX
    # the calibrated rig is a rig of the truth's kind (its ports within a few sigma are the other tests' job)
    rig = calib.StereoRig.load(out / "rig.json")
    assert np.asarray(rig.left.K)[0, 0] == pytest.approx(500.0)  # the half-size rig's f, held in the fit
    assert 0.0 < summary["dense"]["valid_share"] <= 1.0 and np.isfinite(summary["grid_error_mm_median"])
    assert "[demo] total" in capsys.readouterr().out


BOARD = BoardSpec(kind="checkerboard", cols=9, rows=6, square=0.03)


@pytest.fixture(scope="module")
def stereo_images(tmp_path_factory):
    """5 views of the board through the half-size demo rig, rendered and saved as PNG pairs."""
    d = tmp_path_factory.mktemp("stereo_images")
    rig = scaled_rig(stereo_rig(baseline=0.2), 0.5)
    views = stereo_views(rig, BOARD.object_points(), 5, seed=1, noise_px=0.0)
    for side in ("left", "right"):
        (d / "images" / side).mkdir(parents=True)
    for i, (pl, pr) in enumerate(zip(views.poses_left, views.poses_right, strict=True)):
        for side, cam, pose in (("left", rig.left, pl), ("right", rig.right, pr)):
            img = render_board_image(cam, BOARD, *pose, image_size=rig.image_size, supersample=2, blur_px=0.8,
                                     noise_std=1.0, seed=10 * i + (side == "right"))  # fmt: skip
            opencv_adapter.write_image(d / "images" / side / f"view{i}.png", img)
    intr = dict(K1=np.asarray(rig.left.K).tolist(), dist1=np.asarray(rig.left.dist).tolist(),
                K2=np.asarray(rig.right.K).tolist(), dist2=np.asarray(rig.right.dist).tolist())  # fmt: skip
    (d / "intrinsics.json").write_text(json.dumps(intr))
    return d, rig, views


def test_calibrate_stereo_from_images(stereo_images):
    d, rig, views = stereo_images
    out = d / "rig_result.json"
    argv = ["calibrate-stereo", "--images", d / "images", "--board", "9x6", "--square", "0.03",
            "--intrinsics", d / "intrinsics.json", "--out", out, "--quiet"]  # fmt: skip
    assert main([str(a) for a in argv]) == 0
    doc = json.loads(out.read_text())
    assert doc["detection"]["used_in_both"] == [f"view{i}.png" for i in range(5)]
    est = calib.StereoRig.load(out)
    free = {side: tuple(doc["determined"][side]) for side in ("left", "right")}
    crb = calib.stereo_cramer_rao_bound(
        [BOARD.object_points()] * 5,
        rig,
        np.array([np.ravel(r) for r, _ in views.poses_left]),
        np.array([np.ravel(t) for _, t in views.poses_left]),
        doc["sigma_px"],
        free_left=free["left"],
        free_right=free["right"],
    )
    for side, port, true_port in (("left", est.left.port, rig.left.port), ("right", est.right.port, rig.right.port)):  # fmt: skip
        err = port_errors(port, true_port)
        assert "distance" in free[side]
        assert abs(err["distance"]) < CRB_SIGMAS * crb.std[f"{side}_distance"], (side, err)
        if "normal" in free[side]:
            assert err["normal_deg"] < CRB_SIGMAS * crb.normal_deg[f"{side}_"], (side, err)
    for i in range(3):
        assert abs(est.t[i] - rig.t[i]) < CRB_SIGMAS * crb.std[f"rig_t{i}"]
