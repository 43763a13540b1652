"""`flatport calibrate`'s --no-select, --robust and --focal-px reach the calibration: --no-select is
calib.calibrate_housing(select=False) on the same corners (the ratio stays free where the selection holds it),
--robust rejects the scene's gross outliers and keeps the port within the robust bound of the truth, and
--focal-px F starts the fit from K = [[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]] of the images' size.
Tolerances: OUTLIER_RECALL, ROBUST_CRB_FACTOR, CRB_SIGMAS (tests/tolerances.py, the calibration block).
"""

import json

import numpy as np

from flatport import calib, opencv_adapter
from flatport.cli.main import main
from flatport.data_synth.calib_scenes import port_errors, scene_bound
from flatport.data_synth.views import typical_scene
from tests.tolerances import CRB_SIGMAS, OUTLIER_RECALL, ROBUST_CRB_FACTOR


def _corners(tmp_path, s):
    doc = dict(K=s.K.tolist(), dist=s.dist.tolist(),
               views=[dict(name=f"v{i}", object_points=o.tolist(), image_points=p.tolist())
                      for i, (o, p) in enumerate(zip(s.object_points, s.image_points, strict=True))])  # fmt: skip
    path = tmp_path / "corners.json"
    path.write_text(json.dumps(doc))
    return path


def test_no_select_keeps_every_group_free(tmp_path):
    s = typical_scene(4, n_views=10)  # r = 1.333 = the nominal: the default selection holds it
    out = tmp_path / "r.json"
    assert main(["calibrate", "--corners", str(_corners(tmp_path, s)), "--no-select", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    lib = calib.calibrate_housing(s.object_points, s.image_points, s.K, s.dist, select=False)
    assert set(r["determined"]) == {"normal", "distance", "ratio"} == set(lib.determined)
    assert r["port"]["distance"] == float(lib.port.distance) and r["port"]["ratio"] == float(lib.port.ratio)
    held = calib.calibrate_housing(s.object_points, s.image_points, s.K, s.dist)
    assert "ratio" in held.held  # what --no-select changed


def test_robust_rejects_the_outliers(tmp_path):
    s = typical_scene(5, n_views=10, outlier_fraction=0.05, outlier_px=(20.0, 40.0))
    out = tmp_path / "r.json"
    assert main(["calibrate", "--corners", str(_corners(tmp_path, s)), "--robust", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    n_true = int(np.concatenate(s.outlier_masks).sum())
    assert n_true > 0 and r["n_outliers"] >= OUTLIER_RECALL * n_true
    port = calib.camera_from_dict(dict(K=r["K"], dist=r["dist"], port=r["port"])).port
    free = tuple(g for g in ("normal", "distance", "ratio") if g in r["determined"])
    crb = scene_bound(s, free=free)
    err = port_errors(port, s.port)
    assert abs(err["distance"]) < ROBUST_CRB_FACTOR * CRB_SIGMAS * crb.std["distance"]


def _chessboards(folder, n=3, square_px=40):
    """n fronto-parallel 9 x 6 chessboards (10 x 7 squares), shifted from view to view, as 640 x 480 PNGs."""
    folder.mkdir()
    for k in range(n):
        img = np.full((480, 640), 255, np.uint8)
        x0, y0 = 60 + 40 * k, 80 + 20 * k
        for i in range(10):
            for j in range(7):
                if (i + j) % 2 == 0:
                    img[
                        y0 + square_px * j : y0 + square_px * (j + 1),
                        x0 + square_px * i : x0 + square_px * (i + 1),
                    ] = 0
        opencv_adapter.write_image(folder / f"v{k}.png", img)
    return folder


def test_focal_px_starts_from_a_nominal_K_at_the_image_centre(tmp_path, monkeypatch, capsys):
    """--focal-px F (underwater-only images, no in-air intrinsics): the detected views go to the fit with
    K = [[F, 0, 319.5], [0, F, 239.5], [0, 0, 1]] for 640 x 480 images, no distortion and the intrinsics
    refined. The fit itself is replaced by one that records its arguments and stops the command."""
    images = _chessboards(tmp_path / "imgs")
    seen = {}

    def fit(objs, imgs, K, dist, **kw):
        seen.update(objs=objs, imgs=imgs, K=np.asarray(K), dist=np.asarray(dist), kw=kw)
        raise ValueError("stopped by the test after the fit's call")

    monkeypatch.setattr(calib, "calibrate_housing", fit)
    argv = ["calibrate", "--images", str(images), "--board", "9x6", "--square", "0.025", "--focal-px", "1234.5",
            "--out", str(tmp_path / "r.json"), "--quiet"]  # fmt: skip
    assert main([*argv, "--refine-intrinsics"]) == 1
    assert "stopped by the test" in capsys.readouterr().err
    np.testing.assert_array_equal(seen["K"], [[1234.5, 0.0, 319.5], [0.0, 1234.5, 239.5], [0.0, 0.0, 1.0]])
    assert seen["dist"].shape == (5,) and not seen["dist"].any() and seen["kw"]["refine_intrinsics"] is True
    assert len(seen["objs"]) == 3 and all(len(uv) == 54 for uv in seen["imgs"])
    # a nominal K must be refined: without --refine-intrinsics the option is refused before any fit
    seen.clear()
    assert main(argv) == 1
    assert "--focal-px needs --refine-intrinsics" in capsys.readouterr().err and not seen
