"""`flatport calibrate-in-air`: the lens (K and distortion) from images of a board in air, the step before a
housing calibration.

    flatport calibrate-in-air --images DIR --board 9x6 --square 0.03 --out intrinsics.json [--yaml intr.yaml]

--images: any format cv2.imread reads; --board [chessboard:]COLSxROWS | charuco:COLSxROWS (--marker,
--dictionary) | acircles:COLSxROWS, with --square (see `flatport calibrate --help`). --distortion: the lens
model by its number of OpenCV coefficients (0, 4, 5 (default: k1 k2 p1 p2 k3), 8, 12, 14).
Outputs: --out JSON {K, dist, image_width, image_height, rms_px, per_view_rms_px, views, detection,
distortion_model}; --yaml an OpenCV FileStorage with camera_matrix, distortion_coefficients, image_width,
image_height, avg_reprojection_error (as OpenCV's calibration sample writes it). Both are read by
`flatport calibrate --intrinsics`. --report: the per-view detection report; --overlays DIR: detections and
residual vectors per view. Written only after a successful calibration.
"""

import sys
from pathlib import Path

import numpy as np

from . import _inputs, _io, _outputs

MIN_VIEWS = 3


def add_parser(subparsers):
    p = _inputs.add_command(
        subparsers, "calibrate-in-air", "lens intrinsics (K, distortion) from board images in air", __doc__
    )
    p.add_argument("--images", type=Path, required=True, help="folder of board images")
    _inputs.add_board_arguments(p)
    p.add_argument("--distortion", type=int, default=5, choices=(0, 4, 5, 8, 12, 14), help="coefficients")
    p.add_argument("--out", type=Path, required=True, help="intrinsics JSON")
    p.add_argument("--yaml", type=Path, help="also write OpenCV FileStorage YAML (or .xml)")
    p.add_argument("--report", type=Path, help="per-view detection report JSON")
    p.add_argument("--overlays", type=Path, help="folder for per-view overlays")
    p.add_argument("--overlay-scale", type=float, default=20.0, help="residual vector magnification (20)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)
    return p


def _check_outputs(args):
    """The output paths, checked before the detection and the calibration."""
    outs = [_io.check_output(args.out, "--out")]
    if args.yaml:
        outs.append(_io.check_output(args.yaml, "--yaml", (".yaml", ".yml", ".xml")))
    if args.report:
        outs.append(_io.check_output(args.report, "--report"))
    if args.overlays:
        _io.check_output_folder(args.overlays, "--overlays")
    if len({p.resolve() for p in outs}) < len(outs):
        raise ValueError("--out, --yaml and --report must name different files")
    if not (args.overlay_scale > 0 and np.isfinite(args.overlay_scale)):
        raise ValueError(f"--overlay-scale must be a finite number > 0, got {args.overlay_scale}")


def run(args):
    from flatport import calib, opencv_adapter

    say = (lambda _m: None) if args.quiet else (lambda m: print(f"[calibrate-in-air] {m}", file=sys.stderr))
    _check_outputs(args)
    board = _inputs.board_from_args(args)
    dets, files, others = _inputs.detect_folder(args.images, board, say, roi=_inputs.roi_from_args(args))
    objs, imgs, names = _inputs.used(dets)
    report = _inputs.report_dict(dets, others)
    if len(names) < MIN_VIEWS:
        raise ValueError(
            f"--images {args.images}: the board was found in {len(names)} of {len(dets)} images; at least "
            f"{MIN_VIEWS} are needed (see the reasons with --report; nothing written)"
        )
    size = dets[0].image_size
    res = calib.calibrate_in_air(objs, imgs, size, n_dist=args.distortion)
    K, dist = res["K"], res["dist"]
    out = dict(
        K=K.tolist(),
        dist=dist.tolist(),
        image_width=int(size[0]),
        image_height=int(size[1]),
        distortion_model=int(args.distortion),
        rms_px=float(res["rms"]),
        per_view_rms_px=res["per_view_rms"].tolist(),
        views=names,
        detection=report,
    )
    outputs = _io.Outputs()
    outputs.add_json(args.out, out)
    if args.yaml:
        doc = dict(
            image_width=int(size[0]),
            image_height=int(size[1]),
            camera_matrix=K,
            # zero coefficients are written as five zeros, which every reader takes as "no distortion"
            distortion_coefficients=dist.reshape(1, -1) if dist.size else np.zeros((1, 5)),
            avg_reprojection_error=float(res["rms"]),
        )
        outputs.add_file(args.yaml, lambda tmp: opencv_adapter.write_yaml(tmp, doc))
    if args.report:
        outputs.add_json(args.report, report)
    if args.overlays:
        reproj = [
            opencv_adapter.project_points(o, r, t, K, dist)
            for o, r, t in zip(objs, res["rvecs"], res["tvecs"], strict=True)
        ]

        def queue(path, image):
            outputs.add_file(path, lambda tmp: opencv_adapter.write_image(tmp, image))

        _outputs.write_overlays(args.overlays, dets, files, names, reproj, args.overlay_scale, queue)
    outputs.commit()
    say(
        f"{len(names)} of {len(dets)} views; rms {res['rms']:.3f} px; fx {K[0, 0]:.2f}, fy {K[1, 1]:.2f}, "
        f"cx {K[0, 2]:.2f}, cy {K[1, 2]:.2f} px; dist {np.array2string(dist, precision=4)}; written {args.out}"
    )
    return 0
