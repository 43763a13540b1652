"""`flatport triangulate`: 3D points (and lengths) from matched pixels of a calibrated stereo rig.

    flatport triangulate --rig rig.json --left L.csv --right R.csv [--pairs pairs.csv] --out points.csv|.ply

Inputs
  --rig     the JSON written by `flatport calibrate-stereo` (calib.StereoRig: schema "flatport.stereo_rig/1",
            left/right {K, dist, port {normal, distance, ratio, layers}}, R, t with x_right = R x_left + t).
  --left, --right   CSV, one observation per line: id,u,v (pixels, centre of the top-left pixel at (0, 0)).
            An optional first line "id,u,v" is a header. Ids are any text without commas, unique per file;
            a point is triangulated when its id appears in both files (in the left file's order). An empty,
            "nan" or non-finite u/v marks a point unseen in that image (it comes out invalid). Blank lines
            and lines starting with # are skipped.
  --pairs   CSV id_a,id_b (optional header): lengths |P_a - P_b| with their standard deviation from the
            refined covariances (the two points' errors taken as independent) for pixel noise --sigma-px.

Outputs (written to a temporary file and renamed: a failure leaves no partial file)
  --out points.csv   id,x,y,z,gap,err_left,err_right,valid  (left camera frame, metres; gap: length of the
                     common normal of the two rays [m]; err_*: reprojection error [px]; valid: 1/0).
  --out points.ply   ASCII PLY of the valid points: x y z gap err_left err_right.
  --lengths (default: <out stem>_lengths.csv)  id_a,id_b,length,sigma,valid  [m].
Large inputs run in chunks of --chunk-rows rows with a progress line on stderr.

Many files (needs the dask extra: pip install 'flatport[dask]')
  --left 'left/*.parquet' --right 'right/*.parquet' (quoted globs of .csv or .parquet files with id,u,v)
            pair the i-th left file with the i-th right file by sorted name (one file per video segment,
            say); ids match within a pair. Pairs stream through Dask a few at a time into one --out .csv or
            .parquet (same columns as above), so memory holds a few file pairs, not the archive.
  --scheduler ADDRESS   run the pairs on a dask.distributed cluster (the workers must see the files), or
                        "local": a LocalCluster of worker processes on this machine.
"""

import math
import sys
from pathlib import Path

import numpy as np

from . import _inputs, _io

DEFAULT_CHUNK_ROWS = 1 << 18


def add_parser(subparsers):
    p = _inputs.add_command(
        subparsers, "triangulate", "3D points from matched pixels of a calibrated stereo rig", __doc__
    )
    p.add_argument("--rig", required=True, help="rig JSON from `flatport calibrate-stereo`")
    p.add_argument(
        "--left", required=True, help="left-image CSV (id,u,v), or a quoted glob of CSV/Parquet files"
    )
    p.add_argument("--right", required=True, help="right-image CSV (id,u,v), or a glob pairing with --left's")
    p.add_argument(
        "--scheduler",
        help="dask.distributed scheduler ADDRESS (e.g. tcp://10.0.0.5:8786) to run the file pairs on, or local",
    )
    p.add_argument("--pairs", help="CSV id_a,id_b of point pairs to measure")
    p.add_argument("--out", required=True, help="points.csv or points.ply")
    p.add_argument("--lengths", help="lengths CSV (default: <out stem>_lengths.csv; needs --pairs)")
    p.add_argument("--method", choices=("midpoint", "refined"), default="refined")
    p.add_argument("--sigma-px", type=float, default=0.2, help="pixel noise std for the ± (default 0.2)")
    p.add_argument("--chunk-rows", type=int, default=DEFAULT_CHUNK_ROWS, help="points per batch")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=run)
    return p


# ------------------------------------------------------------------ CSV input


