"""Dense depth over a video: `dense_sequence`, and the files it streams to disk.

Each pair runs `dense_stereo`; a pair after the first starts from the previous pair's depth, its valid region
grown by a pixel (`initial_depth`: the exact last pass alone, no coarse search, so no left-right check: the
last pass's confidence and range tests alone judge a warm start's pixels), except on keyframes: every `keyframe_every`-th
pair, and any pair whose warm start keeps less than KEYFRAME_SHARE of the last keyframe's valid pixels (the
scene moved more than the last pass's +-final_px reach), run the full search with its left-right check.

Files per pair k (written whole: a temporary file renamed into place), in `out_dir`:
- frame_{k:06d}.ply: binary little-endian PLY of the valid pixels, x y z float (left camera frame, metres),
  red green blue uchar (the left image's colour), confidence float (ZNCC);
- depth_{k:06d}.png: 16-bit depth, z = value * depth_scale_m (0: no depth), as depth-camera tools write; the
  scale in depth_scale.json (written first) with the frame convention;
- preview_{k:06d}.png: the depth colour-coded (turbo, near red... far blue over depth_range; black: none).
Frames: depth is z in the LEFT camera frame [m]; images (H, W) or (H, W, 3), one size, the rig's.
"""

import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
from scipy import ndimage

from flatport import atomic
from flatport import opencv_adapter as cvad
from flatport._typing import ArrayLike, PathLike, Real, StereoRigLike

from ._dense import DenseOptions, DenseStereo, dense_stereo

KEYFRAME_SHARE = 0.9  # a warm start keeping fewer valid pixels than this share of the keyframe's: redo it
FORMATS = ("ply", "png16", "preview")
PLY_DTYPE = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"), ("c", "<f4")]


def write_ply_cloud(path, points, colors, confidence):
    """Binary little-endian PLY: x y z float32, red green blue uchar, confidence float32."""
    n = len(points)
    rec = np.zeros(n, dtype=PLY_DTYPE)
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
    rec = np.frombuffer(data[end:], dtype=PLY_DTYPE, count=n)
    return (
        np.stack([rec["x"], rec["y"], rec["z"]], -1).astype(np.float64),
        np.stack([rec["r"], rec["g"], rec["b"]], -1),
        rec["c"].astype(np.float64),
    )


