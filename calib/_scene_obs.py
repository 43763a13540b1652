"""Tracks of scene features over a synchronised stereo sequence: the input of `refine_from_scene`, checked and
packed into the padded arrays its solver reads.

`SceneObservations` is a long table, one row per observation: the frame, the camera (0 left, 1 right), the
track id (one scene point) and the pixel (x right, y down, centre of the top-left pixel at (0, 0)).
"""

from typing import NamedTuple

import numpy as np

from ._problem import bucket

MIN_TRACK_OBSERVATIONS = 2  # a point needs two rays
MIN_FRAME_OBSERVATIONS = 6  # a frame's pose (6 dof) needs at least 3 points (6 scalars)
OBS_BUCKET = 256
POINT_BUCKET = 64
FRAME_BUCKET = 4


class SceneObservations(NamedTuple):
    """Observations of scene features, one row each: frame (N,) int (0, 1, ...), camera (N,) int (0 left,
    1 right), track (N,) int (any ids; one id, one scene point) and pixels (N, 2) [px]."""

    frame: np.ndarray
    camera: np.ndarray
    track: np.ndarray
    pixels: np.ndarray


def _ints(x, name, n):
    a = np.asarray(x)
    if a.shape != (n,) or not (np.issubdtype(a.dtype, np.integer) or a.dtype == bool):
        raise ValueError(
            f"observations.{name} must be ({n},) integers (one per observation), got {a.shape} {a.dtype}"
        )
    return a.astype(np.int64)


def check_observations(obs):
    """`SceneObservations` (also a dict or a 4-tuple) -> checked numpy arrays (frame, camera, track, pixels)
    and the sorted distinct track ids; ValueError naming the field and the fix."""
    if isinstance(obs, dict):
        try:
            obs = SceneObservations(*(obs[k] for k in SceneObservations._fields))
        except KeyError as err:
            raise ValueError(f"observations: missing {err}; give frame, camera, track, pixels") from None
    try:
        frame, camera, track, pixels = obs
    except (TypeError, ValueError):
        raise ValueError(
            "observations must be a calib.SceneObservations(frame, camera, track, pixels)"
        ) from None
    pixels = np.asarray(pixels, np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise ValueError(f"observations.pixels must have shape (N, 2), got {pixels.shape}")
    n = pixels.shape[0]
    frame, camera, track = (
        _ints(a, k, n) for a, k in ((frame, "frame"), (camera, "camera"), (track, "track"))
    )
    if n == 0:
        raise ValueError("observations: no observations given")
    if not np.all(np.isfinite(pixels)):
        raise ValueError("observations.pixels has non-finite rows; drop the features that were not found")
    if frame.min() < 0 or not np.isin(camera, (0, 1)).all():
        raise ValueError("observations: frames must be >= 0 and cameras 0 (left) or 1 (right)")
    key = (frame * 2 + camera) * (track.max() - track.min() + 1) + (track - track.min())
    if np.unique(key).size != n:
        raise ValueError(
            "observations: a track is observed twice in one image; keep one pixel per (frame, camera, track)"
        )
    ids, point = np.unique(track, return_inverse=True)
    per_track = np.bincount(point)
    if (per_track < MIN_TRACK_OBSERVATIONS).any():
        bad = ids[per_track < MIN_TRACK_OBSERVATIONS]
        raise ValueError(
            f"observations: {bad.size} track(s) seen once (first id {bad[0]}); a point needs two rays: drop them"
        )
    per_frame = np.bincount(frame)
    if (per_frame < MIN_FRAME_OBSERVATIONS).any():
        v = int(np.flatnonzero(per_frame < MIN_FRAME_OBSERVATIONS)[0])
        raise ValueError(
            f"observations: frame {v} has {per_frame[v]} observations, at least {MIN_FRAME_OBSERVATIONS} are "
            "needed to place it; renumber the frames without it"
        )
    return frame, camera, point, pixels, ids


class Packed(NamedTuple):
    """The observations padded for the solver: per camera, frame / point indices, pixels and weights
    (padding weight 0), and the index into the caller's rows (-1 padding); sizes V, P (real) and their
    padded V_pad, P_pad."""

    frame: tuple
    point: tuple
    pixels: tuple
    weights: tuple
    rows: tuple
    V: int
    P: int
    V_pad: int
    P_pad: int


def pack(frame, camera, point, pixels, n_points):
    """`Packed` arrays of checked observations (`check_observations`)."""
    V = int(frame.max()) + 1
    out = dict(frame=[], point=[], pixels=[], weights=[], rows=[])
    # both cameras padded to one size: their residuals are then computed by one vmapped projection
    n = bucket(max(np.bincount(camera, minlength=2).max(), 1), OBS_BUCKET)
    for c in (0, 1):
        idx = np.flatnonzero(camera == c)
        f = np.zeros(n, np.int32)
        p = np.zeros(n, np.int32)
        uv = np.zeros((n, 2))
        w = np.zeros(n)
        rows = np.full(n, -1)
        f[: idx.size], p[: idx.size], uv[: idx.size], w[: idx.size] = frame[idx], point[idx], pixels[idx], 1.0
        rows[: idx.size] = idx
        for k, a in zip(out, (f, p, uv, w, rows), strict=True):
            out[k].append(a)
    V_pad, P_pad = bucket(V, FRAME_BUCKET), bucket(n_points, POINT_BUCKET)
    return Packed(**{k: tuple(v) for k, v in out.items()}, V=V, P=n_points, V_pad=V_pad, P_pad=P_pad)


def kabsch(src, dst):
    """(R, t) minimising |R src + t - dst|^2 over the rows of src, dst (N, 3) (a proper rotation)."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs
