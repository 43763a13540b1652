"""A fish of known length swimming past a stereo rig: rendered frames of both cameras with the exact snout and
tail in 3D and in each image (the ground truth of `flatport measure`'s tests and benchmark).

Frames: the LEFT camera frame (OpenCV axes, metres), x_right = R x_left + t. The fish is the textured ellipsoid
of `scenes.fish_scene` (length x 0.32 length x 0.22 length), its long axis turned yaw_deg about the vertical
(y) axis, crossing the view along x at a constant depth in front of the slanted textured background; snout and
tail are the ends of its long axis. The texture is the scene's solid texture (fixed in the water, as
`TexturedScene` paints), so the fish's pattern slides over it as it swims: the frames test the geometry, not a
tracker.

Rendering: the background (the plane alone) once per camera, then in each frame only the pixels of the fish's
bounding box in that camera (its surface projected, plus a margin), with the full scene, at the same samples as
`render_stereo_pair` (`scenes.render_at`'s kernel). Pixels outside the box see the plane either way, so the
frames are the full renders, at a twentieth of their cost.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

from flatport.calib import StereoRig

from .scenes import (
    Ellipsoid,
    Plane,
    TexturedScene,
    _check_supersample,
    _frames,
    _render_at,
    _rotation,
    _valid_s,
    solid_texture,
)

__all__ = ["FishVideo", "fish_video"]

BOX_MARGIN_PX = 3  # around the projected surface samples (their spacing is < 1 px at these sizes)
_SURFACE_SAMPLES = (48, 96)  # latitude x longitude samples of the ellipsoid for its bounding boxes


@dataclasses.dataclass(frozen=True)
class FishVideo:
    """left, right (N, H, W) uint8 frames; snout, tail (N, 3) [m, left frame]; flank (N, 3): the point of the body
    surface midway between them on the side facing the cameras (seen by both, on the fish's texture: a pixel to
    match); *_px (N, 2) their exact pixels in each camera; length [m]; scenes: the `TexturedScene` of each frame
    (for `scenes.scene_points`)."""

    left: np.ndarray
    right: np.ndarray
    snout: np.ndarray
    tail: np.ndarray
    flank: np.ndarray
    snout_left_px: np.ndarray
    snout_right_px: np.ndarray
    tail_left_px: np.ndarray
    tail_right_px: np.ndarray
    flank_left_px: np.ndarray
    flank_right_px: np.ndarray
    length: float
    scenes: tuple


def fish_video(
    rig: StereoRig, n_frames: int = 30, length: float = 0.4, depth: float = 1.2,
    x_range: tuple[float, float] = (-0.25, 0.25), yaw_deg: float = 20.0, background_depth: float = 2.6,
    supersample: int = 1, seed: int = 0,
) -> FishVideo:  # fmt: skip
    """Render `n_frames` stereo frames of a fish of `length` [m] crossing the view at `depth` [m] from x_range[0]
    to x_range[1], in metres (left frame); rig with .left, .right, .R, .t and .image_size."""
    n = int(n_frames)
    if n < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames!r}")
    L = float(length)
    if not (np.isfinite(L) and L > 0):
        raise ValueError(f"length must be a positive length in metres, got {length!r}")
    if not (np.isfinite(depth) and float(depth) > 0):
        raise ValueError(f"depth must be positive metres, got {depth!r}")
    size = getattr(rig, "image_size", None)
    if size is None:
        raise ValueError("rig.image_size is required: the frames have the rig's size")
    W, H = (int(v) for v in size)
    ss = _check_supersample(supersample)
    R = _rotation([0.0, np.radians(float(yaw_deg)), 0.0])
    s = np.radians(20.0)
    nb = np.array([0.0, np.sin(s), np.cos(s)])
    back = Plane(jnp.asarray(nb), jnp.asarray(nb[2] * float(background_depth)))
    texture = solid_texture(seed)
    semi = np.array([L / 2, 0.16 * L, 0.11 * L])
    centres = np.stack(
        [np.linspace(float(x_range[0]), float(x_range[1]), n), np.zeros(n), np.full(n, depth)], 1
    )
    scenes = tuple(
        TexturedScene((Ellipsoid(jnp.asarray(c), jnp.asarray(R), jnp.asarray(semi)), back), texture)
        for c in centres
    )
    n_lat, n_lon = _SURFACE_SAMPLES
    th, ph = np.meshgrid(np.linspace(0, np.pi, n_lat), np.linspace(0, 2 * np.pi, n_lon), indexing="ij")
    unit = np.stack([np.cos(th), np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    surface = centres[:, None, :] + (unit * semi) @ R.T  # (n, S, 3), left frame
    Rr, t = np.asarray(rig.R, np.float64), np.asarray(rig.t, np.float64)
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    snout = centres + R[:, 0] * L / 2
    tail = centres - R[:, 0] * L / 2
    flank = centres - R[:, 2] * semi[2]  # the third body axis points away from the cameras (yaw < 90 deg)
    # one projection per camera: the ground truth's points (3 n), then the surface samples (n x S)
    points = np.concatenate([snout, tail, flank, surface.reshape(-1, 3)])
    truth_px = {}
    views = {}
    for which in ("left", "right"):
        cam, left_from_cam, _ = _frames(rig, which)
        pts = points if which == "left" else points @ Rr.T + t
        proj = np.asarray(cam.project(jnp.asarray(pts)))
        truth_px[which] = proj[: 3 * n].reshape(3, n, 2)
        px = proj[3 * n :].reshape(n, -1, 2)
        lo = np.clip(np.floor(np.nanmin(px, axis=1)) - BOX_MARGIN_PX, 0, [W - 1, H - 1]).astype(int)
        hi = np.clip(np.ceil(np.nanmax(px, axis=1)) + BOX_MARGIN_PX, 0, [W - 1, H - 1]).astype(int)
        views[which] = (cam, left_from_cam, _valid_s(cam), lo, hi)
    # one compiled shape for every call: the largest box of either camera
    chunk = max(int(np.max(np.prod(hi - lo + 1, axis=1))) for *_, lo, hi in views.values())
    # the background alone, as the same scene structure (one compilation): the fish far behind the cameras
    hidden = Ellipsoid(jnp.asarray([0.0, 0.0, -1e3]), jnp.asarray(R), jnp.asarray(semi))
    frames = {}
    for which, (cam, left_from_cam, s_c, lo, hi) in views.items():

        def shade(scene, u, v, cam=cam, left_from_cam=left_from_cam, s_c=s_c):
            out = np.empty(u.size)
            for k in range(0, u.size, chunk):
                m = min(chunk, u.size - k)
                pu, pv = (np.pad(a[k : k + m], (0, chunk - m)) for a in (u, v))
                g = _render_at(cam, left_from_cam, scene, jnp.asarray(pu), jnp.asarray(pv), s_c, ss)
                out[k : k + m] = np.asarray(g)[:m]
            return np.clip(np.rint(out), 0, 255).astype(np.uint8)

        background = shade(TexturedScene((hidden, back), texture), uu.ravel(), vv.ravel()).reshape(H, W)
        imgs = np.repeat(background[None], n, axis=0)
        for i in range(n):
            (u0, v0), (u1, v1) = lo[i], hi[i]
            bv, bu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1].astype(np.float64)
            imgs[i, v0 : v1 + 1, u0 : u1 + 1] = shade(scenes[i], bu.ravel(), bv.ravel()).reshape(bu.shape)
        frames[which] = imgs
    (sl, tl, fl), (sr, tr, fr) = truth_px["left"], truth_px["right"]
    return FishVideo(frames["left"], frames["right"], snout, tail, flank, sl, sr, tl, tr, fl, fr, L, scenes)
