"""What a real underwater capture adds to a clean render: vignetting, a hand over the board, the water's colour
and haze, sensor grain. JPEG compression is the file format's (`opencv_adapter.write_image(jpeg_quality=)`).

`apply_capture_effects(image, effects, seed)` takes a float grey image (H, W) in grey levels 0..255 (the
renderer's box-filtered, optionally blurred radiance) and returns uint8, (H, W) or (H, W, 3) RGB when a
colour is given. The steps, in the order light meets them:
1. vignetting: the lens' fall-off, a factor 1 - vignetting * (rho / rho_corner)^4 (rho: distance from the image
   centre; the corners lose `vignetting` of their light);
2. occluder: a hand (palm and four fingers, soft-edged) composited over the scene;
3. colour and haze: the water absorbs red first, so channel c is scaled by colour[c]; scattered light adds
   haze * haze_colour[c] * 255 and takes haze of the contrast (I' = (1 - haze) I colour + haze A);
4. grain: Poisson-Gaussian sensor noise, shot noise with `full_well` electrons at grey 255 (variance
   255 I / full_well in grey levels^2) plus `read_noise` grey levels, independently per channel;
5. rounding to uint8.
"""

import dataclasses

import numpy as np

from flatport._typing import ArrayLike, Float, Real, UInt8

__all__ = ["CaptureEffects", "CaptureScene", "Hand", "apply_capture_effects", "window_scene"]


