"""Synchronised stereo tracks of a static textured scene seen from a moving rig, with the truth known: the rig
and its ports, every frame's rig pose and every scene point (the input of `calib.refine_from_scene`).

Frames: the world is the left camera's frame at frame 0. Frame v's rig pose is ref_from_world (rvec, t):
x_left = R(rvec) x_world + t (frame 0: zeros); the right camera follows by the rig, x_right = R x_left + t.
Points [m], pixels with the centre of the top-left pixel at (0, 0). The rig sweeps sideways and forward over a
rough surface (a floor seen at a slant, with relief), turning a few degrees, as a survey pass does. Features
are drawn on that surface where some frame's left camera sees them and observed in every (frame, camera) whose
image holds them; tracks seen fewer than `min_observations` times are dropped. Deterministic given `seed`.
"""

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

import flatport
from flatport._typing import ArrayLike, Real
from flatport.calib import SceneObservations, StereoRig

from .rig import _image_size
from .views import _project, _rotation_from_rvec, in_image

__all__ = ["MovingRigTracks", "moving_rig_tracks", "render_moving_rig", "scene_in_frame"]


@dataclasses.dataclass(frozen=True)
class MovingRigTracks:
    """The truth and the observations of `moving_rig_tracks`.

    rig: the true `StereoRig`; poses (V, 6): ref_from_world (rvec, t) per frame (frame 0 zeros); points (P, 3):
    the scene points in the world (left camera at frame 0) [m], row p is track p; observations: the noisy
    `calib.SceneObservations` (outliers included); true_pixels (N, 2): their noiseless pixels, row-matched;
    outliers (N,) bool: the observations displaced by a gross error; noise_px: the pixel noise's std."""

    rig: StereoRig
    poses: np.ndarray
    points: np.ndarray
    observations: SceneObservations
    true_pixels: np.ndarray
    outliers: np.ndarray
    noise_px: float


def _path(n_frames, sweep_m, advance_m, turn_deg, rng):
    """(V, 6) ref_from_world poses of a pass: the left camera centre moves sideways by sweep_m and forward
    by advance_m in all, turning about y and x by up to turn_deg (smooth, seeded)."""
    s = np.linspace(0.0, 1.0, n_frames)
    phase = rng.uniform(0, 2 * np.pi, 3)
    centres = np.stack(
        [sweep_m * s, 0.15 * sweep_m * np.sin(2 * np.pi * s + phase[0]), advance_m * s], axis=-1
    )
    turn = np.radians(turn_deg)
    angles = np.stack(
        [
            turn * 0.5 * np.sin(2 * np.pi * s + phase[1]),
            turn * np.sin(np.pi * s + phase[2]),
            np.zeros_like(s),
        ],
        axis=-1,
    )
    angles -= angles[:1]  # frame 0 is the world
    poses = np.zeros((n_frames, 6))
    for v in range(n_frames):
        R = _rotation_from_rvec(angles[v])  # world_from_ref's rotation
        poses[v, :3] = -angles[v]  # ref_from_world: the inverse rotation
        poses[v, 3:] = -R.T @ centres[v]
    poses[0] = 0.0
    return poses


def _project_exact(camera, points):
    """The camera's exact projection of (N, 3) points: on the host (`flatport.project_numpy`, no compilation)
    for a port of one interface, else `views._project`."""
    port = camera.port
    if len(port.thicknesses):
        return _project(camera, points)
    uv, ok = flatport.project_numpy(
        camera.K, camera.dist, np.asarray(port.normal), float(port.distance), float(port.ratio), points
    )
    return np.asarray(uv), np.asarray(ok)


def _to_ref(poses, points):
    """(V, P, 3): points (P, 3) in every frame's reference (left camera) frame."""
    R = np.stack([_rotation_from_rvec(p[:3]) for p in poses])
    return np.einsum("vij,pj->vpi", R, points) + poses[:, None, 3:]


