"""Textured 3D scenes seen through both ports of a stereo rig: rendered 8-bit pairs with exact depth.

Frames: every scene lives in the LEFT camera frame (OpenCV axes, metres); the right camera sees it through
x_right = R x_left + t. Pixels (u, v) with the centre of the top-left pixel at (0, 0); images (H, W).

A scene is a tuple of surfaces (`Plane`, `Ellipsoid`, `HeightField`) painted with one `SolidTexture`: a grey
level defined at every 3D point (a sum of octaves of value noise on randomly rotated lattices, so no window
of it repeats), which makes every surface matchable at every scale and needs no (u, v) parametrisation. A ray
(traced through the lens and the port by the board renderer's tracer, `render._trace`) takes the nearest
surface it meets in front of its origin on the port; rays that meet nothing see the open water (grey
`water_grey`).

Rendering: supersample^2 samples per pixel (the renderer's N-rooks pattern), averaged; then the optional
`render.Optics`: optics of water along the path from the port to the surface of length L [m] (attenuation c
[1/m] and backscatter haze: I = albedo exp(-c L) + haze (1 - exp(-c L)), the single-scattering model of
underwater imaging), Gaussian blur and noise, rounded to uint8. The exact depth of a pixel is the z (in that
camera's frame) of the surface point its centre ray meets; NaN where it meets nothing. Every constructor takes a `seed`.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from flatport import checks
from flatport._typing import ArrayLike, Bool, Float, Real
from flatport.calib import StereoRig

from .render import Optics, _sample_offsets, _trace, _valid_s

__all__ = [
    "Ellipsoid",
    "HeightField",
    "Plane",
    "SolidTexture",
    "StereoPair",
    "TexturedScene",
    "fish_scene",
    "render_at",
    "render_stereo_pair",
    "scaled_rig",
    "scene_points",
    "terrain_scene",
    "textured_plane",
]

_CHUNK_SAMPLES = 96_000  # samples traced per call (cache-sized intermediates; see render.py)
_TERRAIN_SAMPLES = 10  # samples across the relief's slab before the bracketed root search
_TERRAIN_FALSI = 12
_TERRAIN_TOL = 1e-9  # [m] residual of the height-field intersection accepted as a hit


def _lift(v, x):
    """v (k,) reshaped to broadcast against x (..., k') (explicitly: the tests make rank promotion an error)."""
    return jnp.reshape(v, (1,) * (x.ndim - 1) + (-1,))


def _rotation(rvec):
    rvec = np.asarray(rvec, np.float64)
    a = np.linalg.norm(rvec)
    if a == 0:
        return np.eye(3)
    k = rvec / a
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ------------------------------------------------------------------ texture


class SolidTexture(eqx.Module):
    """Grey level in [0, 255] at 3D points: octaves of trilinear value noise, each on its own random lattice
    (G^3 values, periodic), rotated and shifted at random, with cell sizes `cells` [m]."""

    lattices: jax.Array  # (O, G, G, G)
    rotations: jax.Array  # (O, 3, 3)
    offsets: jax.Array  # (O, 3) in cells
    cells: jax.Array  # (O,) [m]
    weights: jax.Array  # (O,)
    contrast: float = eqx.field(static=True)

    def __call__(self, points):
        """Grey level (...) at points (..., 3) [m], mean 128."""
        g = self.lattices.shape[-1]
        total = 0.0
        for o in range(self.lattices.shape[0]):
            q = points @ self.rotations[o].T / _lift(self.cells[o], points) + _lift(self.offsets[o], points)
            f = jnp.floor(q)
            w = q - f
            i = f.astype(jnp.int32) % g
            j = (i + 1) % g
            lat = self.lattices[o]
            val = 0.0
            for cx in (0, 1):
                ix, wx = (i[..., 0], 1 - w[..., 0]) if cx == 0 else (j[..., 0], w[..., 0])
                for cy in (0, 1):
                    iy, wy = (i[..., 1], 1 - w[..., 1]) if cy == 0 else (j[..., 1], w[..., 1])
                    for cz in (0, 1):
                        iz, wz = (i[..., 2], 1 - w[..., 2]) if cz == 0 else (j[..., 2], w[..., 2])
                        val = val + lat[ix, iy, iz] * (wx * wy * wz)
            total = total + self.weights[o] * (val - 0.5)
        return jnp.clip(128.0 + self.contrast * total, 0.0, 255.0)


def solid_texture(seed=0, cells=(0.032, 0.016, 0.008, 0.004), weights=(1.0, 0.8, 0.65, 0.5), contrast=300.0):
    """A `SolidTexture`; cells [m] from coarse to fine (default: 32 mm to 4 mm, ~5 px at 1 m)."""
    rng = np.random.default_rng(seed)
    n, g = len(cells), 64
    w = np.asarray(weights, np.float64)
    return SolidTexture(
        jnp.asarray(rng.uniform(0.0, 1.0, (n, g, g, g)), jnp.float64),
        jnp.asarray(np.stack([_random_rotation(rng) for _ in range(n)])),
        jnp.asarray(rng.uniform(0.0, g, (n, 3))),
        jnp.asarray(cells, jnp.float64),
        jnp.asarray(w / np.sqrt(np.sum(w * w))),
        float(contrast),
    )


# ------------------------------------------------------------------ surfaces (left camera frame)


class Plane(eqx.Module):
    """{X : normal . X = offset}, seen from either side."""

    normal: jax.Array
    offset: jax.Array

    def intersect(self, o, d):
        den = d @ self.normal
        lam = (self.offset - o @ self.normal) / jnp.where(den != 0, den, 1.0)
        return jnp.where((den != 0) & (lam > 0), lam, jnp.inf)


class Ellipsoid(eqx.Module):
    """Centre (3,), body axes as the columns of `rotation` (3, 3), semi-axes (3,) [m]."""

    centre: jax.Array
    rotation: jax.Array
    semi_axes: jax.Array

    def intersect(self, o, d):
        p = ((o - _lift(self.centre, o)) @ self.rotation) / _lift(self.semi_axes, o)
        e = (d @ self.rotation) / _lift(self.semi_axes, d)
        a, b, c = jnp.sum(e * e, -1), jnp.sum(p * e, -1), jnp.sum(p * p, -1) - 1.0
        disc = b * b - a * c
        root = jnp.sqrt(jnp.where(disc > 0, disc, 0.0))
        near, far = (-b - root) / a, (-b + root) / a
        lam = jnp.where(near > 0, near, far)
        return jnp.where((disc > 0) & (lam > 0), lam, jnp.inf)


class HeightField(eqx.Module):
    """Relief h(a, b) = sum_k amp_k sin(k_k . (a, b) + phase_k) along `frame[:, 2]` about the plane through
    `origin` spanned by frame[:, 0], frame[:, 1] (a terrain, e.g. a seafloor seen obliquely)."""

    origin: jax.Array
    frame: jax.Array
    amplitudes: jax.Array
    wavevectors: jax.Array  # (K, 2) [rad/m]
    phases: jax.Array

    def _height(self, ab):
        arg = ab @ self.wavevectors.T + _lift(self.phases, ab)
        return jnp.sin(arg) @ self.amplitudes, (jnp.cos(arg) * _lift(self.amplitudes, arg)) @ self.wavevectors

    def intersect(self, o, d):
        # The surface lies in the slab |c| <= sum |amp|: sample f(lam) = c(lam) - h(ab(lam)) across it (f > 0
        # on the camera's side), take the first sign change, then Illinois regula falsi on that bracket
        # (Newton from the mean plane lost grazing rays and rays meeting a bump's near side).
        p = (o - _lift(self.origin, o)) @ self.frame
        e = d @ self.frame
        top = jnp.sum(jnp.abs(self.amplitudes))
        ec = jnp.where(e[..., 2] != 0, e[..., 2], 1e-300)
        l0 = jnp.maximum((top - p[..., 2]) / ec, 0.0)
        l1 = jnp.maximum((-top - p[..., 2]) / ec, 0.0)
        f = lambda lam: (
            p[..., 2] + lam * e[..., 2] - self._height(p[..., :2] + lam[..., None] * e[..., :2])[0]
        )
        lo, f_lo = l0, f(l0)
        found = f_lo <= 0
        hi, f_hi = lo, f_lo
        for k in range(1, _TERRAIN_SAMPLES + 1):
            lam = l0 + (l1 - l0) * (k / _TERRAIN_SAMPLES)
            fk = f(lam)
            first = ~found & (fk <= 0)
            hi, f_hi = jnp.where(first, lam, hi), jnp.where(first, fk, f_hi)
            found = found | first
            lo, f_lo = jnp.where(found, lo, lam), jnp.where(found, f_lo, fk)
        side = jnp.zeros(lo.shape)
        for _ in range(_TERRAIN_FALSI):
            den = f_lo - f_hi
            m = jnp.where(den != 0, (lo * -f_hi + hi * f_lo) / jnp.where(den != 0, den, 1.0), lo)
            fm = f(m)
            left = fm > 0  # the root lies in [m, hi]
            # Illinois: halve the end value that stays twice in a row, so the bracket shrinks from both sides
            f_hi = jnp.where(left & (side > 0), 0.5 * f_hi, f_hi)
            f_lo = jnp.where(~left & (side < 0), 0.5 * f_lo, f_lo)
            lo, f_lo = jnp.where(left, m, lo), jnp.where(left, fm, f_lo)
            hi, f_hi = jnp.where(left, hi, m), jnp.where(left, f_hi, fm)
            side = jnp.where(left, 1.0, -1.0)
        lam = jnp.where(jnp.abs(f_lo) < jnp.abs(f_hi), lo, hi)
        ok = found & (jnp.abs(f(lam)) < _TERRAIN_TOL) & (lam > 0)
        return jnp.where(ok, lam, jnp.inf)


class TexturedScene(eqx.Module):
    """Surfaces (a tuple of Plane / Ellipsoid / HeightField) and the texture painted on all of them."""

    surfaces: tuple
    texture: SolidTexture
    water_grey: float = eqx.field(static=True, default=60.0)

    def intersect(self, o: Real[ArrayLike, "*B 3"], d: Real[ArrayLike, "*B 3"]) -> Float[jax.Array, "*B"]:
        """Nearest ray parameter (...) of rays o + lam d (unit d, left frame) over all surfaces; inf: none."""
        lam = jnp.full(o.shape[:-1], jnp.inf)
        for s in self.surfaces:
            lam = jnp.minimum(lam, s.intersect(o, d))
        return lam


def textured_plane(
    center_depth: float = 2.0, slant_deg: float = 45.0, slant_azimuth_deg: float = 0.0, seed: int = 0
) -> TexturedScene:
    """A textured plane through (0, 0, center_depth) whose normal leans slant_deg from the optical axis
    towards the image direction slant_azimuth_deg (0: +u, so depth grows across the image columns)."""
    s, a = np.radians(slant_deg), np.radians(slant_azimuth_deg)
    n = np.array([np.sin(s) * np.cos(a), np.sin(s) * np.sin(a), np.cos(s)])
    plane = Plane(jnp.asarray(n), jnp.asarray(n[2] * float(center_depth)))
    return TexturedScene((plane,), solid_texture(seed))


def terrain_scene(
    mean_depth: float = 2.0, view_tilt_deg: float = 35.0, relief: float = 0.08, seed: int = 0
) -> TexturedScene:
    """A seafloor-like height field: its mean plane through (0, 0, mean_depth) faces the camera tilted by
    view_tilt_deg about the x axis (the floor falls away towards the top of the image), relief [m] the
    amplitude of its bumps (wavelengths 0.25 - 1.2 m)."""
    rng = np.random.default_rng(seed)
    g = np.radians(view_tilt_deg)
    up = np.array([0.0, -np.sin(g), -np.cos(g)])  # towards the camera and up (y is down)
    ax = np.array([1.0, 0.0, 0.0])
    frame = np.stack([ax, np.cross(up, ax), up], axis=1)
    k = 8
    lengths = rng.uniform(0.25, 1.2, k)
    angles = rng.uniform(0, 2 * np.pi, k)
    wv = (2 * np.pi / lengths)[:, None] * np.stack([np.cos(angles), np.sin(angles)], -1)
    amp = float(relief) * rng.uniform(0.3, 1.0, k) * lengths / lengths.max()
    hf = HeightField(
        jnp.array([0.0, 0.0, float(mean_depth)]),
        jnp.asarray(frame),
        jnp.asarray(amp),
        jnp.asarray(wv),
        jnp.asarray(rng.uniform(0, 2 * np.pi, k)),
    )
    return TexturedScene((hf,), solid_texture(rng.integers(1 << 30)))


def fish_scene(
    fish_depth: float = 1.2, background_depth: float = 2.6, length: float = 0.5, seed: int = 0
) -> TexturedScene:
    """A fish-like body (an ellipsoid length x 0.22 length x 0.32 length, turned a little at random) at
    fish_depth in front of a textured background plane at background_depth, slanted 20 deg."""
    rng = np.random.default_rng(seed)
    R = _rotation([0.0, rng.uniform(-0.4, 0.4), rng.uniform(-0.2, 0.2)])
    L = float(length)
    fish = Ellipsoid(
        jnp.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), float(fish_depth)]),
        jnp.asarray(R),
        jnp.array([L / 2, 0.16 * L, 0.11 * L]),
    )
    s = np.radians(20.0)
    n = np.array([0.0, np.sin(s), np.cos(s)])
    back = Plane(jnp.asarray(n), jnp.asarray(n[2] * float(background_depth)))
    return TexturedScene((fish, back), solid_texture(rng.integers(1 << 30)))


