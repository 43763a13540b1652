"""Input checking and packing of per-view observations into padded arrays for the solver."""

import numpy as np

import flatport
from flatport import validate_dist, validate_K

MIN_VIEWS = 1  # what the views determine is decided by their information (`_identify`), not counted
MIN_CORNERS = 6


def check_views(object_points, image_points, obj_name="object_points", img_name="image_points"):
    """Validate lists of (M_i, 3) board points and (M_i, 2) pixels; return them as float64 numpy lists."""
    if isinstance(object_points, np.ndarray) and object_points.ndim == 2:
        raise ValueError(f"{obj_name} must be a list with one (M, 3) array per view, got one (M, 3) array")
    objs, imgs = list(object_points), list(image_points)
    if len(objs) != len(imgs):
        raise ValueError(
            f"{obj_name} has {len(objs)} views but {img_name} has {len(imgs)}; give one array per view in both"
        )
    if len(objs) < MIN_VIEWS:
        raise ValueError(
            f"{obj_name}: no views given; give one (M, 3) array per view (20 or more views, with the board "
            "tilted up to 40 degrees and at several distances, determine the port well)"
        )
    out_o, out_i = [], []
    for i, (o, p) in enumerate(zip(objs, imgs, strict=True)):
        o = np.asarray(o, np.float64)
        p = np.asarray(p, np.float64)
        if o.ndim == 3 and o.shape[1] == 1:  # OpenCV's (M, 1, 3) layout
            o = o[:, 0]
        if p.ndim == 3 and p.shape[1] == 1:
            p = p[:, 0]
        if o.ndim != 2 or o.shape[1] != 3:
            raise ValueError(f"{obj_name}[{i}] must have shape (M, 3), got {o.shape}")
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"{img_name}[{i}] must have shape (M, 2), got {p.shape}")
        if len(o) != len(p):
            raise ValueError(
                f"view {i}: {obj_name}[{i}] has {len(o)} points but {img_name}[{i}] has {len(p)}; "
                "they must correspond row by row"
            )
        if len(o) < MIN_CORNERS:
            raise ValueError(f"view {i}: {len(o)} corners, at least {MIN_CORNERS} are needed per view")
        for name, a in ((obj_name, o), (img_name, p)):
            bad = ~np.all(np.isfinite(a), axis=1)
            if bad.any():
                raise ValueError(
                    f"{name}[{i}] has {int(bad.sum())} non-finite rows (first: row {int(np.argmax(bad))}); "
                    "drop corners that were not detected instead of marking them NaN"
                )
        out_o.append(o)
        out_i.append(p)
    return out_o, out_i


def check_intrinsics(K, dist, name="K", dist_name="dist"):
    try:
        K = np.asarray(validate_K(K))
    except (ValueError, TypeError) as err:
        raise ValueError(f"{name}: {err}") from err
    try:
        dist = np.asarray(validate_dist(dist))
    except (ValueError, TypeError) as err:
        raise ValueError(f"{dist_name}: {err}") from err
    return K, dist


def check_positive(value, name, hint, optional=True):
    """A finite number > 0 as a float (None passes when optional); ValueError naming `name` otherwise."""
    if value is None and optional:
        return None
    try:
        return flatport.checks.positive_float(value, name, hint)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number > 0 ({hint}), got {value!r}") from None


def check_ratios(ratio, nominal_ratio):
    """(ratio, start ratio) of a calibration call: `ratio` n_water / n_air checked (None: estimated) and the ratio
    the fit starts from, `ratio` if given, else `nominal_ratio` (checked, required)."""
    ratio = check_positive(ratio, "ratio", "n_water / n_air, e.g. 1.333; None estimates it")
    nominal_ratio = check_positive(nominal_ratio, "nominal_ratio", "e.g. 1.333", optional=False)
    return ratio, (ratio if ratio is not None else nominal_ratio)


def check_layers(layers):
    """layers -> (thicknesses (L,), ratios (L,)) numpy arrays."""
    thick, rats = [], []
    for i, layer in enumerate(layers):
        try:
            t, r = layer
        except (TypeError, ValueError) as err:
            raise ValueError(f"layers[{i}] must be a (thickness [m], ratio) pair, got {layer!r}") from err
        try:
            t = flatport.checks.positive_float(t, f"layers[{i}] thickness")
            r = flatport.checks.positive_float(r, f"layers[{i}] ratio")
        except (TypeError, ValueError):
            raise ValueError(f"layers[{i}] = {layer!r}: thickness and ratio must be finite and > 0") from None
        thick.append(t)
        rats.append(r)
    return np.asarray(thick, np.float64), np.asarray(rats, np.float64)


def bucket(n, quantum):
    """n rounded up to the next size of the series quantum * {1, 2, 3, ...} up to 8 quanta, then four sizes
    per doubling (8, 10, 12, 14, 16, 20, 24, 28, 32, ... quanta): padding adds at most 25 % (12.5 % on
    average) and data sets of similar size share one shape, so one compiled solver (loaded from the persistent
    compilation cache in a new process) serves them."""
    q = -(-int(n) // quantum)
    if q <= 8:
        return max(q, 1) * quantum
    step = 1 << (q.bit_length() - 3)  # a quarter of the largest power of two <= q
    return -(-q // step) * step * quantum


# Views and corners are padded up to these buckets (`bucket`) with zero-weight rows, so that scenes of similar
# size share one compiled solver. The damped step is solved frame by frame (`_blockjac.FrameSchur`), so a
# padded frame costs what a real one costs, no more.
VIEW_BUCKET = 4
CORNER_BUCKET = 8
# Up to this many views are not padded: a rig seen once (the lab's four cameras, one view each) padded to 4
# views paid 4x per LM step for zero-weight rows (warm call 9.05 -> 3.44 CPU s, same fit), and 1 and 2 add
# only two shapes.
UNPADDED_VIEWS = 2


def pad_views(objs, imgs):
    """Pad ragged views to (V_pad, M_pad, ...) arrays plus weights (V_pad, M_pad) (1 real, 0 padding)."""
    V = len(objs) if len(objs) <= UNPADDED_VIEWS else bucket(len(objs), VIEW_BUCKET)
    M = bucket(max(len(o) for o in objs), CORNER_BUCKET)
    obj = np.zeros((V, M, 3))
    img = np.zeros((V, M, 2))
    w = np.zeros((V, M))
    for v in range(V):
        o, p = objs[v % len(objs)], imgs[v % len(imgs)]
        obj[v, : len(o)] = o
        obj[v, len(o) :] = o[0]  # a real point, so padded rows project like the others (weight 0)
        img[v, : len(p)] = p
        if v < len(objs):
            w[v, : len(o)] = 1.0
    return obj, img, w
