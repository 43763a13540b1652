"""Input checking of a rig calibration, and its observations as one `CalibProblem`.

`frames` holds, per synchronised frame, the cameras that saw the board, each with its own corners. The problem
wants one set of board points per frame, row-matched in every camera: a frame's points are the union of its
cameras' points (rows equal in value are one corner), and a camera's weight is 0 on the corners it did not see
(and on every corner of a frame it missed).
"""

import dataclasses
from collections.abc import Mapping

import numpy as np

from ._calib_problem import CalibProblem
from ._identify import collinear_views
from ._problem import MIN_CORNERS, check_intrinsics, check_layers


@dataclasses.dataclass(frozen=True)
class RigInputs:
    """Checked inputs: camera names (the first is the reference), in-air K and dist per camera, the board points
    (M_v, 3) of each frame, per camera the pixels (M_v, 2) and seen masks (M_v,) per frame and the rows of the
    union its own corners are (None for a frame it missed), the start thicknesses and held ratios of each
    port's layers (one entry when shared)."""

    names: tuple
    Ks: tuple
    dists: tuple
    objs: list
    imgs: tuple
    seen: tuple
    rows: tuple
    thicknesses: tuple
    layer_ratios: tuple
    shared_port: bool

    @property
    def C(self):
        return len(self.names)

    def frames_of(self, camera):
        """Indices of the frames camera `camera` saw."""
        return [v for v, s in enumerate(self.seen[camera]) if s.any()]


def _as_rows(a, cols, what):
    a = np.asarray(a, np.float64)
    if a.ndim == 3 and a.shape[1] == 1:  # OpenCV's (M, 1, k) layout
        a = a[:, 0]
    if a.ndim != 2 or a.shape[1] != cols:
        raise ValueError(f"{what} must have shape (M, {cols}), got {a.shape}")
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        raise ValueError(
            f"{what} has {int(bad.sum())} non-finite rows (first: row {int(np.argmax(bad))}); drop corners "
            "that were not detected instead of marking them NaN"
        )
    return a


def _check_cameras(cameras):
    if not isinstance(cameras, Mapping) or len(cameras) == 0:
        raise ValueError(
            "cameras must be a non-empty dict mapping each camera's name to its in-air (K, dist), got "
            f"{type(cameras).__name__}"
        )
    names, Ks, dists = [], [], []
    for name, value in cameras.items():
        try:
            K, dist = value
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"cameras[{name!r}] must be a (K, dist) pair, got {type(value).__name__}"
            ) from err
        K, dist = check_intrinsics(K, dist, f"cameras[{name!r}] K", f"cameras[{name!r}] dist")
        names.append(name)
        Ks.append(K)
        dists.append(dist)
    return tuple(names), tuple(Ks), tuple(dists)


