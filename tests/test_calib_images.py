"""End to end: rendered underwater board images -> OpenCV detection -> `flatport calibrate --images` -> the
housing within its Cramér–Rao bound of the truth (issue 3, item 7)."""

import json

import matplotlib
import numpy as np

from flatport.cli.main import main
from flatport.data_synth import BoardSpec, render_board_image
from flatport.data_synth.calib_scenes import scene_bound
from flatport.data_synth.views import typical_scene
from tests.tolerances import CRB_SIGMAS, DETECTION_SIGMA_PX

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def test_rendered_images_detection_calibration(tmp_path):
    scene = typical_scene(21, n_views=14, noise_px=0.0)
    spec = BoardSpec(kind="checkerboard", cols=9, rows=6, square=0.03)
    folder = tmp_path / "shots"
    folder.mkdir()
    for i, (rvec, tvec) in enumerate(scene.poses):
        img = render_board_image(
            scene.camera, spec, rvec, tvec, image_size=scene.image_size, supersample=2, blur_px=0.8, seed=i
        )
        plt.imsave(folder / f"view{i:02d}.png", img, cmap="gray", vmin=0, vmax=255)
    # one image without a board: it must be listed and skipped, not fail the run
    plt.imsave(folder / "zz_empty.png", np.full((960, 1280), 128, np.uint8), cmap="gray", vmin=0, vmax=255)
    (tmp_path / "intrinsics.json").write_text(
        json.dumps({"K": np.asarray(scene.K).tolist(), "dist": np.asarray(scene.dist).tolist()})
    )
    out = tmp_path / "result.json"
    rc = main(
        [
            "calibrate",
            "--images",
            str(folder),
            "--board",
            "9x6",
            "--square",
            "0.03",
            "--intrinsics",
            str(tmp_path / "intrinsics.json"),
            "--ratio",
            "1.333",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0 and out.exists()
    res = json.loads(out.read_text())
    port = res["port"]
    crb = scene_bound(scene, DETECTION_SIGMA_PX, free=("normal", "distance"))
    assert abs(port["distance"] - float(scene.port.distance)) < CRB_SIGMAS * crb.std["distance"]
    n_true = np.asarray(scene.port.normal)
    angle = np.degrees(np.arccos(np.clip(np.dot(port["normal"], n_true), -1.0, 1.0)))
    assert angle < CRB_SIGMAS * crb.normal_deg[""]
    assert res["rms_px"] < 0.2
