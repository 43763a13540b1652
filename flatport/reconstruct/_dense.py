"""Dense stereo through flat ports: a coarse-to-fine plane sweep in the exact refractive geometry.

No rectification: rectifying assumes pinholes, and behind flat ports the match of a left pixel lies on a curve
(`epipolar_curve`). Every hypothesis is instead a depth on the left pixel's exact water ray, seen where the
right camera's exact projection puts it; the final depth is that hypothesis itself, so it comes from the exact
model by construction.

1. Pyramid of 2 x 2 means, coarsest level chosen so that the depth range spans at most MAX_SWEEP pixels of
   the right image there.
2. Coarsest level: fronto-parallel sweep over inverse depth (steps of at most one right pixel), windowed ZNCC
   cost, semi-global aggregation (4 paths), winner with a uniqueness test, and a left-right check against the
   same sweep from the right camera.
3. Each finer level: a local search of +-SEARCH_PX pixels around the (median-smoothed) upsampled estimate;
   the windows follow that surface (each pixel of a window is warped at its own depth), so slanted surfaces
   keep matching.
4. Finest level: a last pass at 1/subsample pixel steps, then a parabola through the best cost and its
   neighbours (sub-hypothesis refinement).

Frames: depth is z of the point in the LEFT camera frame [m]; points (M, 3) in the left frame; images (H, W),
pixel (u, v) = (column, row) with the centre of the top-left pixel at (0, 0). The rig: .left, .right, .R, .t
(x_right = R x_left + t), optionally .image_size (W, H).
"""

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from ._dense_cost import INVALID_COST, backproject, right_pixels, sgm, winner, zncc_costs
from ._epipolar import _check_depth_range, _rig_parts

MAX_SWEEP = 128  # hypotheses of the coarsest sweep at most (about one per right pixel)
SEARCH_PX = 3  # half-width of the local search on the intermediate levels [level px]
BATCH_PIXELS = 1 << 20  # hypotheses x pixels evaluated per kernel call (memory, and both cores busy)


class DenseStereo(NamedTuple):
    """depth (H, W) z in the left camera frame [m], NaN where no match; confidence (H, W) in [0, 1] (the
    ZNCC of the match window, 0 where invalid); points (M, 3) left frame [m] of the valid pixels in
    row-major order; valid (H, W) bool; info: levels, hypotheses and seconds per stage."""

    depth: np.ndarray
    confidence: np.ndarray
    points: np.ndarray
    valid: np.ndarray
    info: dict


# ------------------------------------------------------------------ input checks


def _grey(image, name):
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = img[..., :3].mean(axis=2)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim != 2:
        raise ValueError(f"{name} must be a grey (H, W) or colour (H, W, 3) image, got shape {img.shape}")
    if img.dtype.kind not in "uif":
        raise TypeError(f"{name} must hold numbers, got dtype {img.dtype}")
    scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype, 1.0)
    img = img.astype(np.float64) / scale
    if not np.all(np.isfinite(img)):
        raise ValueError(f"{name} has non-finite values")
    if min(img.shape) < 8:
        raise ValueError(f"{name} is too small ({img.shape}); dense stereo needs at least 8 x 8 pixels")
    return (img - 0.5).astype(np.float32)


def check_images_match_rig(rig, shape_left, shape_right):
    """ValueError unless both images have one size (H, W) that fits the rig: the rig's image_size if it has
    one, else both principal points in the middle half of the image."""
    if tuple(shape_left[:2]) != tuple(shape_right[:2]):
        raise ValueError(
            f"image_left is {shape_left[1]}x{shape_left[0]} but image_right is {shape_right[1]}x"
            f"{shape_right[0]} (W x H); the pair must be two images of one size"
        )
    h, w = shape_left[:2]
    size = getattr(rig, "image_size", None)
    if size is not None and tuple(int(s) for s in size) != (w, h):
        raise ValueError(f"the images are {w}x{h} but the rig was calibrated for {size[0]}x{size[1]} (W x H)")
    for name, cam in (("left", rig.left), ("right", rig.right)):
        cx, cy = float(cam.K[0, 2]), float(cam.K[1, 2])
        if not (0.25 * w <= cx <= 0.75 * w and 0.25 * h <= cy <= 0.75 * h):
            raise ValueError(
                f"the rig does not match the {w}x{h} images: the {name} camera's principal point "
                f"({cx:.1f}, {cy:.1f}) is not near their centre; use the rig calibrated at this resolution"
            )


def _border_pixels(w, h, n=16):
    s = np.linspace(0, 1, n)
    u, v = (w - 1) * s, (h - 1) * s
    return np.concatenate(
        [np.c_[u, 0 * u], np.c_[u, 0 * u + h - 1], np.c_[0 * v, v], np.c_[0 * v + w - 1, v]]
    )


