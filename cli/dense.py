"""`flatport dense`: a depth map and a coloured point cloud from a stereo pair through flat ports, or of
every pair of two videos.

    flatport dense --rig rig.json --left L.png --right R.png --out cloud.ply [--depth depth.png]
                   [--depth-range 0.5 8] [--window N] [--min-confidence C] [--npz result.npz] [--quiet]
    flatport dense --rig rig.json --left L.mp4 --right R.mp4 --out DIR [--format ply png16 preview]
                   [--keyframe-every 10] [--coarse sgbm] [--scheduler local|ADDRESS]

Inputs
  --rig      the JSON written by `flatport calibrate-stereo` (calib.StereoRig, x_right = R x_left + t).
  --left, --right   the two images (any format OpenCV reads; grey or colour, one size, the rig's resolution).
  --depth-range     z_near z_far [m] in the left camera frame (z_near beyond the port).

Outputs (computed first, then each written to a temporary file and renamed: a failure writes nothing)
  --out cloud.ply   binary little-endian PLY of the valid pixels: x y z (float, left camera frame, metres),
                    red green blue (uchar, the left image's colour), confidence (float, ZNCC).
  --depth depth.png the depth map in colour with a colour bar [m] (needs matplotlib: flatport[plots]).
  --npz result.npz  depth (H, W) [m, NaN where no match] and confidence (H, W) as numpy arrays.

Videos: --left and --right a video file each (anything OpenCV's video I/O decodes, named .mp4, .mov, .avi,
.mkv, ...), folders of images or quoted globs, with one number of frames. --out names a new folder; each pair's files stream into a hidden
folder beside it that is renamed to --out once all pairs are done (a failure leaves no --out): per pair k
frame_k.ply, depth_k.png (16-bit, z = value x depth_scale_m of depth_scale.json), preview_k.png (colour-coded
depth), as --format picks (flatport.reconstruct.dense_sequence). Each pair starts from the previous one's
depth; a full search with its left-right check runs every --keyframe-every pairs and where the warm start
loses the surface. A progress bar with the pair rate goes to stderr. With --scheduler the sequence is cut into
runs of --keyframe-every pairs, each a Dask task that starts on a keyframe and warm-starts its own pairs, on a
LocalCluster ("local") or a dask.distributed scheduler's address (the workers must see the files): every
pair's files are those of the run without it, and a task retried after a worker died rewrites its files whole.
Progress goes to stderr (--quiet: none); one summary line to stdout.
"""

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import _inputs, _io

# The sweep's options the command line takes (--window, --min-confidence, --interpolation); one left out
# keeps dense_stereo's default (flatport.reconstruct.DenseOptions, defined there once; not imported here, so
# that building the parser of every command does not import the reconstruction).
OPTIONS = ("window", "min_confidence", "interpolation", "coarse")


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
    p.add_argument("--coarse", choices=("sweep", "sgbm"), help=f"the coarse search ({defaults})")
    p.add_argument(
        "--format",
        nargs="+",
        choices=("ply", "png16", "preview"),
        default=["ply"],
        help="files per pair of a video (default: ply)",
    )
    p.add_argument("--keyframe-every", type=int, default=10, help="full search every N pairs of a video")
    p.add_argument(
        "--scheduler",
        help="videos: run the pairs as Dask tasks, runs of --keyframe-every pairs each, on a dask.distributed "
        'scheduler ADDRESS (e.g. tcp://10.0.0.5:8786; the workers must see the files) or "local" (a '
        "LocalCluster on this machine)",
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
    from flatport.reconstruct import _dense_sequence

    _dense_sequence.write_ply_cloud(path, points, colors, confidence)


def read_ply_cloud(path):
    """(points (N, 3), colors (N, 3) uint8, confidence (N,)) of a cloud written by `write_ply_cloud`."""
    from flatport.reconstruct import _dense_sequence

    return _dense_sequence.read_ply_cloud(path)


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


VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".ts", ".mts", ".wmv")


def _is_sequence(args):
    """True when --left is a video file (by its suffix), a folder or a glob; anything else is one image."""
    path = Path(args.left)
    if path.is_dir() or any(c in args.left for c in "*?["):
        return True
    return path.suffix.lower() in VIDEO_SUFFIXES


def run(args):
    if _is_sequence(args):
        return run_sequence(args)
    if getattr(args, "scheduler", None):
        raise ValueError("--scheduler runs the pairs of videos (folders, globs); --left is one image")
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
    from flatport.reconstruct._dense_sequence import colors_of

    colors = colors_of(img_l)[res.valid]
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


def _bar(k, n, rate):
    done = int(30 * k / max(n, 1))
    return f"dense: [{'#' * done}{'.' * (30 - done)}] {k}/{n} pairs, {rate:.2f} pairs/s"


