"""`flatport calibrate` and `flatport calibrate-stereo`: housing calibration from a corners JSON or images.

Corners JSON (input), mono: {"K": 3x3, "dist": [..], "views": [{"name", "object_points": Mx3,
"image_points": Mx2}, ...]}; stereo: {"K1", "dist1", "K2", "dist2", "views": [{"name", "object_points",
"image_points_left", "image_points_right"}]}. With --images, K and dist come from --intrinsics (a JSON with
K, dist, or K1/dist1/K2/dist2) and the board from --board COLSxROWS --square METRES.
Outputs: --out JSON (the result's to_dict(); stereo: {"rig": StereoRig.to_dict(), ...}), optional --yaml
(OpenCV FileStorage) and --plots DIR (residual plots). Written only after a successful solve, atomically.
"""

import json
import sys
from pathlib import Path

import numpy as np


def _layer(text):
    try:
        t, r = (float(v) for v in text.split(":"))
    except ValueError as err:
        raise ValueError(f"--layer {text!r}: expected THICKNESS_M:RATIO, e.g. 0.01:1.49") from err
    return (t, r)


def _common(p):
    p.add_argument("--corners", type=Path, help="corners JSON (see `flatport calibrate --help` schema)")
    p.add_argument("--images", type=Path, help="folder of board images (png/jpg), instead of --corners")
    p.add_argument("--board", help="inner corners COLSxROWS, e.g. 9x6 (with --images)")
    p.add_argument("--square", type=float, help="square size [m] (with --images)")
    p.add_argument("--intrinsics", type=Path, help="JSON with in-air K and dist (with --images)")
    p.add_argument("--ratio", type=float, help="hold r = n_water / n_air at this value (default: estimate)")
    p.add_argument("--layer", action="append", default=[], help="slab THICKNESS_M:RATIO (repeatable)")
    p.add_argument("--fix", action="append", default=[], help="hold a group: normal, distance, ratio, ...")
    p.add_argument("--robust", action="store_true", help="Huber IRLS + outlier rejection")
    p.add_argument("--out", type=Path, required=True, help="result JSON")
    p.add_argument("--yaml", type=Path, help="also write an OpenCV FileStorage YAML")
    p.add_argument("--plots", type=Path, help="folder for residual plots")
    p.add_argument("--quiet", action="store_true")


def add_parser(subparsers):
    p = subparsers.add_parser("calibrate", help="calibrate one flat-port housing")
    _common(p)
    p.add_argument("--refine-intrinsics", action="store_true", help="also estimate fx, fy, cx, cy")
    p.add_argument("--no-select", action="store_true", help="keep every group free (no model selection)")
    p.set_defaults(func=run)
    q = subparsers.add_parser("calibrate-stereo", help="calibrate a rig of two flat-port housings")
    _common(q)
    q.set_defaults(func=run_stereo)


def _say(args):
    return (lambda _m: None) if args.quiet else (lambda m: print(f"[calibrate] {m}", file=sys.stderr))


def _read_json(path, what):
    if path is None:
        raise ValueError(f"{what} is required")
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err


def _images_views(args, say, stereo):
    from flatport import calib

    if not (args.board and args.square):
        raise ValueError("--images needs --board COLSxROWS and --square METRES")
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError as err:
        raise ValueError(f"--board {args.board!r}: expected COLSxROWS, e.g. 9x6") from err

    def load(folder):
        if not Path(folder).is_dir():
            raise ValueError(f"--images {folder}: not a folder")
        files = sorted(f for f in Path(folder).iterdir() if f.suffix.lower() == ".png")
        if not files:
            raise ValueError(f"{folder}: no .png images found")
        return files, [_grey_u8(f) for f in files]

    if not stereo:
        files, ims = load(args.images)
        objs, imgs, used, skipped = calib.detect_chessboard(
            ims, (cols, rows), args.square, [f.name for f in files], say
        )
        if skipped:
            say(f"board not found in {len(skipped)} image(s), skipped: {', '.join(skipped)}")
        return objs, imgs, used
    fl, il = load(args.images / "left")
    fr, ir = load(args.images / "right")
    ol, pl, ul, _ = calib.detect_chessboard(il, (cols, rows), args.square, [f.name for f in fl], say)
    _, pr, ur, _ = calib.detect_chessboard(ir, (cols, rows), args.square, [f.name for f in fr], say)
    both = sorted(set(ul) & set(ur))
    say(f"{len(both)} synchronised views with the board found in both cameras")
    return (
        [ol[ul.index(n)] for n in both],
        ([pl[ul.index(n)] for n in both], [pr[ur.index(n)] for n in both]),
        both,
    )


def _grey_u8(path):
    """8-bit grey image from a PNG (matplotlib reads PNG natively; OpenCV is kept behind the adapter)."""
    import matplotlib.image

    a = np.asarray(matplotlib.image.imread(str(path)))
    if a.ndim == 3:
        a = a[..., :3].mean(axis=-1)
    if a.dtype != np.uint8:
        a = np.clip(np.round(a * 255.0), 0, 255).astype(np.uint8)
    return a