def _frame_union(v, frame, names):
    """Union of a frame's board points and, per camera, its pixels and seen mask on them."""
    objs, pix = {}, {}
    for name, obs in frame.items():
        where = f"frames[{v}][{name!r}]"
        try:
            o, p = obs
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where} must be an (object_points (M, 3), image_points (M, 2)) pair") from err
        o = _as_rows(o, 3, f"{where} object_points")
        p = _as_rows(p, 2, f"{where} image_points")
        if len(o) != len(p):
            raise ValueError(
                f"{where}: object_points has {len(o)} rows but image_points has {len(p)}; they must "
                "correspond row by row"
            )
        if len(o) < MIN_CORNERS:
            raise ValueError(
                f"{where}: {len(o)} corners, at least {MIN_CORNERS} are needed per camera and frame"
            )
        if len(np.unique(o, axis=0)) != len(o):
            raise ValueError(f"{where} object_points lists a board point twice; give each corner once")
        objs[name], pix[name] = o, p
    union, inverse = np.unique(np.concatenate(list(objs.values())), axis=0, return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    imgs, seen, rows, k = {}, {}, {}, 0
    for name, o in objs.items():
        rows[name] = inverse[k : k + len(o)]
        k += len(o)
        img = np.zeros((len(union), 2))
        img[rows[name]] = pix[name]
        mask = np.zeros(len(union), bool)
        mask[rows[name]] = True
        imgs[name], seen[name] = img, mask
    empty = (np.zeros((len(union), 2)), np.zeros(len(union), bool))
    return (
        union,
        [imgs.get(n, empty[0]) for n in names],
        [seen.get(n, empty[1]) for n in names],
        [rows.get(n) for n in names],
    )


def _check_frames(frames, names):
    if isinstance(frames, Mapping) or not hasattr(frames, "__len__") or len(frames) == 0:
        raise ValueError(
            "frames must be a non-empty list with one dict per synchronised frame, mapping the name of each "
            "camera that saw the board to its (object_points (M, 3), image_points (M, 2))"
        )
    known = set(names)
    objs, imgs, seen, rows = [], [[] for _ in names], [[] for _ in names], [[] for _ in names]
    for v, frame in enumerate(frames):
        if not isinstance(frame, Mapping):
            raise ValueError(f"frames[{v}] must be a dict camera name -> (object_points, image_points)")
        if len(frame) == 0:
            raise ValueError(f"frames[{v}] has no camera; drop the frames in which no camera saw the board")
        unknown = [n for n in frame if n not in known]
        if unknown:
            raise ValueError(
                f"frames[{v}] names camera {unknown[0]!r}, which is not in cameras (known: "
                f"{', '.join(map(str, names))})"
            )
        union, im, se, ro = _frame_union(v, frame, names)
        if collinear_views([union]):
            raise ValueError(
                f"frames[{v}]: the corners its cameras saw are collinear (all on one line), so the frame does "
                f"not fix the board's pose (the rotation about the line is free); drop frames[{v}] or replace "
                "it with a frame whose corners span a plane"
            )
        objs.append(union)
        for c in range(len(names)):
            imgs[c].append(im[c])
            seen[c].append(se[c])
            rows[c].append(ro[c])
    for c, name in enumerate(names):
        if not any(s.any() for s in seen[c]):
            raise ValueError(f"cameras[{name!r}] appears in no frame; drop it or add the frames it saw")
    return objs, tuple(imgs), tuple(seen), tuple(rows)


def _check_rig_layers(layers, names, shared_port):
    """(thicknesses, ratios) per port: one port when shared, else one per camera."""
    if isinstance(layers, Mapping):
        if shared_port:
            raise ValueError("layers: with shared_port=True give one sequence of (thickness, ratio) slabs")
        extra = [n for n in layers if n not in names]
        if extra:
            raise ValueError(f"layers names camera {extra[0]!r}, which is not in cameras")
        per = [check_layers(layers.get(n, ())) for n in names]
    else:
        per = [check_layers(layers)] * (1 if shared_port else len(names))
    return tuple(p[0] for p in per), tuple(p[1] for p in per)


def check_rig_inputs(cameras, frames, layers, shared_port):
    """Validate `calibrate_rig`'s inputs (ValueError naming the argument); return `RigInputs`."""
    names, Ks, dists = _check_cameras(cameras)
    objs, imgs, seen, rows = _check_frames(frames, names)
    thick, ratios = _check_rig_layers(layers, names, bool(shared_port))
    return RigInputs(names, Ks, dists, objs, imgs, seen, rows, thick, ratios, bool(shared_port))


def _pad_seen(seen, shape):
    out = np.zeros(shape)
    for v, s in enumerate(seen):
        out[v, : len(s)] = s
    return out


class RigProblem(CalibProblem):
    """A `CalibProblem` whose cameras each saw only some corners of some frames (weight 0 elsewhere)."""

    def __init__(self, inputs: RigInputs):
        lr = inputs.layer_ratios[0] if inputs.shared_port else inputs.layer_ratios
        super().__init__(
            inputs.objs, inputs.imgs, inputs.Ks, inputs.dists, lr, shared_port=inputs.shared_port
        )
        self.inputs = inputs
        # pad_views gave every real row weight 1 and the padding frames weight 0
        self.w = tuple(w * _pad_seen(s, w.shape) for w, s in zip(self.w, inputs.seen, strict=True))
