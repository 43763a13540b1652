"""COLMAP's own library (pycolmap) on a COLMAP text model folder.

Usage (inside pycolmap's own environment, numpy + pycolmap only, never flatport/jax):

    .venv-pycolmap/bin/python benchmarks/pycolmap_runner.py in.npz out.npz

in.npz: folder (str, a text model: cameras.txt, images.txt, points3D.txt), points (N, 3) world points. out.npz:
pixels (images, N, 2) by Image.project_point (COLMAP's pixels: the upper-left pixel centre at 0.5, 0.5), in
the order of the image ids, with each image's camera model name.
"""

import sys
from importlib.metadata import version

import numpy as np


def main(argv):
    if len(argv) != 3:
        sys.stderr.write(f"usage: {argv[0]} in.npz out.npz\n")
        return 2
    import pycolmap

    with np.load(argv[1], allow_pickle=False) as f:
        folder, pts = str(f["folder"]), np.asarray(f["points"], np.float64)
    rec = pycolmap.Reconstruction(folder)
    pixels, models = [], []
    for image_id in sorted(rec.images):
        image = rec.images[image_id]
        pixels.append([image.project_point(x) for x in pts])
        models.append(rec.cameras[image.camera_id].model_name)
    np.savez(
        argv[2],
        pixels=np.asarray(pixels, np.float64),
        models=np.array(models),
        pycolmap_version=version("pycolmap"),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