def run_sequence(args):
    """--left/--right videos (folders, globs): every pair into the new folder --out."""
    import os
    import shutil
    import time

    from flatport.calib import StereoRig

    from ._measure.frames import FrameSource

    out = Path(args.out)
    if out.exists():
        raise ValueError(f"--out {out}: already exists; with videos --out names a new folder")
    if not out.parent.is_dir():
        raise ValueError(f"--out {out}: its folder {out.parent} does not exist")
    if int(args.keyframe_every) < 1:
        raise ValueError(f"--keyframe-every must be >= 1, got {args.keyframe_every}")
    rig = StereoRig.load(args.rig)
    size = getattr(rig, "image_size", None)
    left, right = FrameSource(args.left, "--left", size), FrameSource(args.right, "--right", size)
    n = left.frame_count
    if right.frame_count != n:
        raise ValueError(
            f"--left has {n} frames but --right {right.frame_count}; pass the two videos of one take"
        )
    options = {name: getattr(args, name) for name in OPTIONS if getattr(args, name) is not None}
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    tmp.mkdir()
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, end="", flush=True))
    t0 = time.perf_counter()
    valid = []
    paths = [os.path.abspath(x) for x in (args.rig, args.left, args.right, tmp)]  # (a worker's own cwd)
    job = SequenceJob(
        *paths[:3], tuple(args.depth_range), paths[3], tuple(args.format), int(args.keyframe_every), options
    )
    try:
        if getattr(args, "scheduler", None):
            valid = _run_on_dask(
                job, n, args.scheduler, lambda k: say("\r" + _bar(k, n, k / (time.perf_counter() - t0)))
            )
        else:
            for k, v in enumerate(job.pairs(rig, left, right, 0, n), 1):
                valid.append(v)
                say("\r" + _bar(k, n, k / (time.perf_counter() - t0)))
        say("\n")
        for f in tmp.iterdir():  # temporary files of attempts that died (a retried task's): not results
            if f.name.startswith(".") and ".tmp" in f.name:
                f.unlink()
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    seconds = time.perf_counter() - t0
    print(
        f"dense: {n} pairs in {seconds:.1f} s ({n / seconds:.2f} pairs/s), median {np.median(valid):.0%} of "
        f"pixels valid -> {out}"
    )
    return 0


class SequenceJob(NamedTuple):
    """What every run of pairs of `flatport dense --left VIDEO` needs: the rig file, the two frame sources,
    the depth range, the folder the pairs' files go to, formats, keyframe rhythm, dense_stereo options."""

    rig: str
    left: str
    right: str
    depth_range: tuple
    out_dir: str
    formats: tuple
    keyframe_every: int
    options: dict

    def pairs(self, rig, left, right, start, stop):
        """Pairs start..stop-1 through reconstruct.dense_sequence (first_frame=start), their files into
        out_dir; yields each pair's valid share."""
        from flatport import reconstruct

        seq = reconstruct.dense_sequence(
            rig,
            (left.read(i) for i in range(start, stop)),
            (right.read(i) for i in range(start, stop)),
            self.depth_range,
            out_dir=self.out_dir,
            formats=self.formats,
            keyframe_every=self.keyframe_every,
            first_frame=start,
            **self.options,
        )
        for res in seq:
            yield float(res.valid.mean())


def run_pairs(job, start, stop):
    """One Dask task of `flatport dense --scheduler`: pairs start..stop-1 of the job (start a multiple of
    keyframe_every, so a keyframe: the files are those of the single-process run), read and written by the
    worker. Every file is written whole (a temporary file renamed), so a retried task rewrites the same
    files and a task that died leaves none half-written. Returns the pairs' valid shares."""
    from flatport.calib import StereoRig

    from ._measure.frames import FrameSource

    rig = StereoRig.load(job.rig)
    size = getattr(rig, "image_size", None)
    left, right = FrameSource(job.left, "--left", size), FrameSource(job.right, "--right", size)
    return list(job.pairs(rig, left, right, start, stop))


def runs_of(n, keyframe_every):
    """(start, stop) of the runs of pairs the sequence is cut into: keyframe_every pairs each, so that each
    starts on one of the single-process run's keyframes."""
    return [(a, min(n, a + keyframe_every)) for a in range(0, n, keyframe_every)]


RETRIES = 2  # times a run is tried again when it raises (a worker that dies is rescheduled by Dask itself)


def _run_on_dask(job, n, scheduler, progress):
    """The runs of `job` as Dask tasks on `scheduler` (reconstruct._dask.dask_client); the valid shares in
    pair order. progress(k): k pairs done."""
    from distributed import as_completed

    from flatport.reconstruct._dask import dask_client

    runs = runs_of(n, job.keyframe_every)
    done, shares = 0, {}
    with dask_client(scheduler) as client:
        futures = {
            client.submit(run_pairs, job, a, b, key=f"dense-run-{a}-{b}-{id(job)}", retries=RETRIES): a
            for a, b in runs
        }
        for fut in as_completed(futures):
            shares[futures[fut]] = fut.result()
            done += len(shares[futures[fut]])
            progress(done)
    return [v for a, _ in runs for v in shares[a]]
