"""Inputs of the calibration commands: the board (--board/--square/--marker/--dictionary), image folders (every
format cv2.imread reads), in-air intrinsics (JSON, or OpenCV FileStorage YAML/XML), a known 3D target (a points
file plus per-view pixel files), and the per-view detection report."""

import json
from pathlib import Path

import numpy as np

BOARD_HELP = (
    "the target: COLSxROWS or chessboard:COLSxROWS (inner corners), charuco:COLSxROWS (squares; with --marker "
    "and --dictionary), acircles:COLSxROWS (asymmetric circle grid: circles per row x rows; --square is the row "
    "spacing, half the spacing along a row)"
)
_KIND_ALIASES = {"chessboard": "checkerboard", "checkerboard": "checkerboard", "charuco": "charuco"}
_KIND_ALIASES |= {"acircles": "acircles", "acircle": "acircles", "circles": "acircles"}
DEFAULT_DICTIONARY = "DICT_4X4_50"
MIN_POINTS = 6  # per view, as the calibration asks (calib's MIN_CORNERS)


def add_command(subparsers, name, help, doc):
    """A sub-command's parser: its one-line help, and its module docstring shown as written under --help."""
    import argparse

    return subparsers.add_parser(
        name, help=help, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )


def add_image_pair_arguments(p, out_help):
    """--rig, --left, --right and --out of the commands that read a stereo pair of images."""
    p.add_argument("--rig", required=True, help="rig JSON from `flatport calibrate-stereo`")
    p.add_argument("--left", required=True, help="left image")
    p.add_argument("--right", required=True, help="right image")
    p.add_argument("--out", required=True, help=out_help)


def add_board_arguments(p):
    p.add_argument("--board", help=BOARD_HELP)
    p.add_argument("--square", type=float, help="square size (acircles: row spacing) [m]")
    p.add_argument("--marker", type=float, help="ChArUco marker side [m] (acircles: circle diameter)")
    p.add_argument("--dictionary", help=f"ChArUco's ArUco dictionary (default {DEFAULT_DICTIONARY})")
    p.add_argument(
        "--roi",
        metavar="X,Y,W,H",
        help="search the board only in this region of every image [px] (e.g. below a tank's water line)",
    )