def check_depth_range_side(camera, image_size, depth_range):
    """ValueError unless depth_range lies beyond the left port over the whole image (z of the port's last
    interface on the image's rays); returns (z_near, z_far)."""
    z0, z1 = _check_depth_range(depth_range)
    w, h = image_size
    o, _, ok = backproject(camera, _border_pixels(w, h))
    z_port = float(np.max(np.where(ok, o[:, 2], -np.inf)))
    if not np.isfinite(z_port):
        raise ValueError("no ray of the left camera crosses its port; check the rig")
    if z0 <= z_port:
        raise ValueError(
            f"depth_range {depth_range!r} starts on the camera side of the left port (the port reaches "
            f"z = {z_port:.4f} m over the image); use z_near > {z_port:.4f} m"
        )
    return z0, z1


# ------------------------------------------------------------------ pyramid and rays


def _pyramid(img, levels):
    out = [img]
    for _ in range(levels):
        a = out[-1]
        h, w = a.shape[0] // 2, a.shape[1] // 2
        out.append(a[: 2 * h, : 2 * w].reshape(h, 2, w, 2).mean(axis=(1, 3)))
    return out


def _level_rays(camera, shape, scale):
    """Water rays (H, W, 3) origins and directions of the level's pixels, and valid (H, W)."""
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([uu.ravel(), vv.ravel()], -1) * scale + (scale - 1) / 2.0
    o, d, ok = backproject(camera, pix)
    o = np.where(ok[:, None], o, 0.0).reshape(h, w, 3)
    d = np.where(ok[:, None], d, [0.0, 0.0, 1.0]).reshape(h, w, 3)
    return o, d, ok.reshape(h, w)


def _sweep_span(rig_parts, image_size, w_lo, w_hi):
    """Largest right-image distance [full px] between the ends of an epipolar curve over the inverse-depth
    range, over a grid of left pixels."""
    left, right, R, t = rig_parts
    w, h = image_size
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    o, d, ok = backproject(left, np.c_[gu.ravel(), gv.ravel()])
    ends = [right_pixels(right, R, t, o, d, np.full(o.shape[0], x)) for x in (w_lo, w_hi)]
    span = np.linalg.norm(ends[1] - ends[0], axis=-1)
    span = span[ok & np.isfinite(span)]
    if span.size == 0:
        raise ValueError("no left pixel's epipolar curve is seen by the right camera over depth_range")
    return float(np.max(span))


class _View(NamedTuple):
    """One camera as the reference of a sweep: itself, the other camera, other_from_this (R, t)."""

    ref: object
    other: object
    R: jax.Array
    t: jax.Array