def colors_of(image):
    """uint8 RGB (H, W, 3) of a grey or colour image (16-bit: its upper byte)."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(np.rint(img * (255.0 if img.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3]


def depth_scale(depth_range):
    """Metres per unit of the 16-bit depth PNG: z_far fits in 65000 units, rounded down to 1-2-5 steps."""
    raw = float(depth_range[1]) / 65000.0
    e = 10.0 ** np.floor(np.log10(raw))
    return float(min((m * e for m in (1, 2, 5, 10) if m * e >= raw), default=10 * e))


def depth_png16(depth, scale):
    """uint16 (H, W): round(z / scale), 0 where no depth."""
    ok = np.isfinite(depth)
    return np.where(ok, np.clip(np.rint(np.where(ok, depth, 0.0) / scale), 1, 65535), 0).astype(np.uint16)


def depth_preview(depth, depth_range):
    """uint8 RGB (H, W, 3): the depth colour-coded over depth_range (near red, far blue), black where none."""
    z0, z1 = depth_range
    ok = np.isfinite(depth)
    t = np.clip((np.where(ok, depth, z1) - z0) / (z1 - z0), 0.0, 1.0)
    rgb = cvad.color_map(np.rint(255.0 * (1.0 - t)).astype(np.uint8))
    return np.where(ok[..., None], rgb, 0).astype(np.uint8)


def _write_whole(path, write):
    tmp = atomic.temporary_beside(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_pair_files(out_dir, k, res, image_left, depth_range, formats):
    """The files of pair k (module docstring) of result `res`; returns their paths."""
    out = Path(out_dir)
    paths = []
    if "ply" in formats:
        p = out / f"frame_{k:06d}.ply"
        colors = colors_of(image_left)[res.valid]
        _write_whole(p, lambda f: write_ply_cloud(f, res.points, colors, res.confidence[res.valid]))
        paths.append(p)
    if "png16" in formats:
        p = out / f"depth_{k:06d}.png"
        png = depth_png16(res.depth, depth_scale(depth_range))
        _write_whole(p, lambda f: cvad.write_image(f, png))
        paths.append(p)
    if "preview" in formats:
        p = out / f"preview_{k:06d}.png"
        rgb = depth_preview(res.depth, depth_range)
        _write_whole(p, lambda f: cvad.write_image(f, rgb))
        paths.append(p)
    return paths


def _grown(res):
    """The previous pair's depth as the next one's start, its valid region grown by one pixel (the nearest
    valid depth): without it the valid region could only shrink between keyframes."""
    ok = res.valid
    if not ok.any():
        return res.depth
    idx = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
    near = res.depth[tuple(idx)]
    return np.where(ndimage.binary_dilation(ok, np.ones((3, 3), bool)), near, np.nan)


def _frames(frames, name):
    """An iterator over the frames of a video path (through the adapter's VideoReader) or an iterable."""
    if isinstance(frames, (str, os.PathLike)):
        reader = cvad.VideoReader(frames)

        def read():
            try:
                for i in range(reader.frame_count):
                    yield reader.read(i)
            finally:
                reader.close()

        return read()
    try:
        return iter(frames)
    except TypeError:
        raise TypeError(
            f"{name} must be a video path or an iterable of images, got {type(frames).__name__}"
        ) from None


def dense_sequence(
    rig: StereoRigLike,
    left_frames: PathLike | Iterable[Real[ArrayLike, "H W *C"]],
    right_frames: PathLike | Iterable[Real[ArrayLike, "H W *C"]],
    depth_range: tuple[float, float],
    options: DenseOptions | None = None,
    *,
    out_dir: PathLike | None = None,
    formats: Sequence[str] = ("ply",),
    keyframe_every: int = 10,
    first_frame: int = 0,
    progress: Callable[[str], None] | None = None,
    **overrides: object,
) -> Iterator[DenseStereo]:
    """Dense depth of every pair of a stereo video, each pair starting from the previous one's depth.

    Args:
        rig, depth_range, options, **overrides: as `dense_stereo` (e.g. coarse="sgbm").
        left_frames, right_frames: video file paths (read through OpenCV) or iterables of images, pair by pair.
        out_dir: None, or an existing folder the pairs' files stream into (module docstring); formats: a
            subset of FORMATS ("ply", "png16", "preview").
        keyframe_every: a full search (coarse search and left-right check) every this many pairs, and
            whenever the warm start loses the surface (module docstring); 1: every pair.
        first_frame: the number k of the first pair (its files' names, the keyframe rhythm: pair k is a
            keyframe when k % keyframe_every == 0, and the first pair always is). A run of a longer sequence
            that starts at a multiple of keyframe_every gives every pair's result and files exactly as the
            whole sequence does (what `flatport dense --scheduler` runs per task).
        progress: None or a callable receiving one line of text per pair.
    Yields: a `DenseStereo` per pair; its info holds "frame" (k), "keyframe" (bool) and, with out_dir, "files".
    ValueError when one sequence ends before the other (after the pairs both had).
    """
    formats = tuple(formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ValueError(f"formats must be a subset of {FORMATS}, got {bad[0]!r}")
    keyframe_every = int(keyframe_every)
    if keyframe_every < 1:
        raise ValueError(
            f"keyframe_every must be >= 1 (1: a full search on every pair), got {keyframe_every}"
        )
    first_frame = int(first_frame)
    if first_frame < 0:
        raise ValueError(f"first_frame must be >= 0 (the number of the first pair), got {first_frame}")
    if out_dir is not None:
        if not Path(out_dir).is_dir():
            raise ValueError(f"out_dir {out_dir}: not a folder (create it first)")
        if "png16" in formats:
            doc = dict(
                depth_scale_m=depth_scale(depth_range),
                meaning="z [m] of the left camera frame = value * depth_scale_m; 0: no depth",
                depth_range_m=[float(z) for z in depth_range],
            )
            _write_whole(
                Path(out_dir) / "depth_scale.json", lambda f: Path(f).write_text(json.dumps(doc, indent=2))
            )
    say = progress or (lambda msg: None)
    lefts, rights = _frames(left_frames, "left_frames"), _frames(right_frames, "right_frames")
    prev, key_valid = None, None
    k = first_frame
    while True:
        a, b = next(lefts, None), next(rights, None)
        if a is None and b is None:
            return
        if a is None or b is None:
            short = "left_frames" if a is None else "right_frames"
            raise ValueError(
                f"{short} ended after {k - first_frame} frames but the other sequence goes on; pass pairs"
            )
        warm = prev is not None and k % keyframe_every != 0
        res = dense_stereo(
            rig, a, b, depth_range, options, initial_depth=_grown(prev) if warm else None, **overrides
        )
        if warm and res.valid.sum() < KEYFRAME_SHARE * key_valid:
            res = dense_stereo(rig, a, b, depth_range, options, **overrides)
            warm = False
        if not warm:
            key_valid = int(res.valid.sum())
        res.info.update(frame=k, keyframe=not warm)
        if out_dir is not None:
            res.info["files"] = write_pair_files(out_dir, k, res, a, depth_range, formats)
        say(f"dense: pair {k}: {res.valid.mean():.0%} valid, {'keyframe' if not warm else 'warm start'}")
        prev = res
        yield res
        k += 1