def moving_rig_tracks(
    rig: StereoRig,
    n_frames: int = 8,
    n_points: int = 150,
    seed: int = 0,
    *,
    noise_px: float = 0.3,
    depth: tuple[float, float] = (1.0, 3.5),
    sweep_m: float = 0.8,
    advance_m: float = 0.3,
    turn_deg: float = 6.0,
    margin_px: float = 8,
    min_observations: int = 4,
    outlier_fraction: float = 0.0,
    outlier_px: tuple[float, float] = (8.0, 40.0),
) -> "MovingRigTracks":
    """Tracks of n_points scene features over n_frames synchronised stereo frames of a moving rig.

    Args:
        rig: the true `calib.StereoRig` (with its image_size). depth: (near, far) [m] of the features along the
            left camera's axis at the frame that spawns them (a rough surface: every feature its own depth).
        sweep_m, advance_m, turn_deg: the pass (sideways and forward travel [m] over the sequence, the turn).
        noise_px: Gaussian pixel noise (std, each coordinate); outlier_fraction of the observations are
            displaced by a gross error of outlier_px (min, max) [px] in a random direction.
        min_observations: tracks with fewer (frame, camera) observations are dropped (so P <= n_points).

    Returns: `MovingRigTracks`.
    """
    if not isinstance(rig, StereoRig):
        raise ValueError("rig must be a calib.StereoRig (e.g. data_synth.stereo_rig())")
    if int(n_frames) < 2 or int(n_points) < 1:
        raise ValueError(f"need n_frames >= 2 and n_points >= 1, got {n_frames} and {n_points}")
    size = _image_size(rig)
    path_seed, point_seed, noise_seed = np.random.SeedSequence(seed).spawn(3)
    rng = np.random.default_rng(path_seed)
    poses = _path(int(n_frames), float(sweep_m), float(advance_m), float(turn_deg), rng)

    # features: along the left camera's pinhole rays at a random frame, at a random depth, taken to the
    # world (where the exact projection puts them is what is observed; the pinhole only spreads them)
    prng = np.random.default_rng(point_seed)
    n_try = 3 * int(n_points)
    spawn = prng.integers(0, n_frames, n_try)
    pix = prng.uniform([margin_px, margin_px], [size[0] - 1 - margin_px, size[1] - 1 - margin_px], (n_try, 2))
    z = prng.uniform(depth[0], depth[1], n_try)
    in_ref = z[:, None] * (np.c_[pix, np.ones(n_try)] @ np.linalg.inv(np.asarray(rig.left.K)).T)
    R = np.stack([_rotation_from_rvec(p[:3]) for p in poses])
    world = np.einsum("nji,nj->ni", R[spawn], in_ref - poses[spawn, 3:])  # R^T (x - t)

    refs = _to_ref(poses, world)  # (V, P, 3)
    V, P = refs.shape[:2]
    uv = np.zeros((V, 2, P, 2))
    seen = np.zeros((V, 2, P), bool)
    for c in range(2):
        cams = refs.reshape(-1, 3) if c == 0 else rig.to_right(refs.reshape(-1, 3))
        u, good = _project_exact(rig.cameras[c], cams)
        good = good & (refs.reshape(-1, 3)[:, 2] > 0)
        uv[:, c] = u.reshape(V, P, 2)
        seen[:, c] = in_image(u, good, size, margin_px).reshape(V, P)
    keep = np.flatnonzero(seen.sum(axis=(0, 1)) >= int(min_observations))[: int(n_points)]
    world, uv, seen = world[keep], uv[:, :, keep], seen[:, :, keep]

    frame, camera, track = np.nonzero(seen)
    true_px = uv[frame, camera, track]
    nrng = np.random.default_rng(noise_seed)
    noisy = true_px + nrng.normal(0.0, float(noise_px), true_px.shape)
    outliers = nrng.random(len(frame)) < float(outlier_fraction)
    ang = nrng.uniform(0, 2 * np.pi, len(frame))
    mag = nrng.uniform(outlier_px[0], outlier_px[1], len(frame))
    noisy[outliers] += (mag[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1))[outliers]
    obs = SceneObservations(frame, camera, track, noisy)
    return MovingRigTracks(rig, poses, world, obs, true_px, outliers, float(noise_px))


def scene_in_frame(scene: Any, pose: Real[ArrayLike, "6"]) -> Any:
    """A `TexturedScene` given in the world, expressed in the rig's reference (left camera) frame of a frame
    with ref_from_world pose (rvec, t) (6,): its planes and ellipsoids moved, its solid texture turned with
    them (so the same surface point keeps its grey level). A height field's origin and frame move with it."""
    import jax.numpy as jnp

    from .scenes import Ellipsoid, HeightField, Plane, TexturedScene

    R = _rotation_from_rvec(np.asarray(pose[:3], np.float64))
    t = np.asarray(pose[3:], np.float64)
    surfaces = []
    for s in scene.surfaces:
        if isinstance(s, Plane):
            n = R @ np.asarray(s.normal)
            surfaces.append(Plane(jnp.asarray(n), jnp.asarray(float(s.offset) + n @ t)))
        elif isinstance(s, Ellipsoid):
            surfaces.append(
                Ellipsoid(jnp.asarray(R @ np.asarray(s.centre) + t), jnp.asarray(R @ np.asarray(s.rotation)),
                          s.semi_axes)
            )  # fmt: skip
        elif isinstance(s, HeightField):
            surfaces.append(
                HeightField(jnp.asarray(R @ np.asarray(s.origin) + t), jnp.asarray(R @ np.asarray(s.frame)),
                            s.amplitudes, s.wavevectors, s.phases)
            )  # fmt: skip
        else:
            raise ValueError(
                f"scene_in_frame moves planes, ellipsoids and height fields, got a {type(s).__name__}"
            )
    tex = scene.texture
    rot = (
        np.asarray(tex.rotations) @ R.T
    )  # (O, 3, 3): q = x_world rot_o^T / cell + off, x_world = R^T (x - t)
    off = np.asarray(tex.offsets) - np.einsum("oij,j->oi", rot, t) / np.asarray(tex.cells)[:, None]
    texture = type(tex)(
        tex.lattices, jnp.asarray(rot), jnp.asarray(off), tex.cells, tex.weights, tex.contrast
    )
    return TexturedScene(tuple(surfaces), texture, scene.water_grey)


def render_moving_rig(
    rig: StereoRig,
    scene: Any,
    poses: Real[ArrayLike, "V 6"],
    optics: Any = None,
    *,
    supersample: int = 2,
    radiance: bool = False,
) -> Sequence[Any]:
    """Render a world `scene` (a `TexturedScene` of planes, ellipsoids, height fields) from a moving rig: one
    `scenes.StereoPair` per ref_from_world pose (V, 6), each with its exact depth maps. optics: a
    `render.Optics` (its noise seed advanced per frame); radiance: as `scenes.render_stereo_pair`."""
    import dataclasses as dc

    from .render import Optics
    from .scenes import render_stereo_pair

    base = Optics() if optics is None else optics
    out = []
    for v, pose in enumerate(np.asarray(poses, np.float64)):
        opt = dc.replace(base, seed=(base.seed, v) if not isinstance(base.seed, tuple) else (*base.seed, v))
        out.append(
            render_stereo_pair(
                rig, scene_in_frame(scene, pose), opt, supersample=supersample, radiance=radiance
            )
        )
    return out