@dataclasses.dataclass(frozen=True)
class Hand:
    """A hand over part of the image: palm centre (u, v) [px], palm length [px], angle of the fingers from the
    +u axis [deg], RGB colour 0..255, edge softness [px]."""

    centre_px: tuple
    size_px: float
    angle_deg: float = -60.0
    colour: tuple = (196.0, 148.0, 120.0)
    softness_px: float = 2.5

    def coverage(self, width: int, height: int) -> Float[np.ndarray, "H W"]:
        """(H, W) float in [0, 1]: how much of each pixel the hand covers (soft edge)."""
        u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
        a = np.radians(self.angle_deg)
        du, dv = u - self.centre_px[0], v - self.centre_px[1]
        # hand frame: x along the fingers, y across, in units of the palm length
        x = (du * np.cos(a) + dv * np.sin(a)) / self.size_px
        y = (-du * np.sin(a) + dv * np.cos(a)) / self.size_px
        dist = np.hypot(x / 0.55, y / 0.45) - 1.0  # the palm: an ellipse; signed, ~palm units
        dist = dist * 0.45
        for offset, length in ((-0.33, 0.85), (-0.11, 1.0), (0.11, 0.95), (0.33, 0.75)):
            # a finger: a capsule of radius 0.1 from the palm's edge outwards
            x0, x1 = 0.35, 0.35 + length
            t = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
            d = np.hypot(x - (x0 + t * (x1 - x0)), y - offset) - 0.1
            dist = np.minimum(dist, d)
        edge = self.softness_px / self.size_px
        return np.clip(0.5 - dist / (2.0 * edge), 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class CaptureEffects:
    """Imperfections of a real capture (see the module docstring for each).

    vignetting: light lost at the corners (0..1). hand: a `Hand` or None. colour: RGB gains (e.g. (0.55, 0.85,
    1.0), greenish-blue water) or None for a grey image. haze: 0..1; haze_colour: RGB 0..1 of the scattered
    light. full_well: electrons at grey 255 (0: no shot noise). read_noise: grey levels.
    """

    vignetting: float = 0.0
    hand: Hand | None = None
    colour: tuple | None = None
    haze: float = 0.0
    haze_colour: tuple = (0.25, 0.55, 0.6)
    full_well: float = 0.0
    read_noise: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.vignetting < 1.0:
            raise ValueError(f"vignetting must be in [0, 1), got {self.vignetting!r}")
        if not 0.0 <= self.haze < 1.0:
            raise ValueError(f"haze must be in [0, 1), got {self.haze!r}")
        if self.full_well < 0 or self.read_noise < 0:
            raise ValueError("full_well and read_noise must be >= 0")
        for name in ("colour", "haze_colour"):
            c = getattr(self, name)
            if c is not None and (len(c) != 3 or min(c) < 0):
                raise ValueError(f"{name} must be three non-negative RGB values, got {c!r}")
        if self.hand is not None and not isinstance(self.hand, Hand):
            raise ValueError(f"hand must be a data_synth.capture.Hand, got {type(self.hand).__name__}")


def apply_capture_effects(
    image: Real[ArrayLike, "H W"], effects: CaptureEffects, seed: int = 0
) -> UInt8[np.ndarray, "H W"] | UInt8[np.ndarray, "H W 3"]:
    """uint8 image (H, W) or (H, W, 3) RGB from a float grey image (H, W) [grey levels] and `CaptureEffects`."""
    img = np.asarray(image, np.float64)
    if img.ndim != 2:
        raise ValueError(f"image must be a grey (H, W) array, got shape {img.shape}")
    if not isinstance(effects, CaptureEffects):
        raise ValueError(f"effects must be a CaptureEffects, got {type(effects).__name__}")
    rng = np.random.default_rng(seed)
    h, w = img.shape
    if effects.vignetting > 0:
        u, v = np.meshgrid(np.arange(w) - (w - 1) / 2.0, np.arange(h) - (h - 1) / 2.0)
        rho2 = (u * u + v * v) / (((w - 1) / 2.0) ** 2 + ((h - 1) / 2.0) ** 2)
        img = img * (1.0 - effects.vignetting * rho2 * rho2)
    colour = np.ones(3) if effects.colour is None else np.asarray(effects.colour, np.float64)
    rgb = img[..., None] * colour[None, None, :]
    if effects.hand is not None:
        cover = effects.hand.coverage(w, h)[..., None]
        skin = np.asarray(effects.hand.colour, np.float64) * colour  # the water tints the hand as well
        rgb = rgb * (1.0 - cover) + skin[None, None, :] * cover
    if effects.haze > 0:
        rgb = (1.0 - effects.haze) * rgb + effects.haze * 255.0 * np.asarray(effects.haze_colour)[
            None, None, :
        ]
    if effects.colour is None:
        rgb = rgb.mean(axis=-1, keepdims=True)  # a grey camera: one channel
    if effects.full_well > 0:
        electrons = rng.poisson(np.clip(rgb, 0.0, None) * (effects.full_well / 255.0))
        rgb = electrons * (255.0 / effects.full_well)
    if effects.read_noise > 0:
        rgb = rgb + rng.normal(0.0, effects.read_noise, rgb.shape)
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return out[..., 0] if effects.colour is None else out


@dataclasses.dataclass(frozen=True)
class CaptureScene:
    """A rendered-capture scene: the true camera (lens and port), board, poses [(rvec, tvec)], image size
    (W, H), effects, and the view with a hand over the board (or None)."""

    camera: object
    board: object
    poses: list
    image_size: tuple
    effects: CaptureEffects
    hand_view: int | None
    blur_px: float = 0.8

    def truth_dict(self) -> dict:
        """JSON-able truth: K, dist, port (normal, distance, ratio, layers), rvecs, tvecs, board, image size."""
        port = self.camera.port
        return dict(
            K=np.asarray(self.camera.K).tolist(),
            dist=np.asarray(self.camera.dist).tolist(),
            port=dict(
                normal=np.asarray(port.normal).tolist(),
                distance=float(port.distance),
                ratio=float(port.ratio),
                layers=[
                    [float(t), float(r)] for t, r in zip(port.thicknesses, port.layer_ratios, strict=True)
                ],
            ),
            rvecs=[np.asarray(r).tolist() for r, _ in self.poses],
            tvecs=[np.asarray(t).tolist() for _, t in self.poses],
            board=self.board.to_dict(),
            image_size=list(self.image_size),
            hand_view=self.hand_view,
        )


WINDOW_K = np.array([[760.0, 0.0, 323.5], [0.0, 760.0, 242.5], [0.0, 0.0, 1.0]])
WINDOW_DIST = np.array([-0.18, 0.12, 0.0, 0.0, 0.0])
WATER_TINT = CaptureEffects(
    vignetting=0.3, colour=(0.55, 0.85, 1.0), haze=0.12, full_well=1500.0, read_noise=1.5
)


def window_scene(
    n_views: int = 14,
    glass: tuple[float, float] | None = (0.005, 1.49),
    seed: int = 5,
    hand_view: int | None = 2,
    effects: CaptureEffects = WATER_TINT,
) -> CaptureScene:
    """A 648 x 486 camera behind a window into water, as in public real-image sets: lens WINDOW_K/WINDOW_DIST
    (known from an in-air step), the port 15 mm away tilted 3 degrees, `glass` (thickness [m], ratio) or None,
    a 9 x 6 chessboard of 25 mm squares at 0.35-0.8 m tilted up to 40 degrees, a hand in `hand_view`."""
    import flatport

    from .boards import BoardSpec
    from .views import random_board_poses, tilted_normal

    layers = () if glass is None else (tuple(glass),)
    port = flatport.FlatPort(tilted_normal(3.0, 30.0), 0.015, 1.333, layers=layers)
    camera = flatport.RefractiveCamera(WINDOW_K, WINDOW_DIST, port)
    board = BoardSpec("checkerboard", 9, 6, 0.025)
    size = (648, 486)
    poses = random_board_poses(
        n_views, camera, board.outline_points(), seed, distance=(0.35, 0.8), max_tilt_deg=40.0, image_size=size,
        margin_px=12,
    )  # fmt: skip
    return CaptureScene(camera, board, list(poses), size, effects, hand_view)