def _fields(path, names):
    """(line number, fields) of a CSV with len(names) columns; skips blanks, comments and a header."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a UTF-8 text (CSV) file ({err.reason} at byte {err.start})") from None
    rows = []
    for lineno, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = [x.strip() for x in text.split(",")]
        if lineno == 1 and [x.lower().lstrip("\ufeff") for x in parts] == list(names):
            continue
        if len(parts) != len(names):
            raise ValueError(
                f"{path} line {lineno}: expected {len(names)} comma-separated fields "
                f"{','.join(names)}, got {len(parts)}: {text[:80]!r}"
            )
        rows.append((lineno, parts))
    return rows


def _number(path, lineno, name, text):
    if text == "" or text.lower() == "nan":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{path} line {lineno}: {name} = {text!r} is not a number") from None


def read_observations(path):
    """(ids list, pixels (N, 2) float64) from an id,u,v CSV; ValueError with the line number if malformed."""
    ids, uv, seen = [], [], {}
    for lineno, (pid, u, v) in _fields(path, ("id", "u", "v")):
        if pid == "":
            raise ValueError(f"{path} line {lineno}: empty id")
        if pid in seen:
            raise ValueError(f"{path} line {lineno}: id {pid!r} already given on line {seen[pid]}")
        seen[pid] = lineno
        ids.append(pid)
        uv.append((_number(path, lineno, "u", u), _number(path, lineno, "v", v)))
    return ids, np.asarray(uv, np.float64).reshape(-1, 2)


def read_pairs(path):
    return [(a, b, lineno) for lineno, (a, b) in _fields(path, ("id_a", "id_b"))]


# ------------------------------------------------------------------ output


def _fmt(x):
    return "nan" if not np.isfinite(x) else repr(float(x))


def _write_points_csv(f, ids, res):
    f.write("id,x,y,z,gap,err_left,err_right,valid\n")
    P, gap, el, er, ok = res
    for i, pid in enumerate(ids):
        row = [_fmt(P[i, 0]), _fmt(P[i, 1]), _fmt(P[i, 2]), _fmt(gap[i]), _fmt(el[i]), _fmt(er[i])]
        f.write(f"{pid},{','.join(row)},{int(ok[i])}\n")


def _write_points_ply(f, ids, res):
    P, gap, el, er, ok = res
    keep = np.flatnonzero(ok)
    f.write("ply\nformat ascii 1.0\ncomment flatport triangulate, left camera frame, metres\n")
    f.write(f"element vertex {len(keep)}\n")
    for name in ("x", "y", "z", "gap", "err_left", "err_right"):
        f.write(f"property double {name}\n")
    f.write("end_header\n")
    for i in keep:
        f.write(" ".join(repr(float(x)) for x in (*P[i], gap[i], el[i], er[i])) + "\n")


def _write_lengths(f, rows):
    f.write("id_a,id_b,length,sigma,valid\n")
    for a, b, length, sd, ok in rows:
        f.write(f"{a},{b},{_fmt(length)},{_fmt(sd)},{int(ok)}\n")


# ------------------------------------------------------------------ run


def _triangulate_chunks(rig, uv_l, uv_r, args):
    from flatport import reconstruct  # JAX loads only when a command needs it, not for `flatport --help`

    n = len(uv_l)
    step = int(args.chunk_rows)
    outs = []
    chunks = max(-(-n // step), 1)
    for k in range(chunks):
        sl = slice(k * step, min(n, (k + 1) * step))
        res = reconstruct.triangulate(rig, uv_l[sl], uv_r[sl], method=args.method, sigma_px=args.sigma_px)
        outs.append([None if a is None else np.asarray(a) for a in res])
        if not args.quiet and chunks > 1:
            print(f"\rtriangulate: {sl.stop}/{n} points ({k + 1}/{chunks} chunks)", end="", file=sys.stderr)
    if not args.quiet and chunks > 1:
        print(file=sys.stderr)
    return [None if outs[0][j] is None else np.concatenate([o[j] for o in outs]) for j in range(6)]


def _check_args(args):
    """Everything that can be checked before the work: option values, input files, output paths."""
    out = _io.check_output(args.out, "--out", (".csv", ".ply"))
    if args.lengths and not args.pairs:
        raise _io.CommandError("--lengths needs --pairs (the id_a,id_b list of point pairs to measure)")
    if not (math.isfinite(args.sigma_px) and args.sigma_px > 0):
        raise _io.CommandError(f"--sigma-px must be a positive pixel standard deviation, got {args.sigma_px}")
    if args.chunk_rows < 1:
        raise _io.CommandError(f"--chunk-rows must be >= 1, got {args.chunk_rows}")
    if args.pairs and args.method != "refined":
        raise _io.CommandError("--pairs needs --method refined (the ± comes from the refined covariances)")
    for option, path in (("--rig", args.rig), ("--left", args.left), ("--right", args.right)):
        _io.check_input(path, option)
    lpath = None
    if args.pairs:
        _io.check_input(args.pairs, "--pairs")
        lpath = Path(args.lengths) if args.lengths else out.with_name(out.stem + "_lengths.csv")
        lpath = _io.check_output(lpath, "--lengths", (".csv",))
        if lpath.resolve() == out.resolve():
            raise _io.CommandError(f"--lengths {lpath} is the --out file; give another name")
    return out, lpath


def run(args):
    from . import triangulate_stream

    if triangulate_stream.is_many(args):  # globs of CSV/Parquet files: streamed pair by pair
        if not (math.isfinite(args.sigma_px) and args.sigma_px > 0):
            raise _io.CommandError(
                f"--sigma-px must be a positive pixel standard deviation, got {args.sigma_px}"
            )
        from flatport.calib import StereoRig

        return triangulate_stream.run_many(args, StereoRig.load(args.rig))
    from flatport.calib import StereoRig

    out, lpath = _check_args(args)
    kind = out.suffix.lower()
    rig = StereoRig.load(args.rig)
    ids_l, uv_l = read_observations(args.left)
    ids_r, uv_r = read_observations(args.right)
    pairs = read_pairs(args.pairs) if args.pairs else None
    index_r = {pid: i for i, pid in enumerate(ids_r)}
    both = [i for i, pid in enumerate(ids_l) if pid in index_r]
    ids = [ids_l[i] for i in both]
    uv_l = uv_l[both]
    uv_r = uv_r[[index_r[pid] for pid in ids]]
    if pairs is not None:
        known = {pid: i for i, pid in enumerate(ids)}
        for a, b, lineno in pairs:
            for pid in (a, b):
                if pid not in known:
                    raise ValueError(
                        f"{args.pairs} line {lineno}: id {pid!r} is not in both --left and --right"
                    )

    P, gap, el, er, ok, cov = _triangulate_chunks(rig, uv_l, uv_r, args)
    res = (P, gap, el, er, ok)
    outputs = _io.Outputs()
    outputs.add_stream(
        out, lambda f: (_write_points_ply if kind == ".ply" else _write_points_csv)(f, ids, res)
    )
    if pairs is not None:
        from flatport import reconstruct  # already loaded by the triangulation above

        ia = np.array([known[a] for a, _, _ in pairs], int)
        ib = np.array([known[b] for _, b, _ in pairs], int)
        L, sd, okL = reconstruct.segment_lengths(P[ia], P[ib], cov[ia], cov[ib])
        lengths = []
        for k, (a, b, _) in enumerate(pairs):
            lengths.append((a, b, float(L[k]), float(sd[k]), bool(okL[k] and ok[ia[k]] and ok[ib[k]])))
        outputs.add_stream(lpath, lambda f: _write_lengths(f, lengths))
    outputs.commit()
    n_ok = int(np.sum(ok))
    print(
        f"triangulate: {n_ok}/{len(ids)} valid points -> {out}"
        + (f" ({len(ids_l) - len(ids)} left ids not in the right file)" if len(ids) < len(ids_l) else "")
    )
    return 0
