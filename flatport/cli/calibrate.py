"""`flatport calibrate` and `flatport calibrate-stereo`: housing calibration from a corners JSON or images.

Corners JSON (input), mono: {"K": 3x3, "dist": [..], "views": [{"name", "object_points": Mx3,
"image_points": Mx2}, ...]}; stereo: {"K1", "dist1", "K2", "dist2", "views": [{"name", "object_points",
"image_points_left", "image_points_right"}]}. With --images, K and dist come from --intrinsics (a JSON with
K, dist, or K1/dist1/K2/dist2) and the board from --board COLSxROWS --square METRES.
Outputs: --out JSON (the result's to_dict(); stereo: {"rig": StereoRig.to_dict(), ...}), optional --yaml
(OpenCV FileStorage) and --plots DIR (residual plots). Output paths are checked before the work starts, input
files when they are read; the outputs are written together after a successful solve (none if anything fails).
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

from . import _io


def _layer(text):
    try:
        t, r = (float(v) for v in text.split(":"))
    except ValueError as err:
        raise ValueError(f"--layer {text!r}: expected THICKNESS_M:RATIO, e.g. 0.01:1.49") from err
    if not (math.isfinite(t) and t > 0 and math.isfinite(r) and r > 0):
        raise ValueError(f"--layer {text!r}: thickness and ratio must be finite and > 0, e.g. 0.01:1.49")
    return (t, r)


def _check_args(args):
    """What can be checked before the work: option values, the input paths, the output paths."""
    if args.ratio is not None and not (math.isfinite(args.ratio) and args.ratio > 0):
        raise ValueError(f"--ratio must be n_water / n_air > 0 (e.g. 1.333), got {args.ratio}")
    if args.square is not None and not (math.isfinite(args.square) and args.square > 0):
        raise ValueError(f"--square must be the square size in metres (> 0), got {args.square}")
    layers = [_layer(s) for s in args.layer]
    for option in ("corners", "intrinsics"):
        if getattr(args, option) is not None:
            _io.check_input(getattr(args, option), f"--{option}")
    outs = [_io.check_output(args.out, "--out")]
    if args.yaml is not None:
        outs.append(_io.check_output(args.yaml, "--yaml", (".yaml", ".yml", ".xml")))
    if args.plots is not None:
        _io.check_output_folder(args.plots, "--plots")
    if len({p.resolve() for p in outs}) < len(outs):
        raise ValueError("--out and --yaml name the same file; give two names")
    return layers


def _board(text):
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--board {text!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
    if min(cols, rows) < 3:
        raise ValueError(f"--board {text!r}: needs at least 3 inner corners per side, e.g. 9x6")
    return cols, rows


def _intrinsics(doc, path, names):
    """(K, dist) pairs named `names` (e.g. ("K", "dist")) from a JSON document, checked when read."""
    from flatport import validate_dist, validate_K

    if not isinstance(doc, dict):
        keys = ", ".join(k for pair in names for k in pair)
        raise ValueError(f"{path}: expected a JSON object with {keys}, got {type(doc).__name__}")
    out = []
    for k_name, d_name in names:
        if k_name not in doc:
            raise ValueError(f"{path}: missing key {k_name!r} (in-air intrinsics: {k_name}, {d_name})")
        try:
            K = np.asarray(validate_K(doc[k_name]))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {k_name}: {err}") from None
        try:
            dist = np.asarray(validate_dist(doc.get(d_name) or []))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {d_name}: {err}") from None
        out += [K, dist]
    return out


def _views(doc, path, keys):
    """Per-view arrays of a corners JSON: {key: list of float arrays} for `keys`, and the view names."""
    if not isinstance(doc, dict) or not isinstance(doc.get("views"), list):
        raise ValueError(f"{path}: expected an object with a list 'views'; see `flatport calibrate --help`")
    out = {k: [] for k in keys}
    names = []
    for i, v in enumerate(doc["views"]):
        if not isinstance(v, dict):
            raise ValueError(f"{path}: views[{i}] must be an object with {', '.join(keys)}")
        for k in keys:
            if k not in v:
                raise ValueError(f"{path}: views[{i}]: missing key {k!r}")
            try:
                out[k].append(np.asarray(v[k], np.float64))
            except (TypeError, ValueError):
                raise ValueError(f"{path}: views[{i}].{k} must be a list of number rows") from None
        names.append(str(v.get("name", i)))
    return out, names


def _outputs(args, result_doc, yaml_doc, per_view, title):
    """The command's outputs, written together."""
    outputs = _io.Outputs()
    outputs.add_text(args.out, json.dumps(result_doc, indent=2))
    if args.yaml:
        from flatport import opencv_adapter

        outputs.add_file(args.yaml, lambda tmp: opencv_adapter.write_yaml(tmp, yaml_doc))
    if args.plots:
        outputs.add_file(Path(args.plots) / "per_view_rms.png", lambda tmp: _plot(tmp, per_view, title))
    outputs.commit()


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
    _io.check_input(path, what.split()[0])
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text (JSON) file") from None


