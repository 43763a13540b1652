"""`flatport convert`: a calibration from one tool's files to another's, through a flatport `Rig`.

    flatport convert --from openptv DIR --to rig.json
    flatport convert --from rig.json --to colmap MODEL_DIR
    flatport convert --from aquacal calibration.json --to opencv stereo.yaml

--from / --to: [FORMAT] PATH. FORMAT is one of flatport (rig JSON), openptv (a project folder), colmap (a
refractive COLMAP text model folder), calibmar (its YAML), aquacal (its calibration.json), opencv (a
stereoCalibrate-style YAML with the ports); left out, it follows the path: .json is flatport's rig document
(an input .json holding AquaCal's keys is read as aquacal), .yaml/.yml/.xml opencv. Targets: --from
openptv-target calblock.txt --to target target.txt (flatport's `--target` file, "id x y z" [m]), and back.
A conversion that cannot be exact is refused with what would be lost, or (OpenPTV's off-centre lens
distortion) done with its worst error over the image printed, up to --max-error-px (default 0.001).
--pixel-size-mm: the sensor pixel size written to OpenPTV (default 0.01); --aquacal-board
COLSxROWS,SQUARE,MARKER,DICTIONARY: the ChArUco board AquaCal's loader needs. Every output is written
together, after the whole conversion: a failure writes nothing.
"""

import json
from pathlib import Path

import numpy as np

from . import _inputs, _io

TARGET_FORMATS = ("openptv-target", "target")


def add_parser(subparsers):
    p = _inputs.add_command(
        subparsers, "convert", "convert a calibration (or a target) between tools' files", __doc__
    )
    p.add_argument("--from", dest="source", nargs="+", required=True, metavar="[FORMAT] PATH", help="input")
    p.add_argument("--to", dest="target", nargs="+", required=True, metavar="[FORMAT] PATH", help="output")
    p.add_argument(
        "--pixel-size-mm", type=float, default=None, help="sensor pixel size for OpenPTV [mm] (0.01)"
    )
    p.add_argument(
        "--max-error-px", type=float, default=None, help="largest accepted conversion error [px] (0.001)"
    )
    p.add_argument(
        "--aquacal-board", default=None, help="COLSxROWS,SQUARE,MARKER,DICTIONARY (AquaCal output)"
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)
    return p


def _split(values, option):
    """(format or None, Path) of `--from/--to [FORMAT] PATH`."""
    if len(values) == 1:
        return None, Path(values[0])
    if len(values) == 2:
        return values[0], Path(values[1])
    raise _io.CommandError(f"{option}: expected [FORMAT] PATH, got {len(values)} values")


def _infer(fmt, path, option, reading):
    from flatport import io

    known = (*io.FORMATS, *TARGET_FORMATS)
    if fmt is not None:
        if fmt not in known:
            raise _io.CommandError(f"{option} {fmt}: unknown format; one of {', '.join(known)}")
        return fmt
    suffix = path.suffix.lower()
    if suffix == ".json":
        if reading and path.is_file():
            try:
                doc = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError):
                return "flatport"  # its reader names the problem
            if isinstance(doc, dict) and "interface" in doc and "version" in doc:
                return "aquacal"
        return "flatport"
    if suffix in (".yaml", ".yml", ".xml"):
        return "opencv"
    raise _io.CommandError(f"{option} {path}: name the format ({', '.join(known)}) before the path")


def _board(spec):
    try:
        size, square, marker, dictionary = spec.split(",")
        sx, sy = (int(v) for v in size.lower().split("x"))
        board = dict(
            squares_x=sx,
            squares_y=sy,
            square_size=float(square),
            marker_size=float(marker),
            dictionary=dictionary.strip(),
        )
    except ValueError:
        raise _io.CommandError(
            f"--aquacal-board {spec!r}: expected COLSxROWS,SQUARE,MARKER,DICTIONARY, e.g. 12x9,0.06,0.045,DICT_5X5_100"
        ) from None
    if not (
        sx > 0 and sy > 0 and board["square_size"] > 0 and 0 < board["marker_size"] < board["square_size"]
    ):
        raise _io.CommandError(
            f"--aquacal-board {spec!r}: expected positive sizes, the marker smaller than the square"
        )
    return board


