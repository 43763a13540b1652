"""`flatport calibrate-stereo`: a rig of two flat-port housings (its options and inputs: see `calibrate`)."""

import argparse

import numpy as np

from . import _inputs, _io, _outputs
from . import calibrate as _mono
from .calibrate import (
    _check_args,
    _check_sources,
    _common,
    _corners_intrinsics,
    _queue_plot,
    _read_json,
    _say,
    _views,
    add_prior_argument,
    no_view_found,
    parse_priors,
)


def add_parser(subparsers):
    """`calibrate-stereo`: the options of `calibrate` (its module docstring describes the inputs) and
    --shared-port and --prior. Registered here, not by `calibrate`: this module builds on that one's input
    helpers, so that one must not import this one (no import cycle)."""
    q = subparsers.add_parser(
        "calibrate-stereo", help="calibrate a rig of two flat-port housings", description=_mono.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    _common(q)
    q.add_argument(
        "--shared-port",
        action="store_true",
        help="both cameras behind one interface (e.g. two photos through one tank wall); its port: 'shared'",
    )
    add_prior_argument(q, "left, right (or shared with --shared-port)")
    q.set_defaults(func=run)


def _stereo_image_views(args, say):
    """Views seen by both cameras (same file name in DIR/left and DIR/right); with ChArUco, the corners both
    detected. Returns (objs, image points left, right, report, sides) with sides = {"left"/"right": (the
    detections, the used ones cut to the common corners, {name: path})} for the overlays."""
    import dataclasses

    board = _inputs.board_from_args(args)
    roi = _inputs.roi_from_args(args)
    left, f1, o1 = _inputs.detect_folder(args.images / "left", board, say, "--images (left/)", roi)
    right, f2, o2 = _inputs.detect_folder(args.images / "right", board, say, "--images (right/)", roi)
    by_name = {d.name: d for d in right if d.found}
    objs, il, ir, names = [], [], [], []
    cut = {"left": {}, "right": {}}
    for d in left:
        e = by_name.get(d.name)
        if not d.found or e is None:
            continue
        common, a, b = np.intersect1d(d.ids, e.ids, return_indices=True)
        if len(common) < _inputs.MIN_POINTS:
            say(f"{d.name}: only {len(common)} corners seen by both cameras, not used")
            continue
        objs.append(d.object_points[a])
        il.append(d.image_points[a])
        ir.append(e.image_points[b])
        names.append(d.name)
        for side, det, k in (("left", d, a), ("right", e, b)):
            cut[side][d.name] = dataclasses.replace(
                det, object_points=det.object_points[k], image_points=det.image_points[k], ids=det.ids[k]
            )
    say(f"{len(names)} synchronised views with the board found in both cameras")
    report = dict(
        left=_inputs.report_dict(left, o1), right=_inputs.report_dict(right, o2), used_in_both=names
    )
    sides = {
        side: [cut[side].get(d.name, d) for d in dets] for side, dets in (("left", left), ("right", right))
    }
    files = {"left": f1, "right": f2}
    return objs, il, ir, report, dict(names=names, detections=sides, files=files)


def _stereo_overlays(folder, res, objs, sides, scale, write_image):
    """Overlays in folder/left and folder/right: detections and the rig's residual vectors."""
    import flatport

    R, t = np.asarray(res.R), np.asarray(res.t)
    rv_r, tv_r = [], []
    for rvec, tvec in zip(res.rvecs, res.tvecs, strict=True):
        Rb = np.asarray(flatport.rotation_from_rvec(np.asarray(rvec, np.float64)))
        rv_r.append(np.asarray(flatport.rvec_from_rotation(R @ Rb)))
        tv_r.append(R @ np.asarray(tvec) + t)
    for side, cam, rv, tv in (
        ("left", res.rig.left, res.rvecs, res.tvecs),
        ("right", res.rig.right, rv_r, tv_r),
    ):
        reproj = _outputs.reprojections(cam, rv, tv, objs)
        _outputs.write_overlays(folder / side, sides["detections"][side], sides["files"][side], sides["names"],
                                reproj, scale, write_image)  # fmt: skip


def _stereo_inputs(args, say):
    """(object points, left and right image points, K1, d1, K2, d2, detection report, image sides) from
    --corners or from the image folders and --intrinsics."""
    report = sides = None
    if args.corners is not None:
        doc = _read_json(args.corners, "--corners")
        keys = ("object_points", "image_points_left", "image_points_right")
        arrays, _ = _views(doc, args.corners, keys)
        objs, il, ir = (arrays[k] for k in keys)
        K1, d1, K2, d2 = _corners_intrinsics(doc, args.corners, [("K1", "dist1"), ("K2", "dist2")])
    else:
        intr = _inputs.read_intrinsics(args.intrinsics, stereo=True)
        K1, d1, K2, d2 = intr["K1"], intr["dist1"], intr["K2"], intr["dist2"]
        objs, il, ir, report, sides = _stereo_image_views(args, say)
    return objs, il, ir, K1, d1, K2, d2, report, sides


def _stereo_document(res, report):
    """The --out JSON of a stereo calibration result (and the detection report, if any)."""
    out = dict(
        rig=res.rig.to_dict(),
        rms_px=res.rms,
        rms_left_px=res.rms_left,
        rms_right_px=res.rms_right,
        sigma_px=res.sigma_px,
        rotation_std_deg=res.rotation_std_deg,
        std={k: (v if np.isfinite(v) else None) for k, v in res.std.items()},
        per_view_rms_px=np.asarray(res.per_view_rms).tolist(),
        determined={k: list(v) for k, v in res.determined.items()},
        model_tests=res.model_tests,
        verdicts={c: {g: v.to_dict() for g, v in vs.items()} for c, vs in res.verdicts.items()},
        warnings=list(res.warnings),
        timings_s=res.timings,
    )
    if report is not None:
        out["detection"] = report
    return out


def _stereo_outputs(args, res, out, report, objs, sides):
    """Every file the command writes, queued (written together by commit)."""
    from flatport import opencv_adapter

    outputs = _io.Outputs()
    outputs.add_json(args.out, out)
    if args.report and report is not None:
        outputs.add_json(args.report, report)
    if args.yaml:
        doc = dict(
            K1=np.asarray(res.rig.left.K),
            dist1=np.asarray(res.rig.left.dist),
            K2=np.asarray(res.rig.right.K),
            dist2=np.asarray(res.rig.right.dist),
            R=res.R,
            T=res.t,
            rms=res.rms,
        )
        outputs.add_file(args.yaml, lambda tmp: opencv_adapter.write_yaml(tmp, doc))
    if args.overlays:

        def queue(path, image):
            outputs.add_file(path, lambda tmp: opencv_adapter.write_image(tmp, image))

        _stereo_overlays(args.overlays, res, objs, sides, args.overlay_scale, queue)
    if args.plots:
        _queue_plot(outputs, args.plots, res.per_view_rms, "per-view reprojection RMS (left, right)")
    return outputs


def run(args):
    from flatport import calib

    say = _say(args)
    _check_sources(args, stereo=True)
    layers = _check_args(args)
    priors = parse_priors(args)
    objs, il, ir, K1, d1, K2, d2, report, sides = _stereo_inputs(args, say)
    if report is not None and not objs:
        no_view_found(args, report, "the board was found in no view by both cameras")
    res = calib.calibrate_stereo(
        objs,
        il,
        ir,
        K1,
        d1,
        K2,
        d2,
        ratio=args.ratio,
        layers_left=layers,
        layers_right=layers,
        fix=tuple(args.fix),
        robust=args.robust,
        progress=say,
        shared_port=args.shared_port,
        priors=priors,
    )
    if not res.success:
        raise ValueError(f"the solver did not converge ({res.result}); nothing written")
    _stereo_outputs(args, res, _stereo_document(res, report), report, objs, sides).commit()
    for line in res.verdict_table().splitlines():  # per camera: what the views say, and the warnings
        say(line)
    say(f"rms {res.rms:.3f} px; baseline {res.rig.baseline * 1e3:.1f} mm; written {args.out}")
    return 0
