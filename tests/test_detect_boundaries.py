"""Board detection on refracted captures (issue 25, point 8): the sector-based detector, partial chessboards,
a region of interest, and grids that cross a refraction boundary refused with the reason.

The scene (`data_synth.waterline`): a 9 x 6 chessboard 0.45 m behind a tank's 6 mm glass wall, its top rows
above the water line (seen through air), the rest under water. The built grids give the smoothness rule's
margin without images: all under water, tilted up to 50 degrees through a lens of strong barrel distortion,
it fits one smooth mapping to the noise (0.23 px RMS at 0.2 px noise); across the water line it leaves 9.5-11
px (measured), against a limit of max(1 px, 2 % of the spacing). The
rendered images (640 x 480) check the detector end to end: the board all under water is found whole; with
three rows in air the sector-based detector's largest grid straddles the line and is refused, and a region
below the line gives the grid under water; with one row in air the classic detector finds nothing and
`partial=True` gives the four rows under water, their board points the true layout moved in the board's plane.
The CLI writes --report even when no view is found, and refuses a malformed --roi in one line.
"""

import json

import numpy as np
import pytest

import flatport
from flatport import calib, opencv_adapter
from flatport.calib._detect import not_smooth
from flatport.cli import main as cli
from flatport.data_synth import BoardSpec
from flatport.data_synth.views import _project
from flatport.data_synth.waterline import K, _pose, waterline_cameras, waterline_grid, waterline_image
from tests.tolerances import DETECT_TRUE_PX, ORDER_MAX_PX

EXIT_FAILURE = 1
BOARD = BoardSpec()  # waterline's board
BELOW_THE_LINE = (0, 240, 640, 240)  # with 3 rows in air: the image's rows under the water line


@pytest.mark.parametrize("rows_in_air", [1, 2, 3])
def test_a_built_grid_across_the_water_line_is_not_smooth(rows_in_air):
    obj, across, under_water = waterline_grid(rows_in_air)
    why = not_smooth(obj[:, :2], across)
    assert "do not fit one smooth mapping" in why and "water line" in why
    assert not_smooth(obj[:, :2], under_water) == ""


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 50.0])
@pytest.mark.parametrize("k1", [0.0, -0.25])
def test_clean_views_are_smooth(tilt_deg, k1):
    """The board all under water, tilted up to 50 degrees, through a lens of strong barrel distortion (k1 =
    -0.25), with 0.2 px noise: it passes the rule."""
    water = waterline_cameras()[1]
    camera = flatport.RefractiveCamera(K, np.array([k1, 0.05, 0.0, 0.0, 0.0]), water.port)
    rvec, tvec = _pose(BOARD, tilt_deg)
    obj = BOARD.object_points()
    uv, ok = _project(camera, obj @ np.asarray(flatport.rotation_from_rvec(rvec)).T + tvec)
    assert ok.all()
    uv = uv + np.random.default_rng(0).normal(0.0, 0.2, uv.shape)
    assert not_smooth(obj[:, :2], uv) == ""


@pytest.fixture(scope="module")
def images():
    """Rendered views: rows_in_air -> image; and the true pixels of every corner seen through water."""
    imgs = {k: waterline_image(rows_in_air=k, blur_px=0.8) for k in (0, 1, 3)}
    rvec, tvec = _pose(BOARD, 10.0)
    X = BOARD.object_points() @ np.asarray(flatport.rotation_from_rvec(rvec)).T + tvec
    return imgs, _project(waterline_cameras()[1], X)[0]


def _true_rows(det, truth):
    """Per detected corner the index of the nearest true corner (seen through water), and its distance [px]."""
    d = np.linalg.norm(det.image_points[:, None] - truth[None], axis=-1)
    return d.argmin(axis=1), d.min(axis=1)


def test_the_board_under_water_is_found_whole(images):
    imgs, truth = images
    det = calib.detect_board(imgs[0], BOARD, "under_water")
    assert det.found and det.n_corners == 54 and det.note == ""
    rows, px = _true_rows(det, truth)
    assert np.array_equal(rows, np.arange(54)) and px.max() < DETECT_TRUE_PX
    # the sector-based detector finds the same corners in the reverse order (what the detector turns)
    uv_sb, size = opencv_adapter.find_chessboard_corners_sb(imgs[0], BOARD.pattern_size)
    assert size == BOARD.pattern_size
    assert np.abs(uv_sb[::-1] - det.image_points).max() < ORDER_MAX_PX


def test_a_grid_across_the_water_line_is_refused(images):
    imgs, truth = images
    det = calib.detect_board(imgs[3], BOARD, "across", partial=True)
    assert not det.found and "do not fit one smooth mapping" in det.reason and "water line" in det.reason
    below = calib.detect_board(imgs[3], BOARD, "below", partial=True, roi=BELOW_THE_LINE)
    assert below.found and below.n_corners == 27
    rows, px = _true_rows(below, truth)
    assert set(rows // BOARD.cols) == {3, 4, 5} and px.max() < DETECT_TRUE_PX  # full-image pixels


def test_a_partial_board_gives_the_grid_in_view(images):
    imgs, truth = images
    whole = calib.detect_board(imgs[1], BOARD, "v")
    assert not whole.found
    det = calib.detect_board(imgs[1], BOARD, "v", partial=True)
    assert det.found and det.n_corners == 36 and "partial: 36 of 54" in det.note and "sector" in det.note
    rows, px = _true_rows(det, truth)
    assert set(rows // BOARD.cols) == {2, 3, 4, 5} and px.max() < DETECT_TRUE_PX
    # the points given are the true ones moved in the board's plane: the same distances between them
    a, b = det.object_points, BOARD.object_points()[rows]
    dist = lambda p: np.linalg.norm(p[:, None] - p[None], axis=-1)  # noqa: E731
    assert np.allclose(dist(a), dist(b), rtol=0, atol=1e-12)


def test_a_roi_outside_the_image_is_a_reason(images):
    imgs, _ = images
    det = calib.detect_board(imgs[0], BOARD, "v", roi=(600, 0, 100, 100))
    assert not det.found and "not inside the 640x480 image" in det.reason
    with pytest.raises(ValueError, match="roi must be"):
        calib.detect_board(imgs[0], BOARD, "v", roi=(0, 0, 8, 8))


def _cli(capsys, *argv):
    rc = cli.main(["--no-compile-cache", *argv, "--quiet"])
    return rc, capsys.readouterr().err.strip().splitlines()


def test_the_report_is_written_when_no_view_is_found(images, tmp_path, capsys):
    imgs, _ = images
    (tmp_path / "shots").mkdir()
    opencv_adapter.write_image(tmp_path / "shots" / "v0.png", imgs[0])
    (tmp_path / "intr.json").write_text(json.dumps(dict(K=K.tolist(), dist=[])))
    out, report = tmp_path / "out.json", tmp_path / "report.json"
    rc, err = _cli(capsys, "calibrate", "--images", str(tmp_path / "shots"), "--intrinsics",
                   str(tmp_path / "intr.json"), "--board", "9x6", "--square", "0.03", "--roi", "0,0,64,64",
                   "--report", str(report), "--out", str(out))  # fmt: skip
    assert rc == EXIT_FAILURE and len(err) == 1 and "found in none of the 1 views" in err[0]
    assert not out.exists()
    doc = json.loads(report.read_text())
    assert doc["n_found"] == 0 and "not found" in doc["views"][0]["reason"]


def test_stereo_shared_port_report_when_no_view_is_found(tmp_path, capsys):
    for side in ("left", "right"):
        (tmp_path / "imgs" / side).mkdir(parents=True)
        opencv_adapter.write_image(tmp_path / "imgs" / side / "f0.png", np.full((120, 160), 128, np.uint8))
    intr = dict(K1=K.tolist(), dist1=[], K2=K.tolist(), dist2=[])
    (tmp_path / "intr.json").write_text(json.dumps(intr))
    out, report = tmp_path / "out.json", tmp_path / "report.json"
    rc, err = _cli(capsys, "calibrate-stereo", "--shared-port", "--images", str(tmp_path / "imgs"),
                   "--intrinsics", str(tmp_path / "intr.json"), "--board", "9x6", "--square", "0.03",
                   "--report", str(report), "--out", str(out))  # fmt: skip
    assert rc == EXIT_FAILURE and len(err) == 1 and "no view by both cameras" in err[0] and not out.exists()
    doc = json.loads(report.read_text())
    assert doc["left"]["n_found"] == 0 and doc["right"]["n_views"] == 1 and doc["used_in_both"] == []


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--images", "shots", "--roi", "1,2,3"], "--roi '1,2,3': give X,Y,W,H"),
        (["--images", "shots", "--roi", "0,0,a,100"], "give X,Y,W,H"),
        (["--corners", "c.json", "--partial"], "--partial goes with --images"),
    ],
)
def test_bad_detection_options_are_one_line(tmp_path, capsys, extra, match):
    (tmp_path / "shots").mkdir()
    (tmp_path / "c.json").write_text("{}")
    extra = [str(tmp_path / e) if e in ("shots", "c.json") else e for e in extra]
    out = tmp_path / "out.json"
    rc, err = _cli(capsys, "calibrate", *extra, "--board", "9x6", "--square", "0.03", "--out", str(out))
    assert rc == EXIT_FAILURE and len(err) == 1 and match in err[0] and not out.exists()
