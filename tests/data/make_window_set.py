"""Regenerate tests/data/window_648x486: `python -m tests.data.make_window_set` (from the repository root).

`data_synth.window_scene()` rendered with `render_capture_views` (water colour and haze, vignetting, sensor
grain, blur 0.8 px, a hand over the board in view 2), written as colour JPEG quality 70; with the in-air
intrinsics as OpenCV YAML (what `flatport calibrate-in-air --yaml` writes) and the truth as JSON.
"""

import json
import sys
from pathlib import Path

import numpy as np

from flatport import opencv_adapter
from flatport.data_synth import render_capture_views, window_scene

FOLDER = Path(__file__).parent / "window_648x486"
JPEG_QUALITY = 70


def main(folder=FOLDER):
    scene = window_scene()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    images = render_capture_views(
        scene.camera, scene.board, scene.poses, scene.image_size, scene.effects, hand_view=scene.hand_view,
        blur_px=scene.blur_px, supersample=3, seed=1,
    )  # fmt: skip
    (folder / "images").mkdir(exist_ok=True)
    for k, img in enumerate(images):
        opencv_adapter.write_image(folder / "images" / f"view{k:02d}.jpg", img, jpeg_quality=JPEG_QUALITY)
    truth = scene.truth_dict()
    opencv_adapter.write_yaml(
        folder / "intrinsics.yaml",
        dict(
            image_width=scene.image_size[0],
            image_height=scene.image_size[1],
            camera_matrix=np.asarray(scene.camera.K),
            distortion_coefficients=np.asarray(scene.camera.dist)[:5].reshape(1, -1),  # the rest are zero
        ),
    )
    (folder / "truth.json").write_text(json.dumps(truth, indent=1))
    return folder


if __name__ == "__main__":
    print(f"written {main()}")
    sys.exit(0)