# ------------------------------------------------------------------ tracing and rendering


def _rays_in_left(camera, left_from_cam, u, v, s_c):
    """Rays of pixel coordinates u, v of `camera` expressed in the left frame: origins, unit directions,
    valid; left_from_cam = (R, c) with x_left = R x_cam + c."""
    o, d, ok = _trace(camera, u, v, s_c)
    Rm, c = left_from_cam
    return o @ Rm.T + _lift(c, o), d @ Rm.T, ok


@eqx.filter_jit
def _render_rows(camera, left_from_cam, scene, row0, s_c, width, n_rows, ss, att, haze):
    du, dv = _sample_offsets(ss)
    vv = (row0 + jnp.arange(n_rows))[:, None, None] + dv[None, None, :]
    uu = jnp.arange(width)[None, :, None] + du[None, None, :]
    return _shade(camera, left_from_cam, scene, *jnp.broadcast_arrays(uu, vv), s_c, att, haze)


@eqx.filter_jit
def _render_at(camera, left_from_cam, scene, u, v, s_c, ss):
    du, dv = _sample_offsets(ss)
    return _shade(camera, left_from_cam, scene, u[:, None] + du[None], v[:, None] + dv[None], s_c, 0.0, 0.0)


def _shade(camera, left_from_cam, scene, uu, vv, s_c, att, haze):
    """Mean grey level over the last axis of the samples at pixel coordinates uu, vv (..., S)."""
    o, d, ok = _rays_in_left(camera, left_from_cam, uu, vv, s_c)
    lam = scene.intersect(jnp.where(ok[..., None], o, 0.0), jnp.where(ok[..., None], d, 1.0))
    hit = ok & jnp.isfinite(lam)
    lam = jnp.where(hit, lam, 0.0)
    albedo = scene.texture(o + lam[..., None] * d)
    transmit = jnp.exp(-att * lam)
    grey = albedo * transmit + haze * (1.0 - transmit)
    # open water: the backscatter of a long path (or the water's own grey without haze)
    far = jnp.where(haze > 0, haze, scene.water_grey)
    return jnp.mean(jnp.where(hit, grey, far), axis=-1)