def _check_options(args):
    for name in ("pixel_size_mm", "max_error_px"):
        v = getattr(args, name)
        if v is not None and not (np.isfinite(v) and v > 0):
            raise _io.CommandError(f"--{name.replace('_', '-')} must be a finite number > 0, got {v}")


def _convert_target(src_fmt, src, dst_fmt, dst):
    from flatport import io
    from flatport.io import openptv

    if dst_fmt not in TARGET_FORMATS:
        raise _io.CommandError(f"--to {dst_fmt}: a target converts to {' or '.join(TARGET_FORMATS)}")
    _io.check_input(src, "--from")
    if src_fmt == "openptv-target":
        ids, pts = io.read_openptv_target(src)
    else:
        rows = _inputs._numbers(src, "--from")
        if rows.ndim != 2 or rows.shape[1] != 4:
            raise ValueError(f"--from {src}: rows must be 'id x y z' [m]")
        ids, pts = rows[:, 0].astype(np.int64), rows[:, 1:]
    if dst_fmt == "openptv-target":
        return openptv.openptv_target_text(pts, ids), len(ids)
    return "".join(
        f"{int(i)} {float(p[0])!r} {float(p[1])!r} {float(p[2])!r}\n" for i, p in zip(ids, pts, strict=True)
    ), len(ids)


def run(args):
    from flatport import io

    _check_options(args)
    src_fmt, src = _split(args.source, "--from")
    dst_fmt, dst = _split(args.target, "--to")
    src_fmt = _infer(src_fmt, src, "--from", True)
    dst_fmt = _infer(dst_fmt, dst, "--to", False)
    say = (lambda _m: None) if args.quiet else print
    if src_fmt in TARGET_FORMATS or dst_fmt in TARGET_FORMATS:
        if src_fmt not in TARGET_FORMATS:
            raise _io.CommandError(f"--from {src_fmt}: a target converts from {' or '.join(TARGET_FORMATS)}")
        _io.check_output(dst, "--to")
        text, n = _convert_target(src_fmt, src, dst_fmt, dst)
        out = _io.Outputs()
        out.add_text(dst, text)
        out.commit()
        say(f"{src} ({src_fmt}) -> {dst} ({dst_fmt}): {n} target points")
        return 0
    board = None
    if dst_fmt == "aquacal":
        if args.aquacal_board is None:
            raise _io.CommandError(
                "--to aquacal: give --aquacal-board COLSxROWS,SQUARE,MARKER,DICTIONARY (AquaCal's loader reads the board)"
            )
        board = _board(args.aquacal_board)
    fin, fout = io.FORMATS[src_fmt], io.FORMATS[dst_fmt]
    if fin.folder:
        if not src.is_dir():
            raise _io.CommandError(f"--from {src_fmt} {src}: not a folder")
    else:
        _io.check_input(src, "--from")
    if fout.folder:
        _io.check_output_folder(dst, "--to")
    else:
        _io.check_output(dst, "--to", fout.suffixes)
    notes = []
    read_opts = dict(notes=notes)
    if src_fmt == "openptv" and args.max_error_px is not None:
        read_opts["max_error_px"] = args.max_error_px
    rig = io.read_rig(src, src_fmt, **read_opts)
    write_opts = {}
    if dst_fmt == "openptv":
        write_opts = dict(notes=notes)
        if args.pixel_size_mm is not None:
            write_opts["pixel_size_mm"] = args.pixel_size_mm
        if args.max_error_px is not None:
            write_opts["max_error_px"] = args.max_error_px
    if dst_fmt == "aquacal":
        write_opts = dict(board=board, notes=notes)
    files = io.rig_files(rig, dst_fmt, dst, **write_opts)
    out = _io.Outputs()
    for path, content in files.items():
        if isinstance(content, str):
            out.add_text(path, content)
        else:
            out.add_file(path, content)
    out.commit()
    size = "x".join(map(str, rig.image_size)) if rig.image_size else "unknown size"
    say(f"{src} ({src_fmt}) -> {dst} ({dst_fmt}): {rig.n_cameras} camera(s), {size}")
    for path in files:
        say(f"  wrote {path}")
    for note in notes:
        say(f"  note: {note}")
    return 0