def _costs(view, rays, w, left_img, right_img, scale, window):
    """Costs (K, H, W) numpy float32 of hypotheses w (K, H, W), in batches of about BATCH_PIXELS."""
    o, d = (jnp.asarray(a) for a in rays)
    n = max(1, BATCH_PIXELS // (w.shape[1] * w.shape[2]))
    out = []
    for k in range(0, w.shape[0], n):
        wk = w[k : k + n]
        if wk.shape[0] < n:  # keep one compiled shape per level
            wk = np.concatenate([wk, np.repeat(wk[-1:], n - wk.shape[0], 0)])
        c = zncc_costs(
            view.other, view.R, view.t, o, d, jnp.asarray(wk), left_img, right_img, float(scale), window
        )
        out.append(np.asarray(c))
    return np.concatenate(out)[: w.shape[0]]


def _sweep(view, rays, ok_rays, imgs, scale, w_lo, dw, n_hyp, window, p1, p2, uniqueness):
    """Coarse sweep: inverse depth (H, W) and valid (H, W) from SGM-aggregated fronto-parallel costs."""
    h, w = ok_rays.shape
    hyp = w_lo + dw * np.arange(n_hyp)
    C = _costs(view, rays, np.broadcast_to(hyp[:, None, None], (n_hyp, h, w)), *imgs, scale, window)
    S = np.asarray(sgm(jnp.asarray(C), p1, p2))
    k, frac, unique, interior, _ = winner(S, uniqueness)
    raw = np.take_along_axis(C, k[None], 0)[0]
    ok = unique & interior & (raw < INVALID_COST) & ok_rays
    return w_lo + dw * (k + frac), ok


def _lr_consistent(views, rays, inv, shapes, scale, tol_px):
    """Left pixels whose sweep point, seen from the right camera, leads back (through the right sweep's
    depth at the nearest right pixel) to within tol_px [level px] of themselves."""
    (vl, vr), (rays_l, rays_r), (inv_l, inv_r), (h, w) = views, rays, inv, shapes
    uv = right_pixels(vl.other, vl.R, vl.t, rays_l[0], rays_l[1], inv_l)
    q = np.rint((uv + 0.5) / scale - 0.5)
    inside = np.all(np.isfinite(q), -1) & (q[..., 0] >= 0) & (q[..., 0] < w) & (q[..., 1] >= 0)
    inside &= q[..., 1] < h
    qi = np.where(inside[..., None], q, 0).astype(int)
    w_r = inv_r[qi[..., 1], qi[..., 0]]
    o_r, d_r = (a[qi[..., 1], qi[..., 0]] for a in rays_r)
    back = right_pixels(vr.other, vr.R, vr.t, o_r, d_r, w_r)
    vv, uu = np.mgrid[0:h, 0:w]
    err = np.hypot((back[..., 0] + 0.5) / scale - 0.5 - uu, (back[..., 1] + 0.5) / scale - 0.5 - vv)
    return inside & np.isfinite(err) & (err <= tol_px)


def _fill(inv, ok):
    """Invalid entries replaced by the nearest valid one (the finer levels need a centre everywhere)."""
    if not ok.any():
        return inv
    idx = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
    return inv[tuple(idx)]


def _upsample(a, shape, order):
    """Level l+1 map (h, w) onto level l (shape): pixel u of level l sits at (u + 0.5) / 2 - 0.5 above."""
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    coords = np.stack([(vv + 0.5) / 2 - 0.5, (uu + 0.5) / 2 - 0.5])
    return ndimage.map_coordinates(a.astype(np.float64), coords, order=order, mode="nearest")


def _step_per_px(view, rays, inv, scale):
    """Inverse-depth step (H, W) that moves each pixel's right match by one level pixel."""
    eps = 1e-4 * inv
    a = right_pixels(view.other, view.R, view.t, rays[0], rays[1], inv)
    b = right_pixels(view.other, view.R, view.t, rays[0], rays[1], inv + eps)
    g = np.linalg.norm(b - a, axis=-1) / (eps * scale)
    fallback = np.nanmedian(g) if np.any(np.isfinite(g)) else 1.0
    return 1.0 / np.where(np.isfinite(g) & (g > 0), g, fallback)


def _local(view, rays, imgs, scale, centre, step, offsets, window):
    """Best offset of a local search: inverse depth (H, W), its cost, and interior (best not at an end)."""
    w = centre[None] + offsets[:, None, None] * step[None]
    C = _costs(view, rays, w, *imgs, scale, window)
    k, frac, _, interior, cost = winner(C)
    dk = offsets[1] - offsets[0]
    return centre + (offsets[k] + dk * frac) * step, cost, interior


def _right_depth_range(vl, image_size, z0, z1):
    """Depth range in the right camera's frame covering the left one's over the image."""
    w, h = image_size
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    o, d, ok = backproject(vl.ref, np.c_[gu.ravel(), gv.ravel()])
    o, d = o[ok], d[ok]
    zs = []
    for z in (z0, z1):
        X = o + ((z - o[:, 2]) / d[:, 2])[:, None] * d
        zs.append((X @ np.asarray(vl.R).T + np.asarray(vl.t))[:, 2])
    zs = np.concatenate(zs)
    return max(float(zs.min()), 0.5 * z0), float(zs.max())


def dense_stereo(
    rig,
    image_left,
    image_right,
    depth_range,
    *,
    window=9,
    levels=None,
    min_confidence=0.5,
    uniqueness=0.02,
    lr_check_px=1.0,
    subsample=4,
    final_px=1.5,
    p1=0.1,
    p2=0.8,
    progress=None,
):
    """Depth of every left pixel from a rectification-free plane sweep in the exact refractive geometry.

    Args:
        rig: .left, .right (RefractiveCamera), .R, .t (x_right = R x_left + t), optionally .image_size.
        image_left, image_right: (H, W) grey or (H, W, 3) colour images of one size (uint8, uint16 or float).
        depth_range: (z_near, z_far) [m], z in the left camera frame; z_near beyond the left port.
        window: odd side of the ZNCC window [px]. levels: pyramid levels below full resolution (None: the
            fewest that bring the coarsest sweep to <= MAX_SWEEP hypotheses). min_confidence: ZNCC a match
            needs. uniqueness: margin of the coarse winner over any hypothesis beyond its neighbours.
            lr_check_px: left-right tolerance of the coarse sweep [coarse px] (None: no check). subsample:
            steps per pixel of the last pass, which searches +-final_px [px] about the upsampled estimate. p1, p2: SGM penalties (cost units: 1 - ZNCC).
        progress: None or a callable receiving one line of text per stage.
    Returns: `DenseStereo`.
    """
    t_start = time.perf_counter()
    say = progress or (lambda msg: None)
    left, right, R, t = parts = _rig_parts(rig)
    img_l, img_r = _grey(image_left, "image_left"), _grey(image_right, "image_right")
    check_images_match_rig(rig, img_l.shape, img_r.shape)
    h, w = img_l.shape
    z0, z1 = check_depth_range_side(left, (w, h), depth_range)
    window = int(window)
    if window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd number of pixels >= 3, got {window!r}")
    if int(subsample) < 1:
        raise ValueError(f"subsample must be >= 1, got {subsample!r}")
    w_lo, w_hi = 1.0 / z1, 1.0 / z0
    span = _sweep_span(parts, (w, h), w_lo, w_hi)
    if levels is None:
        levels = max(0, int(np.ceil(np.log2(span / MAX_SWEEP))))
        while levels > 0 and min(h, w) >> levels < 4 * window:
            levels -= 1
    levels = int(levels)
    vl = _View(left, right, jnp.asarray(R), jnp.asarray(t))
    vr = _View(right, left, jnp.asarray(R).T, -jnp.asarray(R).T @ jnp.asarray(t))
    pyr_l, pyr_r = _pyramid(img_l, levels), _pyramid(img_r, levels)
    info = {"levels": levels, "span_px": span, "seconds": {}}
    top = levels
    scale = 2.0**top
    shape = pyr_l[top].shape
    n_hyp = int(np.ceil(1.1 * span / scale)) + 2  # 10 % spare: the right sweep shares the count
    dw = (w_hi - w_lo) / (n_hyp - 1)
    info["coarse_hypotheses"] = n_hyp
    say(f"dense: level {top} ({shape[1]}x{shape[0]}), sweep of {n_hyp} depths from {z0:g} to {z1:g} m")
    rays_l = _level_rays(left, shape, scale)
    imgs = (jnp.asarray(pyr_l[top]), jnp.asarray(pyr_r[top]))
    inv, ok = _sweep(vl, rays_l[:2], rays_l[2], imgs, scale, w_lo, dw, n_hyp, window, p1, p2, uniqueness)
    if lr_check_px is not None:
        rz0, rz1 = _right_depth_range(vl, (w, h), z0, z1)
        rays_r = _level_rays(right, shape, scale)
        n_r = n_hyp  # the same cost-volume shape: no second compilation
        dw_r = (1 / rz0 - 1 / rz1) / (n_r - 1)
        imgs_r = (imgs[1], imgs[0])
        inv_r, ok_r = _sweep(
            vr, rays_r[:2], rays_r[2], imgs_r, scale, 1 / rz1, dw_r, n_r, window, p1, p2, uniqueness
        )
        inv_r = np.where(ok_r, inv_r, np.nan)
        ok &= _lr_consistent((vl, vr), (rays_l[:2], rays_r[:2]), (inv, inv_r), shape, scale, lr_check_px)
    info["seconds"][f"level {top} sweep"] = time.perf_counter() - t_start
    say(f"dense: level {top}: {ok.mean():.0%} of pixels matched")
    for lev in range(top, -1, -1):
        t0 = time.perf_counter()
        scale = 2.0**lev
        shape = pyr_l[lev].shape
        centre = ndimage.median_filter(_fill(inv, ok), 3)
        if lev < top:
            centre = _upsample(centre, shape, 1)
            ok = _upsample(ok.astype(np.float64), shape, 0) > 0.5
            rays_l = _level_rays(left, shape, scale)
            ok &= rays_l[2]
        elif lev > 0:
            continue  # the sweep was this level's search
        imgs = (jnp.asarray(pyr_l[lev]), jnp.asarray(pyr_r[lev]))
        step = _step_per_px(vl, rays_l[:2], centre, scale)
        if lev > 0:
            offsets = np.arange(-SEARCH_PX, SEARCH_PX + 1, dtype=np.float64)
        else:  # the last pass: sub-pixel steps
            s = int(subsample)
            offsets = np.arange(-round(final_px * s), round(final_px * s) + 1, dtype=np.float64) / s
        inv, cost, interior = _local(vl, rays_l[:2], imgs, scale, centre, step, offsets, window)
        say(f"dense: level {lev} ({shape[1]}x{shape[0]}), local search of {len(offsets)} depths")
        info["seconds"][f"level {lev} search"] = time.perf_counter() - t0
    conf = np.clip(1.0 - cost, 0.0, 1.0)
    ok &= interior & (conf >= min_confidence) & (inv >= w_lo) & (inv <= w_hi)
    depth = np.where(ok, 1.0 / np.where(ok, inv, 1.0), np.nan)
    o, d = rays_l[:2]
    lam = (depth - o[..., 2]) / d[..., 2]
    points = (o + lam[..., None] * d)[ok]
    info["seconds"]["total"] = time.perf_counter() - t_start
    say(f"dense: {ok.mean():.0%} of pixels valid, {info['seconds']['total']:.1f} s")
    return DenseStereo(depth, np.where(ok, conf, 0.0), points, ok, info)