@eqx.filter_jit
def _depth_rows(camera, left_from_cam, scene, u, v, s_c):
    o, d, ok = _rays_in_left(camera, left_from_cam, u, v, s_c)
    lam = scene.intersect(jnp.where(ok[..., None], o, 0.0), jnp.where(ok[..., None], d, 1.0))
    hit = ok & jnp.isfinite(lam)
    X = o + jnp.where(hit, lam, 0.0)[..., None] * d
    return jnp.where(hit[..., None], X, jnp.nan), hit


def _frames(rig, which):
    if which not in ("left", "right"):
        raise ValueError(f'camera must be "left" or "right", got {which!r}')
    if which == "left":
        return rig.left, (jnp.eye(3), jnp.zeros(3)), jnp.eye(3)
    R, t = jnp.asarray(rig.R, jnp.float64), jnp.asarray(rig.t, jnp.float64)
    return rig.right, (R.T, -R.T @ t), R


def scene_points(
    rig: StereoRig, scene: TexturedScene, pixels: Real[ArrayLike, "N 2"], camera: str = "left"
) -> tuple[Float[np.ndarray, "N 3"], Bool[np.ndarray, " N"]]:
    """Exact surface points (N, 3) in the LEFT frame seen at `pixels` (N, 2) of the given camera ("left" or
    "right"), and hit (N,) bool; NaN rows where the ray meets no surface or does not exist."""
    cam, left_from_cam, _ = _frames(rig, camera)
    pix = jnp.asarray(pixels, jnp.float64)
    if pix.ndim != 2 or pix.shape[1] != 2:
        raise ValueError(f"pixels must have shape (N, 2), got {pix.shape}")
    X, hit = _depth_rows(cam, left_from_cam, scene, pix[:, 0], pix[:, 1], _valid_s(cam))
    return np.asarray(X), np.asarray(hit)