def _write_atomic(path, text):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _plots(folder, per_view, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 3))
    pv = np.atleast_2d(np.asarray(per_view).T)
    for k, row in enumerate(pv):
        ax.bar(np.arange(len(row)) + 0.4 * k, row, width=0.4)
    ax.set_xlabel("view")
    ax.set_ylabel("RMS [px]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(folder / "per_view_rms.png", dpi=100)
    plt.close(fig)


def run(args):
    from flatport import calib

    say = _say(args)
    layers = [_layer(s) for s in args.layer]
    if args.corners is not None:
        doc = _read_json(args.corners, "--corners")
        try:
            objs = [np.asarray(v["object_points"], float) for v in doc["views"]]
            imgs = [np.asarray(v["image_points"], float) for v in doc["views"]]
            K, dist = doc["K"], doc.get("dist", [])
        except (KeyError, TypeError) as err:
            raise ValueError(
                f"{args.corners}: missing key {err}; see the schema in `flatport calibrate --help`"
            ) from err
        names = [v.get("name", str(i)) for i, v in enumerate(doc["views"])]
    elif args.images is not None:
        intr = _read_json(args.intrinsics, "--intrinsics (in-air K and dist) with --images")
        K, dist = intr["K"], intr.get("dist", [])
        objs, imgs, names = _images_views(args, say, stereo=False)
    else:
        raise ValueError("give --corners FILE or --images DIR")
    say(f"{len(objs)} views")
    res = calib.calibrate_housing(
        objs,
        imgs,
        K,
        dist,
        ratio=args.ratio,
        layers=layers,
        fix=tuple(args.fix),
        robust=args.robust,
        refine_intrinsics=args.refine_intrinsics,
        select=not args.no_select,
        progress=say,
    )
    if not res.success:
        raise ValueError(f"the solver did not converge ({res.result}); nothing written")
    out = res.to_dict()
    out["views"] = names
    _write_atomic(args.out, json.dumps(out, indent=2))
    if args.yaml:
        from flatport import opencv_adapter

        p = res.port
        opencv_adapter.write_yaml(
            args.yaml,
            dict(
                K=res.K,
                dist=np.asarray(res.camera.dist),
                port_normal=np.asarray(p.normal),
                port_distance=float(p.distance),
                port_ratio=float(p.ratio),
                rms=res.rms,
            ),
        )
    if args.plots:
        _plots(args.plots, res.per_view_rms, "per-view reprojection RMS")
    say(
        f"rms {res.rms:.3f} px; port d = {float(res.port.distance) * 1e3:.2f} mm, r = {float(res.port.ratio):.4f}; "
        f"held: {', '.join(res.held) or 'none'}; written {args.out}"
    )
    return 0


def run_stereo(args):
    from flatport import calib

    say = _say(args)
    layers = [_layer(s) for s in args.layer]
    if args.corners is not None:
        doc = _read_json(args.corners, "--corners")
        try:
            objs = [np.asarray(v["object_points"], float) for v in doc["views"]]
            il = [np.asarray(v["image_points_left"], float) for v in doc["views"]]
            ir = [np.asarray(v["image_points_right"], float) for v in doc["views"]]
            K1, d1, K2, d2 = doc["K1"], doc.get("dist1", []), doc["K2"], doc.get("dist2", [])
        except (KeyError, TypeError) as err:
            raise ValueError(f"{args.corners}: missing key {err}") from err
    elif args.images is not None:
        intr = _read_json(args.intrinsics, "--intrinsics with --images")
        K1, d1, K2, d2 = intr["K1"], intr.get("dist1", []), intr["K2"], intr.get("dist2", [])
        objs, (il, ir), _ = _images_views(args, say, stereo=True)
    else:
        raise ValueError("give --corners FILE or --images DIR (with left/ and right/ sub-folders)")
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
    )
    if not res.success:
        raise ValueError(f"the solver did not converge ({res.result}); nothing written")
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
        timings_s=res.timings,
    )
    _write_atomic(args.out, json.dumps(out, indent=2))
    if args.yaml:
        from flatport import opencv_adapter

        opencv_adapter.write_yaml(
            args.yaml,
            dict(
                K1=np.asarray(res.rig.left.K),
                dist1=np.asarray(res.rig.left.dist),
                K2=np.asarray(res.rig.right.K),
                dist2=np.asarray(res.rig.right.dist),
                R=res.R,
                T=res.t,
                rms=res.rms,
            ),
        )
    if args.plots:
        _plots(args.plots, res.per_view_rms, "per-view reprojection RMS (left, right)")
    say(f"rms {res.rms:.3f} px; baseline {res.rig.baseline * 1e3:.1f} mm; written {args.out}")
    return 0
