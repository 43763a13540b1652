"""`flatport calibrate`'s --no-select and --robust reach the calibration: --no-select is
calib.calibrate_housing(select=False) on the same corners (the ratio stays free where the selection holds it),
and --robust rejects the scene's gross outliers and keeps the port within the robust bound of the truth.
Tolerances: OUTLIER_RECALL, ROBUST_CRB_FACTOR, CRB_SIGMAS (tests/tolerances.py, the calibration block).
"""

import json

import numpy as np

from flatport import calib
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