def _images_views(args, say, stereo):
    from flatport import calib

    if not (args.board and args.square):
        raise ValueError("--images needs --board COLSxROWS and --square METRES")
    cols, rows = _board(args.board)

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

    try:
        a = np.asarray(matplotlib.image.imread(str(path)))
    except (OSError, ValueError, SyntaxError) as err:  # PIL's errors for corrupt or truncated files
        raise ValueError(f"{path}: not a readable PNG image ({_first_line(err)})") from None
    if a.ndim not in (2, 3) or a.dtype.kind not in "fiu":
        raise ValueError(f"{path}: not a grey or colour image (array {a.shape}, {a.dtype})")
    if a.ndim == 3:
        a = a[..., :3].mean(axis=-1)
    if a.dtype != np.uint8:
        a = np.clip(np.round(a * 255.0), 0, 255).astype(np.uint8)
    return a


def _first_line(err):
    return (str(err).splitlines() or [type(err).__name__])[0]


def _plot(path, per_view, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3))
    pv = np.atleast_2d(np.asarray(per_view).T)
    for k, row in enumerate(pv):
        ax.bar(np.arange(len(row)) + 0.4 * k, row, width=0.4)
    ax.set_xlabel("view")
    ax.set_ylabel("RMS [px]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


def run(args):
    from flatport import calib

    say = _say(args)
    layers = _check_args(args)
    if args.corners is not None:
        doc = _read_json(args.corners, "--corners")
        arrays, names = _views(doc, args.corners, ("object_points", "image_points"))
        objs, imgs = arrays["object_points"], arrays["image_points"]
        K, dist = _intrinsics(doc, args.corners, [("K", "dist")])
    elif args.images is not None:
        intr = _read_json(args.intrinsics, "--intrinsics (in-air K and dist) with --images")
        K, dist = _intrinsics(intr, args.intrinsics, [("K", "dist")])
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
    p = res.port
    yaml_doc = dict(
        K=res.K,
        dist=np.asarray(res.camera.dist),
        port_normal=np.asarray(p.normal),
        port_distance=float(p.distance),
        port_ratio=float(p.ratio),
        rms=res.rms,
    )
    _outputs(args, out, yaml_doc, res.per_view_rms, "per-view reprojection RMS")
    say(
        f"rms {res.rms:.3f} px; port d = {float(res.port.distance) * 1e3:.2f} mm, r = {float(res.port.ratio):.4f}; "
        f"held: {', '.join(res.held) or 'none'}; written {args.out}"
    )
    return 0


def run_stereo(args):
    from flatport import calib

    say = _say(args)
    layers = _check_args(args)
    if args.corners is not None:
        doc = _read_json(args.corners, "--corners")
        keys = ("object_points", "image_points_left", "image_points_right")
        arrays, _ = _views(doc, args.corners, keys)
        objs, il, ir = (arrays[k] for k in keys)
        K1, d1, K2, d2 = _intrinsics(doc, args.corners, [("K1", "dist1"), ("K2", "dist2")])
    elif args.images is not None:
        intr = _read_json(args.intrinsics, "--intrinsics with --images")
        K1, d1, K2, d2 = _intrinsics(intr, args.intrinsics, [("K1", "dist1"), ("K2", "dist2")])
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
    yaml_doc = dict(
        K1=np.asarray(res.rig.left.K),
        dist1=np.asarray(res.rig.left.dist),
        K2=np.asarray(res.rig.right.K),
        dist2=np.asarray(res.rig.right.dist),
        R=res.R,
        T=res.t,
        rms=res.rms,
    )
    _outputs(args, out, yaml_doc, res.per_view_rms, "per-view reprojection RMS (left, right)")
    say(f"rms {res.rms:.3f} px; baseline {res.rig.baseline * 1e3:.1f} mm; written {args.out}")
    return 0