def roi_from_args(args):
    """--roi "x,y,w,h" as the detection's roi (None if not given); ValueError naming the form."""
    from flatport.calib._detect import check_roi

    text = getattr(args, "roi", None)
    if text is None:
        return None
    try:
        return check_roi([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(
            f"--roi {text!r}: give X,Y,W,H in whole pixels (the region's top-left corner and size, W and H "
            ">= 16), e.g. 0,400,1280,560"
        ) from None


def board_from_args(args):
    """A data_synth.BoardSpec from --board, --square, --marker, --dictionary (ValueError naming the option)."""
    from flatport.data_synth import BoardSpec

    if not args.board:
        raise ValueError(
            "--images needs --board (e.g. 9x6, charuco:5x7 or acircles:4x11) and --square METRES"
        )
    kind, _, size = args.board.lower().rpartition(":")
    kind = kind or "chessboard"
    if kind not in _KIND_ALIASES:
        raise ValueError(
            f"--board {args.board!r}: unknown kind {kind!r}; use chessboard, charuco or acircles"
        )
    kind = _KIND_ALIASES[kind]
    try:
        cols, rows = (int(v) for v in size.split("x"))
    except ValueError as err:
        raise ValueError(
            f"--board {args.board!r}: expected [KIND:]COLSxROWS, e.g. 9x6 or charuco:5x7"
        ) from err
    if args.square is None:
        raise ValueError(f"--board {args.board}: give --square METRES (the printed square size)")
    marker, dictionary = getattr(args, "marker", None), getattr(args, "dictionary", None)
    if kind == "charuco":
        if marker is None:
            raise ValueError("--board charuco: give --marker METRES (the ArUco marker's side)")
        dictionary = dictionary or DEFAULT_DICTIONARY
    elif dictionary is not None or (kind == "checkerboard" and marker is not None):
        raise ValueError(f"--marker/--dictionary do not apply to a {kind} board")
    try:
        spec = BoardSpec(kind, cols, rows, args.square, marker, dictionary)
        if kind == "charuco":
            from flatport import opencv_adapter

            opencv_adapter.charuco_board(cols, rows, args.square, marker, dictionary)  # checks the dictionary
    except ValueError as err:
        raise ValueError(f"--board {args.board}: {err}") from err
    return spec


def image_files(folder, option="--images"):
    """Sorted files in `folder` that OpenCV can decode (by content), and the other files' names."""
    from flatport import opencv_adapter

    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{option} {folder}: not a folder")
    files = sorted(f for f in folder.iterdir() if f.is_file() and not f.name.startswith("."))
    images = [f for f in files if opencv_adapter.can_read_image(f)]
    others = [f.name for f in files if f not in images]
    if not images:
        listed = f" (it holds {len(files)} other files: {', '.join(others[:5])}{' ...' if len(others) > 5 else ''})"
        raise ValueError(
            f"{option} {folder}: no images OpenCV can read{listed if files else ' (it is empty)'}; "
            "png, jpg, bmp, tif, pgm and the other cv2.imread formats are accepted"
        )
    return images, others


def detect_folder(folder, board, say, option="--images", roi=None, partial=False):
    """Detect `board` in every image of `folder` (in the region `roi`; `partial`: chessboards partly in view,
    for one camera: `calib.detect_views`). Returns (detections (one per image file, in name order),
    {name: path}, names of non-image files). Views whose image size differs from the first are not used."""
    from flatport import calib, opencv_adapter

    files, others = image_files(folder, option)
    if others:
        say(
            f"{len(others)} file(s) in {folder} are not images OpenCV reads, ignored: {', '.join(others[:5])}"
        )

    dets = calib.detect_views(
        [lambda f=f: opencv_adapter.read_image_gray(f) for f in files], board, [f.name for f in files], say,
        roi=roi, partial=partial,
    )  # fmt: skip
    size0 = dets[0].image_size
    out = []
    for d in dets:
        if d.image_size != size0:
            w, h = d.image_size
            d = calib.ViewDetection(d.name, False, f"image size {w}x{h} differs from the first image's "
                                    f"{size0[0]}x{size0[1]}", image_size=d.image_size)  # fmt: skip
        out.append(d)
    return out, {f.name: f for f in files}, others


def used(detections):
    """(object_points list, image_points list, names) of the found views."""
    found = [d for d in detections if d.found]
    return [d.object_points for d in found], [d.image_points for d in found], [d.name for d in found]


def report_dict(detections, others=()):
    found = [d for d in detections if d.found]
    return dict(
        views=[d.to_dict() for d in detections],
        n_views=len(detections),
        n_found=len(found),
        ignored_files=list(others),
    )


# ------------------------------------------------------------------ intrinsics


def checked_intrinsics(K, dist, where):
    """(K (3, 3), dist (n,)) as float64 numpy, refused when read if they cannot be right (not numbers, not 3x3,
    NaN, fx <= 0, a dist of another length); the message starts with `where` (the option and file)."""
    from flatport import checks, validate_dist, validate_K

    try:
        K = np.asarray(validate_K(checks.real_numpy(K, "K")))
        d = checks.real_numpy(dist, "dist").reshape(-1)
        validate_dist(d)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from None
    return K, d


_K_KEYS = ("K", "camera_matrix", "cameraMatrix", "M", "intrinsic_matrix")
_D_KEYS = ("dist", "distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "distortion")


def _first(doc, keys, suffix=""):
    for k in keys:
        if k + suffix in doc:
            return doc[k + suffix]
    return None


def read_intrinsics(path, stereo=False, option="--intrinsics"):
    """In-air intrinsics from a JSON ({K, dist} or {K1, dist1, K2, dist2}) or an OpenCV FileStorage YAML/XML
    (camera_matrix + distortion_coefficients, as OpenCV's calibration sample and `flatport calibrate-in-air`
    write them; K/dist, M1/D1 ... also accepted). Returns dict(K, dist, image_size) (mono; image_size None if
    the file has no image_width/image_height) or dict(K1, dist1, K2, dist2) (stereo)."""
    from flatport import opencv_adapter

    if path is None:
        raise ValueError(f"{option} FILE is required (in-air K and dist: JSON, or OpenCV YAML/XML)")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{option} {path}: no such file")
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{option} {path}: not valid JSON ({err})") from err
    else:
        try:
            doc = opencv_adapter.read_yaml(path)
        except ValueError as err:
            raise ValueError(f"{option} {path}: {err}") from err
    if not isinstance(doc, dict):
        raise ValueError(f"{option} {path}: expected a mapping with the camera matrix and distortion")

    def pick(suffix, alt_suffix):
        K = _first(doc, _K_KEYS, suffix)
        if K is None and alt_suffix:
            K = _first(doc, ("M",), alt_suffix)
        d = _first(doc, _D_KEYS, suffix)
        if d is None and alt_suffix:
            d = _first(doc, ("D",), alt_suffix)
        if K is None:
            raise ValueError(
                f"{option} {path}: no camera matrix{' ' + suffix if suffix else ''} (looked for "
                f"{', '.join(k + suffix for k in _K_KEYS)})"
            )
        return checked_intrinsics(K, [] if d is None else d, f"{option} {path}")

    if stereo:
        K1, d1 = pick("1", "1")
        K2, d2 = pick("2", "2")
        return dict(K1=K1, dist1=d1, K2=K2, dist2=d2)
    K, d = pick("", "")
    w, h = doc.get("image_width"), doc.get("image_height")
    if w is None and "image_size" in doc:
        w, h = np.asarray(doc["image_size"]).reshape(-1)[:2]
    size = None if w is None or h is None else (int(w), int(h))
    return dict(K=K, dist=d, image_size=size)


def nominal_intrinsics(args, image_size):
    """K from --focal-px (principal point at the image centre, no distortion), for underwater-only images."""
    if not args.refine_intrinsics:
        raise ValueError("--focal-px needs --refine-intrinsics (a nominal K must be refined)")
    if image_size is None:
        raise ValueError("--focal-px needs --images (the principal point starts at the image centre)")
    if not args.focal_px > 0:
        raise ValueError(f"--focal-px must be > 0, got {args.focal_px}")
    w, h = image_size
    K = np.array([[args.focal_px, 0.0, (w - 1) / 2.0], [0.0, args.focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return dict(K=K, dist=np.zeros(5), image_size=None)


# ------------------------------------------------------------------ a known 3D target


def _numbers(path, option):
    """Rows of numbers from a text/CSV file (comma or whitespace separated; '#' comments and one header line
    allowed; 'nan' allowed) or a JSON list of rows."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{option} {path}: no such file")
    if path.suffix.lower() == ".json":
        try:
            return np.asarray(json.loads(path.read_text()), np.float64)
        except (json.JSONDecodeError, ValueError, TypeError) as err:
            raise ValueError(f"{option} {path}: expected a JSON list of numeric rows ({err})") from err
    rows = []
    for k, line in enumerate(path.read_text().splitlines()):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            rows.append([float(v) for v in line.replace(",", " ").split()])
        except ValueError as err:
            if not rows and k == 0:
                continue  # a header
            raise ValueError(f"{option} {path}, line {k + 1}: not numbers: {line!r}") from err
    if not rows or len({len(r) for r in rows}) != 1:
        raise ValueError(f"{option} {path}: expected rows of the same number of values")
    return np.asarray(rows, np.float64)


def target_points(points_path, option="--target"):
    """(ids (N,) int, points (N, 3) [m]) of a target file: rows "x y z" (ids 0..N-1) or "id x y z"."""
    pts = _numbers(points_path, option)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ValueError(
            f"{option} {points_path}: rows must be 'x y z' or 'id x y z', got {pts.shape[-1]} values"
        )
    ids = pts[:, 0].astype(np.int64) if pts.shape[1] == 4 else np.arange(len(pts))
    if len(set(ids.tolist())) != len(ids):
        raise ValueError(f"{option} {points_path}: point ids must be unique")
    return ids, pts[:, -3:]


def read_target(points_path, pixel_paths):
    """A known 3D target: `points_path` rows "x y z" or "id x y z" [m]; each pixel file rows "u v" (one per
    target point, in its order; nan for unseen) or "id u v". Returns (objs, imgs, names, detections)."""
    from flatport import calib

    ids, xyz = target_points(points_path)
    index = {int(i): k for k, i in enumerate(ids)}
    paths = []
    for p in pixel_paths:
        p = Path(p)
        paths += (
            sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith("."))
            if p.is_dir()
            else [p]
        )
    if not paths:
        raise ValueError("--pixels: no pixel files given (one file per view: 'u v' or 'id u v' rows)")
    dets = []
    for f in paths:
        uv = _numbers(f, "--pixels")
        if uv.shape[1] == 3:
            try:
                rows = np.array([index[int(i)] for i in uv[:, 0]])
            except KeyError as err:
                raise ValueError(f"--pixels {f}: id {err} is not in --target {points_path}") from err
            uv = uv[:, 1:]
        elif uv.shape[1] == 2 and len(uv) == len(xyz):
            rows = np.arange(len(xyz))
        else:
            raise ValueError(
                f"--pixels {f}: rows must be 'id u v', or 'u v' with one row per target point ({len(xyz)})"
            )
        seen = np.all(np.isfinite(uv), axis=1)
        rows, uv = rows[seen], uv[seen]
        if len(rows) < MIN_POINTS:
            dets.append(calib.ViewDetection(f.name, False, f"only {len(rows)} points with finite pixels"))
            continue
        note = f"partial: {len(rows)} of {len(xyz)} points" if len(rows) < len(xyz) else ""
        dets.append(calib.ViewDetection(f.name, True, "", xyz[rows], uv, ids[rows], None, note))
    objs, imgs, names = used(dets)
    return objs, imgs, names, dets