def render_at(
    rig: StereoRig,
    scene: TexturedScene,
    pixels: Real[ArrayLike, "N 2"],
    camera: str = "right",
    supersample: int = 2,
) -> Float[np.ndarray, " N"]:
    """The grey levels (N,) float64 that `render_stereo_pair` (without `Optics`, before rounding) gives a pixel
    of `camera` ("left" or "right") centred at each of `pixels` (N, 2), anywhere in the image plane: the same
    supersample^2 samples about each centre. What an interpolation of the rendered image estimates. A pixel
    whose rays do not exist (beyond the lens' valid radius) sees the open water, as in the renders; NaN for a
    non-finite pixel."""
    cam, left_from_cam, _ = _frames(rig, camera)
    pix = np.asarray(pixels, np.float64)
    if pix.ndim != 2 or pix.shape[1] != 2:
        raise ValueError(f"pixels must have shape (N, 2), got {pix.shape}")
    ss = _check_supersample(supersample)
    finite = np.all(np.isfinite(pix), axis=1)
    pix = np.where(finite[:, None], pix, 0.0)
    n = max(1, _CHUNK_SAMPLES // (ss * ss))
    out = np.empty(pix.shape[0])
    for k in range(0, pix.shape[0], n):  # fixed-size chunks: one compilation
        part = pix[k : k + n]
        m = part.shape[0]
        part = np.concatenate([part, np.zeros((n - m, 2))]) if m < n else part
        u, v = jnp.asarray(part[:, 0]), jnp.asarray(part[:, 1])
        out[k : k + m] = np.asarray(_render_at(cam, left_from_cam, scene, u, v, _valid_s(cam), ss))[:m]
    return np.where(finite, out, np.nan)


def _check_supersample(supersample):
    ss = int(supersample)
    if ss < 1:
        raise ValueError(f"supersample must be an integer >= 1, got {supersample!r}")
    return ss


def _depth_map(rig, scene, which, size):
    w, h = size
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    X, hit = scene_points(rig, scene, np.stack([uu.ravel(), vv.ravel()], -1), which)
    if which == "right":
        X = X @ np.asarray(rig.R).T + np.asarray(rig.t)
    return np.where(hit, X[:, 2], np.nan).reshape(h, w)


def _render(rig, scene, which, size, ss, att, haze):
    cam, left_from_cam, _ = _frames(rig, which)
    width, height = size
    n_rows = int(min(max(1, _CHUNK_SAMPLES // (ss * ss * width)), height))
    rows = []
    s_c = _valid_s(cam)
    for row0 in range(0, height, n_rows):
        rows.append(
            np.asarray(
                _render_rows(
                    cam, left_from_cam, scene, jnp.asarray(float(row0)), s_c, width, n_rows, ss, att, haze
                )
            )
        )
    return np.concatenate(rows, axis=0)[:height]


@dataclasses.dataclass(frozen=True)
class StereoPair:
    """A rendered pair: uint8 images (H, W), exact depth maps (H, W) [m] (z in each camera's own frame, NaN
    where the pixel sees open water), and the scene."""

    left: np.ndarray
    right: np.ndarray
    depth_left: np.ndarray
    depth_right: np.ndarray
    scene: TexturedScene


def render_stereo_pair(
    rig: StereoRig,
    scene: TexturedScene,
    optics: Optics | None = None,
    *,
    image_size: tuple[int, int] | None = None,
    supersample: int = 2,
    radiance: bool = False,
    **overrides: object,
) -> StereoPair:
    """Render `scene` through both cameras of `rig` (left, right, R, t; image_size from the rig if it has one).

    supersample: samples per pixel along each axis. optics: a `render.Optics` (blur, noise, water attenuation
    and haze; the seed of the noise; None: none), **overrides its fields by name (`noise_std=1.0`).
    radiance: True: left/right are the float images (H, W) [grey levels] after the water's attenuation and haze
    but before the blur, the noise and the rounding (`Optics.finish` then makes any number of noise draws).
    """
    optics = checks.options(optics, overrides, Optics, "render_stereo_pair")
    if not isinstance(scene, TexturedScene):
        raise TypeError(f"scene must be a data_synth TexturedScene, got {type(scene).__name__}")
    size = image_size if image_size is not None else getattr(rig, "image_size", None)
    if size is None:
        raise ValueError("image_size is required: the rig carries no image_size")
    size = (int(size[0]), int(size[1]))
    if min(size) < 2:
        raise ValueError(f"image_size must be (W, H) with W, H >= 2, got {size!r}")
    ss = _check_supersample(supersample)
    noise_l, noise_r = np.random.default_rng(optics.seed).spawn(2)
    images = []
    for which, rng in (("left", noise_l), ("right", noise_r)):
        img = _render(rig, scene, which, size, ss, float(optics.attenuation_per_m), float(optics.haze))
        images.append(img if radiance else np.clip(np.rint(optics.finish(img, rng)), 0, 255).astype(np.uint8))
    return StereoPair(
        images[0],
        images[1],
        _depth_map(rig, scene, "left", size),
        _depth_map(rig, scene, "right", size),
        scene,
    )


def scaled_rig(rig: StereoRig, scale: float, image_size: tuple[int, int] | None = None) -> StereoRig:
    """The rig with both images resized by `scale` (K scaled about the pixel-centre convention:
    f -> s f, c -> s (c + 0.5) - 0.5); same ports, lens distortion and extrinsics. Any rig with .left, .right,
    .R, .t (a data_synth or a calib StereoRig); image_size (W, H) of the unscaled images when the rig carries
    none. Returns a data_synth StereoRig (with the scaled image_size)."""
    import flatport

    from .rig import StereoRig

    s = float(scale)
    if not s > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    size = image_size if image_size is not None else getattr(rig, "image_size", None)
    if size is None:
        raise ValueError("image_size is required: the rig carries no image_size")

    def cam(c):
        K = np.asarray(c.K, np.float64).copy()
        K[:2, :2] *= s
        K[:2, 2] = s * (K[:2, 2] + 0.5) - 0.5
        return flatport.RefractiveCamera(K, c.dist, c.port)

    w, h = size
    return StereoRig(
        cam(rig.left), cam(rig.right), np.asarray(rig.R), np.asarray(rig.t), (round(w * s), round(h * s))
    )
