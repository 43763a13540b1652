"""OpenPTV's own library (optv, the Python bindings of liboptv) on an OpenPTV project folder.

Usage (inside optv's own environment, numpy + optv only, never flatport/jax):

    .venv-optv/bin/python benchmarks/optv_runner.py in.npz out.npz

in.npz: folder (str, an OpenPTV project: parameters/ptv.par, cal/camN.tif.ori + .addpar), num_cams (int),
points_mm (N, 3) world points [mm], rewrite_to (str, a folder). out.npz: pixels (num_cams, N, 2), OpenPTV's
projection (imgcoord.image_coordinates, then transforms.convert_arr_metric_to_pixel); each camera's calibration
as optv reads it, written again by optv's own writer (Calibration.write) to rewrite_to/cal/, ptv.par copied.
"""

import os
import shutil
import sys
from importlib.metadata import version

import numpy as np


def main(argv):
    if len(argv) != 3:
        sys.stderr.write(f"usage: {argv[0]} in.npz out.npz\n")
        return 2
    from optv.calibration import Calibration
    from optv.imgcoord import image_coordinates
    from optv.parameters import ControlParams
    from optv.transforms import convert_arr_metric_to_pixel

    with np.load(argv[1], allow_pickle=False) as f:
        folder, n, pts = (
            str(f["folder"]),
            int(f["num_cams"]),
            np.ascontiguousarray(f["points_mm"], np.float64),
        )
        rewrite = str(f["rewrite_to"])
    cpar = ControlParams(n)
    cpar.read_control_par(os.path.join(folder, "parameters", "ptv.par"))
    os.makedirs(os.path.join(rewrite, "cal"), exist_ok=True)
    os.makedirs(os.path.join(rewrite, "parameters"), exist_ok=True)
    shutil.copy(os.path.join(folder, "parameters", "ptv.par"), os.path.join(rewrite, "parameters", "ptv.par"))
    pixels = []
    for c in range(1, n + 1):
        cal = Calibration()
        base = os.path.join(folder, "cal", f"cam{c}.tif")
        cal.from_file(base + ".ori", base + ".addpar")
        metric = image_coordinates(pts, cal, cpar.get_multimedia_params())
        pixels.append(convert_arr_metric_to_pixel(metric, cpar))
        out = os.path.join(rewrite, "cal", f"cam{c}.tif")
        cal.write((out + ".ori").encode(), (out + ".addpar").encode())
    np.savez(argv[2], pixels=np.stack(pixels), optv_version=np.asarray(version("optv")))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
