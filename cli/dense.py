"""`flatport dense`: a depth map and a coloured point cloud from a stereo pair through flat ports.

    flatport dense --rig rig.json --left L.png --right R.png --out cloud.ply [--depth depth.png]
                   [--depth-range 0.5 8] [--window N] [--min-confidence C] [--npz result.npz] [--quiet]

Inputs
  --rig      the JSON written by `flatport calibrate-stereo` (calib.StereoRig, x_right = R x_left + t).
  --left, --right   the two images (any format OpenCV reads; grey or colour, one size, the rig's resolution).
  --depth-range     z_near z_far [m] in the left camera frame (z_near beyond the port).

Outputs (computed first, then each written to a temporary file and renamed: a failure writes nothing)
  --out cloud.ply   binary little-endian PLY of the valid pixels: x y z (float, left camera frame, metres),
                    red green blue (uchar, the left image's colour), confidence (float, ZNCC).
  --depth depth.png the depth map in colour with a colour bar [m] (needs matplotlib: flatport[plots]).
  --npz result.npz  depth (H, W) [m, NaN where no match] and confidence (H, W) as numpy arrays.
Progress goes to stderr (--quiet: none); one summary line to stdout.
"""

import sys
from pathlib import Path

import numpy as np

from . import _inputs, _io

# The sweep's options the command line takes (--window, --min-confidence, --interpolation); one left out
# keeps dense_stereo's default (flatport.reconstruct.DenseOptions, defined there once; not imported here, so
# that building the parser of every command does not import the reconstruction).
OPTIONS = ("window", "min_confidence", "interpolation")


def add_parser(subparsers):
    p = _inputs.add_command(
        subparsers,
        "dense",
        "depth map and coloured point cloud from a stereo pair (exact refractive plane sweep)",
        __doc__,
    )
    _inputs.add_image_pair_arguments(p, "point cloud, .ply")
    p.add_argument("--depth", help="depth picture with colour bar, .png")
    p.add_argument("--npz", help="depth and confidence arrays, .npz")
    p.add_argument(
        "--depth-range", nargs=2, type=float, default=(0.5, 8.0), metavar=("NEAR", "FAR"), help="[m]"
    )
    defaults = "default: flatport.reconstruct.DenseOptions"
    p.add_argument("--window", type=int, help=f"ZNCC window side [px], odd ({defaults})")
    p.add_argument("--min-confidence", type=float, help=f"ZNCC a match needs ({defaults})")
    p.add_argument(
        "--interpolation",
        choices=("cubic", "bilinear"),
        help=f"how the last pass samples the right image between pixels ({defaults})",
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)
    return p


# ------------------------------------------------------------------ outputs


def atomic_outputs(writers):
    """writers: {path: write(tmp_path)}, written together (`_io.write_all`): temporary files renamed into place
    only when all succeeded."""
    _io.write_all(writers)


def write_ply_cloud(path, points, colors, confidence):
    """Binary little-endian PLY: x y z float32, red green blue uchar, confidence float32."""
    n = len(points)
    rec = np.zeros(
        n,
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"), ("c", "<f4")],
    )
    for k, name in enumerate("xyz"):
        rec[name] = points[:, k]
    for k, name in enumerate("rgb"):
        rec[name] = colors[:, k]
    rec["c"] = confidence
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment flatport dense, left camera frame, metres\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float confidence\nend_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def read_ply_cloud(path):
    """(points (N, 3), colors (N, 3) uint8, confidence (N,)) of a cloud written by `write_ply_cloud`."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    n = int(next(x for x in data[:end].decode().splitlines() if x.startswith("element vertex")).split()[2])
    dt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"), ("c", "<f4")]
    rec = np.frombuffer(data[end:], dtype=dt, count=n)
    return (
        np.stack([rec["x"], rec["y"], rec["z"]], -1).astype(np.float64),
        np.stack([rec["r"], rec["g"], rec["b"]], -1),
        rec["c"].astype(np.float64),
    )


def save_depth_picture(path, depth, depth_range=None, title="depth z [m], left camera frame"):
    """The depth map in colour (invalid pixels black) with a colour bar, as a PNG."""
    try:
        import matplotlib
    except ImportError:
        raise ValueError("--depth needs matplotlib (pip install 'flatport[plots]')") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = depth.shape
    finite = depth[np.isfinite(depth)]
    lo, hi = depth_range if depth_range else (0.0, 1.0)
    if finite.size:
        lo, hi = np.percentile(finite, [1, 99])
    cmap = matplotlib.colormaps["turbo"].with_extremes(bad="black")
    fig, ax = plt.subplots(figsize=(8, 8 * h / w * 0.92 + 0.4), dpi=max(100, w // 8))
    im = ax.imshow(np.ma.masked_invalid(depth), cmap=cmap, vmin=lo, vmax=hi)
    ax.set_axis_off()
    ax.set_title(title)
    fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, label="m")
    fig.savefig(path, format="png", bbox_inches="tight")
    plt.close(fig)


# ------------------------------------------------------------------ run


def load_pair(args):
    """(rig, left image, right image) of a CLI call; errors name the argument."""
    from flatport import opencv_adapter
    from flatport.calib import StereoRig

    rig = StereoRig.load(args.rig)
    images = []
    for name in ("left", "right"):
        path = Path(getattr(args, name))
        if not path.is_file():
            raise FileNotFoundError(f"--{name} {path}: no such file")
        img = opencv_adapter.read_image(path)
        images.append(img)
    return rig, images[0], images[1]


def _colors(image):
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    img = img.astype(np.uint8) if img.dtype != np.uint8 else img
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3]


def run(args):
    out = _io.check_output(args.out, "--out", (".ply",))
    outs = [out]
    if args.depth:
        outs.append(_io.check_output(args.depth, "--depth", (".png",)))
    if args.npz:
        outs.append(_io.check_output(args.npz, "--npz", (".npz",)))
    if len({p.resolve() for p in outs}) < len(outs):
        raise ValueError("--out, --depth and --npz must name different files")
    if args.depth:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError("--depth needs matplotlib (pip install 'flatport[plots]')") from None
    rig, img_l, img_r = load_pair(args)
    from flatport import reconstruct

    progress = None if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    res = reconstruct.dense_stereo(
        rig,
        img_l,
        img_r,
        tuple(args.depth_range),
        progress=progress,
        **{name: getattr(args, name) for name in OPTIONS if getattr(args, name) is not None},
    )
    colors = _colors(img_l)[res.valid]
    writers = {out: lambda p: write_ply_cloud(p, res.points, colors, res.confidence[res.valid])}
    if args.depth:
        writers[Path(args.depth)] = lambda p: save_depth_picture(p, res.depth, tuple(args.depth_range))
    if args.npz:
        writers[Path(args.npz)] = lambda p: np.savez_compressed(p, depth=res.depth, confidence=res.confidence)
    atomic_outputs(writers)
    finite = res.depth[res.valid]
    span = f", depth {finite.min():.3f}-{finite.max():.3f} m" if finite.size else ""
    print(f"dense: {int(res.valid.sum())}/{res.valid.size} pixels matched{span} -> {out}")
    return 0
