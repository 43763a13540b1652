"""`flatport calibrate --refine-intrinsics` with only underwater views: the distortion the views determine is
freed (k1 here), the others held with the reason, and the report names the coupling that limits the focal
length (f with r: the paraxial image scale is f r) and k1.

The scene: 12 views at 0.4-2 m through a port 100 mm away (far enough that the refraction's depth dependence
separates it from a radial distortion), lens k1 = -0.1, the calibration started from the true K and no
distortion. The estimates are judged against the truth (not the fit's own std): LENS_K1_ABS, LENS_D_ABS and
LENS_FX_PX in tests/tolerances.py, 1.5x the largest error that this scene gives over the seeds where k1 is
freed (measured there).
"""

import json

import numpy as np

import flatport
from flatport.cli.main import main
from flatport.data_synth import typical_scene, views
from tests.tolerances import LENS_D_ABS, LENS_FX_PX, LENS_K1_ABS

K1_TRUE, D_TRUE = -0.1, 0.1


def test_refine_intrinsics_frees_determined_distortion(tmp_path, capsys):
    port = flatport.FlatPort(views.tilted_normal(2.0, 30.0), D_TRUE, 1.333)
    cam = flatport.RefractiveCamera(views.TYPICAL_K, np.array([K1_TRUE, 0.0, 0.0, 0.0, 0.0]), port)
    s = typical_scene(3, n_views=12, camera=cam, noise_px=0.1, distance=(0.4, 2.0))
    doc = dict(
        K=np.asarray(views.TYPICAL_K).tolist(),
        dist=[0.0] * 5,
        views=[dict(name=f"v{i}", object_points=o.tolist(), image_points=p.tolist())
               for i, (o, p) in enumerate(zip(s.object_points, s.image_points, strict=True))],
    )  # fmt: skip
    corners = tmp_path / "corners.json"
    corners.write_text(json.dumps(doc))
    out = tmp_path / "r.json"
    assert main(["calibrate", "--corners", str(corners), "--refine-intrinsics", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    lens = res["lens"]
    assert lens["kept"][0] == "k1" and "k1" not in lens["held"]
    assert abs(res["dist"][0] - K1_TRUE) < LENS_K1_ABS
    assert abs(res["port"]["distance"] - D_TRUE) < LENS_D_ABS
    assert abs(res["K"][0][0] - views.TYPICAL_K[0, 0]) < LENS_FX_PX
    fx = lens["lens"]["fx"]
    assert fx["limited_by"][0] == "ratio" and fx["corr"]["ratio"] < -0.5
    assert fx["std_port_known"] < fx["std"] / 2  # the coupling, not the views' count, limits f
    assert lens["port"]["ratio"]["std_distortion_free"] > lens["port"]["ratio"]["std_distortion_held"]
    for name in ("k2", "p1", "p2", "k3"):
        assert name in lens["held"] or name in lens["kept"]
    err = capsys.readouterr().err
    assert "distortion freed: k1" in err and "limited by its coupling with ratio" in err
