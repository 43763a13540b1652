"""8-bit images of a calibration board seen through a flat port, by per-pixel back-projection.

For each sub-pixel sample (supersample^2 samples per pixel in an N-rooks pattern; pixel centres at integer
(u, v), OpenCV's convention) the ray into the water is traced through the lens and the port, intersected with
the board plane, and shaded by the board's pattern at that board-frame point: the printed squares (or the
ChArUco texture), a white border `border_squares` squares wide around them, and grey background elsewhere
(also for rays that miss the board or see its back); an asymmetric circle grid is white with black circles. The samples of a pixel are averaged (a box filter), then
an optional Gaussian blur (sigma in pixels) and Gaussian noise (grey levels) are applied and the result is
rounded to uint8.

The ray tracing is `RefractiveCamera.backproject`'s model (K^-1, OpenCV undistortion, vector Snell at every
interface) written element-wise here: the camera's general undistortion (bracketed radial search + Newton in
loops) measured ~0.75 us per ray against ~0.13 us here (2-core CPU, 1e5-ray chunks), i.e. ~8 s instead of ~1 s
for a 1280 x 960 image at 3 x 3 samples. Here the undistortion is plain 2D Newton from the distorted point (5
steps; enough for mild lens distortion); a sample whose Newton residual did not converge, or that lies outside
the lens' valid radius, is treated as invalid (background). tests/test_data_synth.py checks this tracer against
`camera.backproject`.
"""

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

import flatport
from flatport import checks
from flatport._distortion import _distort_and_jacobian, distortion_valid_radius
from flatport._typing import ArrayLike, Bool, Float, Pose, Real, UInt8

from .boards import BoardSpec
from .capture import CaptureEffects, Hand, apply_capture_effects

__all__ = [
    "Optics",
    "backproject_fast",
    "charuco_texture",
    "hand_over_board",
    "render_board_image",
    "render_capture_views",
]

_NEWTON_STEPS = 5
# Undistortion residual accepted as converged (normalised image units; ~1e-7 px at f = 1000 px).
_RESIDUAL_TOL = 1e-10
# Samples traced per call: intermediates of ~1e5 float64 stay in cache; 1e6 made rendering 3-4x slower.
_CHUNK_SAMPLES = 96_000
# Grey levels of the printed black and white and of the background.
_BLACK, _WHITE, _BACKGROUND = 30.0, 225.0, 128.0


