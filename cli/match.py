"""`flatport match`: feature matches of a stereo pair through flat ports, triangulated exactly.

    flatport match --rig rig.json --left L.png --right R.png --out points.ply|.csv
                   [--detector sift|orb] [--ratio 0.8] [--k-sigma 3] [--sigma-px 1] [--depth-range 0.2 100]

OpenCV features (SIFT or ORB), Lowe's ratio test, then the refractive epipolar test: a match is kept when the
right keypoint lies within k_sigma * sigma_px * sqrt(2) pixels of the left keypoint's exact epipolar curve
over the depth range; kept matches are triangulated (refined, with covariance for keypoint noise sigma_px).

Outputs (written to a temporary file and renamed: a failure writes nothing), one row per kept match whose
triangulation succeeded, left camera frame, metres:
  .ply  ASCII PLY: x y z u_left v_left u_right v_right epipolar_px sigma_x sigma_y sigma_z
  .csv  the same columns with a header line.
"""

import sys

import numpy as np

from . import _inputs, _io
from .dense import atomic_outputs, load_pair

COLUMNS = (
    "x",
    "y",
    "z",
    "u_left",
    "v_left",
    "u_right",
    "v_right",
    "epipolar_px",
    "sigma_x",
    "sigma_y",
    "sigma_z",
)


def add_parser(subparsers):
    p = _inputs.add_command(
        subparsers,
        "match",
        "feature matches of a stereo pair with the refractive epipolar test, triangulated",
        __doc__,
    )
    _inputs.add_image_pair_arguments(p, "points.ply or points.csv")
    p.add_argument("--detector", choices=("sift", "orb"), default="sift")
    p.add_argument("--max-features", type=int, default=4000, help="per image (default 4000)")
    p.add_argument("--ratio", type=float, default=0.8, help="Lowe's ratio test (default 0.8)")
    p.add_argument("--k-sigma", type=float, default=3.0, help="epipolar test in sigmas (default 3)")
    p.add_argument("--sigma-px", type=float, default=1.0, help="keypoint noise [px] (default 1)")
    p.add_argument(
        "--depth-range", nargs=2, type=float, default=(0.2, 100.0), metavar=("NEAR", "FAR"), help="[m]"
    )
    p.set_defaults(func=run)
    return p


def _rows(m):
    keep = np.flatnonzero(m.valid)
    sd = np.sqrt(np.stack([m.covariance[keep, i, i] for i in range(3)], -1))
    return np.column_stack([m.points[keep], m.uv_left[keep], m.uv_right[keep], m.epipolar_px[keep], sd])


def _write_ply(path, rows):
    with open(path, "w") as f:
        f.write("ply\nformat ascii 1.0\ncomment flatport match, left camera frame, metres\n")
        f.write(f"element vertex {len(rows)}\n")
        f.write("".join(f"property double {c}\n" for c in COLUMNS))
        f.write("end_header\n")
        for r in rows:
            f.write(" ".join(repr(float(x)) for x in r) + "\n")


def _write_csv(path, rows):
    with open(path, "w") as f:
        f.write(",".join(COLUMNS) + "\n")
        for r in rows:
            f.write(",".join(repr(float(x)) for x in r) + "\n")


def run(args):
    out = _io.check_output(args.out, "--out", (".ply", ".csv"))
    kind = out.suffix.lower()
    rig, img_l, img_r = load_pair(args)
    from flatport import reconstruct

    m = reconstruct.match_features(
        rig,
        img_l,
        img_r,
        detector=args.detector,
        max_features=args.max_features,
        ratio=args.ratio,
        k_sigma=args.k_sigma,
        sigma_px=args.sigma_px,
        depth_range=tuple(args.depth_range),
    )
    rows = _rows(m)
    atomic_outputs({out: lambda p: (_write_ply if kind == ".ply" else _write_csv)(p, rows)})
    print(
        f"match: {len(m.keypoints_left)}/{len(m.keypoints_right)} keypoints, {len(m.candidates)} pass the "
        f"ratio test, {len(m.pairs)} the epipolar test, {len(rows)} triangulated -> {out}",
    )
    print(
        f"match: median epipolar distance {np.median(m.epipolar_px) if len(rows) else np.nan:.3f} px",
        file=sys.stderr,
    )
    return 0