def _trace(camera, u, v, s_c):
    """Rays for pixel coordinates u, v (same shape): origins (..., 3) on the last interface, unit directions
    (..., 3) in the points' medium, validity (...)."""
    K, d = camera.K, camera.dist
    yn = (v - K[1, 2]) / K[1, 1]
    xn = (u - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    x, y = xn, yn
    for _ in range(_NEWTON_STEPS):
        xd, yd, a, b, c = _distort_and_jacobian(x, y, d)
        rx, ry = xd - xn, yd - yn
        det = a * c - b * b
        x, y = x - (c * rx - b * ry) / det, y - (a * ry - b * rx) / det
    xd, yd, a, b, c = _distort_and_jacobian(x, y, d)
    ok = (jnp.maximum(jnp.abs(xd - xn), jnp.abs(yd - yn)) < _RESIDUAL_TOL) & (a * c - b * b > 0)
    ok = ok & (x * x + y * y < s_c)
    inv = jax.lax.rsqrt(x * x + y * y + 1.0)
    ray = jnp.stack([x * inv, y * inv, inv], axis=-1)
    port = camera.port
    n = port.normal
    cos = ray @ n
    ok = ok & (cos > 0)
    p = (port.distance / jnp.where(ok, cos, 1.0))[..., None] * ray
    indices = port.media_indices()
    shape = ray.shape
    ray = ray.reshape(-1, 3)
    p = p.reshape(-1, 3)
    ok = ok.reshape(-1)
    for k in range(port.n_layers + 1):
        ray, no_tir = flatport.refract_direction(ray, n, indices[k] / indices[k + 1])
        ok = ok & no_tir
        if k < port.n_layers:
            cn = jnp.where(ok, ray @ n, 1.0)
            p = p + (port.thicknesses[k] / cn)[:, None] * ray
    return p.reshape(shape), ray.reshape(shape), ok.reshape(shape[:-1])


@eqx.filter_jit
def _backproject_fast_jit(camera, pixels, s_c):
    o, d, ok = _trace(camera, pixels[:, 0], pixels[:, 1], s_c)
    return jnp.where(ok[:, None], o, jnp.nan), jnp.where(ok[:, None], d, jnp.nan), ok


def backproject_fast(
    camera: flatport.RefractiveCamera, pixels: Real[ArrayLike, "N 2"]
) -> tuple[Float[jax.Array, "N 3"], Float[jax.Array, "N 3"], Bool[jax.Array, " N"]]:
    """`camera.backproject_with_mask` by the renderer's tracer: (origins (N, 3), directions (N, 3), valid (N,))
    in the camera frame; NaN rows where invalid. Exposed so that tests can compare the two."""
    pixels = jnp.asarray(pixels, jnp.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise ValueError(f"pixels must have shape (N, 2), got {pixels.shape}")
    return _backproject_fast_jit(camera, pixels, _valid_s(camera))


def _valid_s(camera):
    return jnp.asarray(distortion_valid_radius(camera.dist), jnp.float64) ** 2


def _shade(x, y, geom, texture, kind):
    """Grey level at board-frame points (x, y) [m]; geom = (square, x0, y0, x1, y1, border)."""
    square, x0, y0, x1, y1, border = (geom[i] for i in range(6))
    inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    on_board = (x >= x0 - border) & (x < x1 + border) & (y >= y0 - border) & (y < y1 + border)
    if kind == "acircles":
        pattern = jnp.where(
            _in_circle(x / square, y / square, geom[6], geom[7], geom[8] / square), _BLACK, _WHITE
        )
    elif kind == "checkerboard":
        parity = jnp.mod(jnp.floor(x / square) + jnp.floor(y / square), 2.0)
        pattern = jnp.where(parity == 0.0, _BLACK, _WHITE)
    else:
        h, w = texture.shape
        # Texture pixel centres at integer coordinates; clamp at the edges (bilinear, no wrap).
        tu = jnp.clip((x - x0) / (x1 - x0) * w - 0.5, 0.0, w - 1.0)
        tv = jnp.clip((y - y0) / (y1 - y0) * h - 0.5, 0.0, h - 1.0)
        iu = jnp.clip(jnp.floor(tu).astype(jnp.int32), 0, w - 2)
        iv = jnp.clip(jnp.floor(tv).astype(jnp.int32), 0, h - 2)
        fu, fv = tu - iu, tv - iv
        top = texture[iv, iu] * (1 - fu) + texture[iv, iu + 1] * fu
        bottom = texture[iv + 1, iu] * (1 - fu) + texture[iv + 1, iu + 1] * fu
        value = (top * (1 - fv) + bottom * fv) / 255.0
        pattern = _BLACK + (_WHITE - _BLACK) * value
    return jnp.where(inside, pattern, jnp.where(on_board, _WHITE, _BACKGROUND))


def _in_circle(x, y, cols, rows, diameter):
    """Whether (x, y) (in squares) lies in a circle of an asymmetric grid (circle (i, j) at (2 i + j mod 2, j)):
    the nearest circle is in the row just above or below, at the nearest centre of that row's parity."""
    hit = jnp.zeros(x.shape, bool)
    for j in (jnp.floor(y), jnp.floor(y) + 1.0):
        offset = jnp.mod(j, 2.0)
        i = jnp.round((x - offset) / 2.0)
        ok = (i >= 0) & (i < cols) & (j >= 0) & (j < rows)
        dx, dy = x - (2.0 * i + offset), y - j
        hit = hit | (ok & (dx * dx + dy * dy < 0.25 * diameter * diameter))
    return hit


def _sample_offsets(ss):
    """(du, dv), each (ss * ss,): an N-rooks pattern in the pixel [-0.5, 0.5)^2, ss x ss cells with one
    sample each, no two sharing a sub-row or sub-column. A regular grid would give edges along the image axes
    only ss distinct positions (a bias up to 1/(2 ss) px, the same at every corner of a fronto-parallel
    board); this pattern gives them ss^2."""
    i, j = np.meshgrid(np.arange(ss), np.arange(ss), indexing="ij")
    du = (i * ss + j + 0.5) / (ss * ss) - 0.5
    dv = (j * ss + i + 0.5) / (ss * ss) - 0.5
    return jnp.asarray(du.ravel()), jnp.asarray(dv.ravel())


@eqx.filter_jit
def _render_rows(camera, R, t, row0, geom, texture, s_c, width, n_rows, ss, kind):
    """Mean grey level (n_rows, width) of image rows row0 .. row0 + n_rows - 1."""
    du, dv = _sample_offsets(ss)
    vv = (row0 + jnp.arange(n_rows))[:, None, None] + dv[None, None, :]
    uu = jnp.arange(width)[None, :, None] + du[None, None, :]
    vv, uu = jnp.broadcast_arrays(vv, uu)
    o, d, ok = _trace(camera, uu, vv, s_c)
    normal = R[:, 2]  # board z axis in the camera frame, pointing away from its printed face
    t = t[None, None, None, :]  # o, d are (rows, width, samples, 3)
    den = d @ normal
    lam = ((t - o) @ normal) / jnp.where(den > 0, den, 1.0)
    ok = ok & (den > 0) & (lam > 0)
    hit = o + lam[..., None] * d - t
    xb, yb = hit @ R[:, 0], hit @ R[:, 1]
    grey = jnp.where(ok, _shade(xb, yb, geom, texture, kind), _BACKGROUND)
    return jnp.mean(grey, axis=-1)


@dataclasses.dataclass(frozen=True)
class Optics:
    """What the renderers do to the traced radiance on its way to a pixel (besides the box filter of
    `supersample`), one record for `render_board_image`, `render_capture_views` and `render_stereo_pair`.

    blur_px: Gaussian sigma [px] (0: none). noise_std: Gaussian noise [grey levels] (0: none), drawn from
    `seed` (anything numpy.random.default_rng takes). attenuation_per_m: c [1/m] of exp(-c L) along the water
    path L from the port to the surface; haze: the grey level [0, 255] backscatter tends to with range (0: none):
    the single-scattering model of `scenes` (the board renderer traces no water path: both 0 there; a board
    image's haze is `capture.CaptureEffects.haze`).
    """

    blur_px: float = 0.0
    noise_std: float = 0.0
    attenuation_per_m: float = 0.0
    haze: float = 0.0
    seed: object = 0

    def __post_init__(self):
        for name in ("blur_px", "noise_std", "attenuation_per_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (0 <= self.haze <= 255):
            raise ValueError(f"haze must be a grey level in [0, 255], got {self.haze!r}")

    def finish(self, img: Real[ArrayLike, "H W"], rng: np.random.Generator) -> Float[np.ndarray, "H W"]:
        """The blur, then the noise (from `rng`), of a float image (H, W) [grey levels]; not rounded."""
        if self.blur_px > 0:
            img = ndimage.gaussian_filter(img, sigma=float(self.blur_px), mode="nearest")
        if self.noise_std > 0:
            img = img + rng.normal(0.0, float(self.noise_std), img.shape)
        return img


def render_board_image(
    camera: flatport.RefractiveCamera,
    board_spec: BoardSpec,
    rvec: Real[ArrayLike, "3"],
    tvec: Real[ArrayLike, "3"],
    image_size: tuple[int, int] = (1280, 960),
    supersample: int = 3,
    optics: Optics | None = None,
    *,
    border_squares: float = 1.0,
    texture: Real[ArrayLike, "h w"] | None = None,
    effects: CaptureEffects | None = None,
    **overrides: object,
) -> UInt8[np.ndarray, "H W"] | UInt8[np.ndarray, "H W 3"]:
    """uint8 image (H, W) of the board at pose (rvec, tvec) (board-to-camera, OpenCV) seen by `camera`.

    image_size: (W, H) pixels. supersample: samples per pixel along each axis. optics: an `Optics` (blur_px,
    noise_std, seed; None: none), **overrides its fields by name (`blur_px=0.8`). border_squares: white border
    width. texture: for ChArUco, a grey (h, w) image of the printed area [0, cols*square] x [0, rows*square] (e.g.
    the adapter's board image); None renders it with `charuco_texture`.
    effects: a `capture.CaptureEffects` (vignetting, a hand, colour, haze, sensor grain), applied after the blur
    and noise_std; with a colour the image is (H, W, 3) RGB.
    """
    optics = checks.options(optics, overrides, Optics, "render_board_image")
    if optics.attenuation_per_m or optics.haze:
        raise ValueError(
            "render_board_image traces no water path: attenuation_per_m and haze must be 0 (a board image's "
            "haze is effects=CaptureEffects(haze=...))"
        )
    if not isinstance(board_spec, BoardSpec):
        raise ValueError(f"board_spec must be a data_synth.BoardSpec, got {type(board_spec).__name__}")
    width, height = (int(s) for s in image_size)
    if width < 2 or height < 2:
        raise ValueError(f"image_size must be (W, H) with W, H >= 2, got {image_size!r}")
    ss = int(supersample)
    if ss < 1:
        raise ValueError(f"supersample must be an integer >= 1, got {supersample!r}")
    R = flatport.rotation_from_rvec(jnp.asarray(rvec, jnp.float64).reshape(3))
    t = jnp.asarray(tvec, jnp.float64).reshape(3)
    x0, y0, x1, y1 = board_spec.extent()
    diameter = board_spec.marker if board_spec.kind == "acircles" else 0.0
    geom = jnp.array(
        [board_spec.square, x0, y0, x1, y1, border_squares * board_spec.square]
        + [board_spec.cols, board_spec.rows, diameter]
    )
    if board_spec.kind == "charuco":
        tex = charuco_texture(board_spec) if texture is None else np.asarray(texture)
        if tex.ndim != 2 or min(tex.shape) < 2:
            raise ValueError(f"texture must be a grey (h, w) image, got shape {tex.shape}")
        tex = jnp.asarray(tex, jnp.float64)
    else:
        tex = jnp.zeros((2, 2))
    s_c = _valid_s(camera)
    n_rows = int(min(max(1, _CHUNK_SAMPLES // (ss * ss * width)), height))  # rows traced per call
    chunks = []
    for row0 in range(0, height, n_rows):
        # The last chunk runs past the image (same shape, no recompilation); the extra rows are dropped.
        chunks.append(
            np.asarray(
                _render_rows(
                    camera, R, t, jnp.asarray(float(row0)), geom, tex, s_c, width, n_rows, ss, board_spec.kind
                )
            )
        )
    img = optics.finish(np.concatenate(chunks, axis=0)[:height], np.random.default_rng(optics.seed))
    if effects is not None:
        return apply_capture_effects(img, effects, seed=np.random.SeedSequence([int(optics.seed), 1]))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def charuco_texture(board_spec: BoardSpec, pixels_per_square: int = 64) -> UInt8[np.ndarray, "H W"]:
    """Grey (rows * pps, cols * pps) uint8 image of a ChArUco board's printed area, from the adapter."""
    from flatport import opencv_adapter

    spec = board_spec
    board = opencv_adapter.charuco_board(spec.cols, spec.rows, spec.square, spec.marker, spec.dictionary)
    size = (board_spec.cols * pixels_per_square, board_spec.rows * pixels_per_square)
    return np.asarray(opencv_adapter.charuco_board_image(board, size))


def hand_over_board(
    camera: flatport.RefractiveCamera,
    board_spec: BoardSpec,
    rvec: Real[ArrayLike, "3"],
    tvec: Real[ArrayLike, "3"],
    cover: float = 0.35,
    angle_deg: float = -60.0,
) -> Hand:
    """A `capture.Hand` over one side of the board as `camera` sees it at (rvec, tvec): the palm on the
    board's projected outline, `cover` of the outline's size long, fingers reaching in."""
    R = np.asarray(flatport.rotation_from_rvec(jnp.asarray(rvec, jnp.float64).reshape(3)))
    pts = board_spec.outline_points(border_squares=0.0) @ R.T + np.asarray(tvec, np.float64).reshape(3)
    uv = np.asarray(camera.project(jnp.asarray(pts)))
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    if len(uv) < 3:
        raise ValueError("the board is not in view at this pose")
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    size = float(cover * np.max(hi - lo))
    a = np.radians(angle_deg)
    centre = (lo + hi) / 2.0 - 0.55 * np.array([np.cos(a), np.sin(a)]) * (hi - lo) / 2.0
    return Hand(tuple(float(c) for c in centre), size, angle_deg)


CAPTURE_OPTICS = Optics(blur_px=0.8)  # render_capture_views' default: a real lens' blur


def render_capture_views(
    camera: flatport.RefractiveCamera,
    board_spec: BoardSpec,
    poses: Sequence[Pose],
    image_size: tuple[int, int],
    effects: CaptureEffects,
    *,
    hand_view: int | None = None,
    supersample: int = 3,
    optics: Optics | None = None,
    **overrides: object,
) -> list[np.ndarray]:
    """Images (list of uint8 arrays) of the board at each (rvec, tvec) in `poses`, with the same
    `CaptureEffects` in every view (grain drawn per view) and a hand over the board in view `hand_view`.
    optics / **overrides: as `render_board_image`'s, on top of CAPTURE_OPTICS; view k draws its noise and grain
    from seed * 1000 + k."""
    optics = checks.options(optics, overrides, Optics, "render_capture_views", CAPTURE_OPTICS)
    out = []
    for k, (rvec, tvec) in enumerate(poses):
        eff = effects
        if k == hand_view:
            eff = dataclasses.replace(effects, hand=hand_over_board(camera, board_spec, rvec, tvec))
        view = dataclasses.replace(optics, seed=int(optics.seed) * 1000 + k)
        out.append(
            render_board_image(camera, board_spec, rvec, tvec, image_size, supersample, view, effects=eff)
        )
    return out
