"""A lab's four-camera tank rig: two cameras behind each of two glass walls, one view each of a dot target on
three depths (the scene of issue 25).

Frames (metres): the tank frame has its origin at the target's centre, y down, z from the cameras' side into the
tank. Wall w's normal (from the cameras into the water) is turned about y by -30 degrees (wall_a) or +30
degrees (wall_b), so the two walls meet at 60 degrees in front of the target, as the windows of a polygonal
tank. Each wall is a 6 mm glass slab (ratio 1.49) then water (1.333); its first interface is `wall_gap` from
the cameras' mean position along its normal. The cameras sit `target_distance` from the target along the
wall's normal, `spacing` apart along the wall, their optical axes through the target's centre. The reference
frame is cam1's OpenCV camera frame: cam_from_ref of cam1 is the identity, x_cam = R x_ref + t.
The target: `DOT_COLS` x `DOT_ROWS` dots `DOT_PITCH` apart in the board's x-y plane, in three bands of columns
at depths 0, 8 and 16 mm (board z, away from the cameras); its pose ref_from_board. Two cameras (cam2, cam4)
do not see the outer third of the dots on their side (a bracket hides them). Pixel noise: i.i.d. Gaussian,
per camera a std drawn uniform in `noise_px`.
"""

import dataclasses

import numpy as np

import flatport

from .views import WATER_RATIO, _project, _rvec, in_image

__all__ = ["LabRig", "lab_rig_scene"]

DOT_COLS, DOT_ROWS, DOT_PITCH = 12, 9, 0.012
TARGET_DEPTHS = (0.0, 0.008, 0.016)
GLASS = (0.006, 1.49)
IMAGE_SIZE = (1280, 1024)
FOCAL_PX = 1800.0
WALLS = {"wall_a": -30.0, "wall_b": 30.0}
CAMERAS_OF = {"wall_a": ("cam1", "cam2"), "wall_b": ("cam3", "cam4")}
HIDDEN = {"cam2": "right", "cam4": "left"}  # which third of the columns a camera does not see


@dataclasses.dataclass(frozen=True)
class LabRig:
    """The scene: cameras name -> true `RefractiveCamera` (its wall in its own frame); cam_from_ref name ->
    (R, t); ports: wall name -> its cameras (as `calibrate_rig`'s ports= takes it); walls: wall name -> the
    true `FlatPort` in the frame of its first camera (the frame `calibrate_rig` gives a port in; in cam1's
    frame wall_b's plane has d < 0, cam1 being on its water side); frames: one frame, name -> (object_points (m, 3), image_points
    (m, 2)); true_image_points: the same without noise; ref_from_board: [(rvec, tvec)]; noise_px: name ->
    the std used; image_size (W, H)."""

    cameras: dict
    cam_from_ref: dict
    ports: dict
    walls: dict
    frames: list
    true_image_points: list
    ref_from_board: list
    noise_px: dict
    image_size: tuple

    @property
    def in_air(self):
        """name -> (K, dist), as `calib.calibrate_rig` takes it."""
        return {n: (np.asarray(c.K), np.asarray(c.dist)) for n, c in self.cameras.items()}


def dot_target():
    """(M, 3) dot centres of the three-depth target in the board frame [m], centred in x and y."""
    i, j = np.meshgrid(np.arange(DOT_COLS), np.arange(DOT_ROWS))
    i, j = i.ravel(), j.ravel()
    band = np.minimum(3 * i // DOT_COLS, 2)
    x = (i - (DOT_COLS - 1) / 2) * DOT_PITCH
    y = (j - (DOT_ROWS - 1) / 2) * DOT_PITCH
    return np.stack([x, y, np.asarray(TARGET_DEPTHS)[band]], axis=-1)


def _look_at(centre, target, roll):
    """cam_from_tank rotation of a camera at `centre` whose optical axis passes through `target`, rolled."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R


def lab_rig_scene(
    seed: int = 0,
    *,
    target_distance: float = 0.45,
    wall_gap: float = 0.06,
    spacing: float = 0.10,
    noise_px: tuple[float, float] = (0.7, 1.0),
) -> LabRig:
    """The lab's rig (module docstring) with poses jittered and noise drawn from numpy's default_rng(seed)."""
    for name, v in (("target_distance", target_distance), ("wall_gap", wall_gap), ("spacing", spacing)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0 [m], got {v!r}")
    if not wall_gap + GLASS[0] < target_distance - max(TARGET_DEPTHS):
        raise ValueError("wall_gap must leave the glass in front of the target (wall_gap + 6 mm < distance)")
    lo, hi = noise_px
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise ValueError(f"noise_px must be a (low, high) range of pixel stds > 0, got {noise_px!r}")
    rng = np.random.default_rng(seed)
    K = np.array(
        [[FOCAL_PX, 0.0, (IMAGE_SIZE[0] - 1) / 2], [0.0, FOCAL_PX, (IMAGE_SIZE[1] - 1) / 2], [0, 0, 1.0]]
    )
    tank_from_board_R = _rotation_about_y(np.radians(rng.uniform(-5, 5)))
    tank_from_board_t = rng.normal(0.0, 0.005, 3)
    target = tank_from_board_t
    cam_from_tank, cams = {}, {}
    for wall, az in WALLS.items():
        u = np.array([np.sin(np.radians(az)), 0.0, np.cos(np.radians(az))])  # into the water
        along = np.array([np.cos(np.radians(az)), 0.0, -np.sin(np.radians(az))])
        h = -target_distance + wall_gap  # the wall's plane {u . X = h}
        for k, name in enumerate(CAMERAS_OF[wall]):
            centre = -target_distance * u + (k - 0.5) * spacing * along + rng.normal(0.0, 0.003, 3)
            R = _look_at(centre, target, rng.uniform(-0.05, 0.05))
            t = -R @ centre
            n = R @ u
            port = flatport.FlatPort(n, h + n @ t, WATER_RATIO, layers=(GLASS,))
            cams[name] = flatport.RefractiveCamera(K, np.zeros(5), port)
            cam_from_tank[name] = (R, t)
    names = [n for w in WALLS for n in CAMERAS_OF[w]]
    R0, t0 = cam_from_tank[names[0]]
    cam_from_ref = {}
    for n in names:
        R, t = cam_from_tank[n]
        Rr = R @ R0.T
        cam_from_ref[n] = (Rr, t - Rr @ t0)
    walls = {wall: cams[CAMERAS_OF[wall][0]].port for wall in WALLS}
    obj = dot_target()
    in_ref = (obj @ tank_from_board_R.T + tank_from_board_t) @ R0.T + t0
    ref_R = R0 @ tank_from_board_R
    pose = (_rvec(ref_R), R0 @ tank_from_board_t + t0)
    x_board = obj[:, 0]
    edge = (2 * DOT_COLS / 3 - 0.5 - (DOT_COLS - 1) / 2) * DOT_PITCH  # between the 2nd and 3rd bands
    frame, clean, stds = {}, {}, {}
    for n in names:
        Rc, tc = cam_from_ref[n]
        uv, ok = _project(cams[n], in_ref @ Rc.T + tc)
        ok = in_image(uv, ok, IMAGE_SIZE, 2)
        if HIDDEN.get(n) == "right":
            ok &= x_board < edge
        elif HIDDEN.get(n) == "left":
            ok &= x_board > -edge
        stds[n] = float(rng.uniform(lo, hi))
        frame[n] = (obj[ok].copy(), uv[ok] + rng.normal(0.0, stds[n], (int(ok.sum()), 2)))
        clean[n] = uv[ok]
    ports = {w: CAMERAS_OF[w] for w in WALLS}
    return LabRig(cams, cam_from_ref, ports, walls, [frame], [clean], [pose], stds, IMAGE_SIZE)


def _rotation_about_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def two_positions_scene(seed=0, *, near=0.03, far=0.25, back=0.40, noise_px=1.0, far_first=True):
    """One camera photographing a chessboard against a tank's back glass from two positions behind the front
    wall (a newcomer's two-camera rig, issue 25): `near` and `far` [m] from the wall, the board `back` [m]
    behind it, the wall 6 mm glass. Returns (in_air {name: (K, dist)}, frames, truth {name: camera},
    cam_from_ref {name: (R, t)}, ref_from_board [(rvec, tvec)]); with far_first the farther camera is the
    first (the reference)."""
    rng = np.random.default_rng(seed)
    K = np.array([[1500.0, 0.0, 639.5], [0.0, 1500.0, 511.5], [0.0, 0.0, 1.0]])
    obj = np.stack(np.meshgrid(np.arange(9) * 0.025, np.arange(6) * 0.025), -1).reshape(-1, 2)
    obj = np.column_stack([obj - obj.mean(axis=0), np.zeros(len(obj))])
    u = np.array([0.0, 0.0, 1.0])  # the wall {z = 0} in the tank frame, water at z > 0
    cams, poses = {}, {}
    order = (("far", far), ("near", near)) if far_first else (("near", near), ("far", far))
    for name, gap in order:
        centre = np.array([rng.normal(0.0, 0.02), rng.normal(0.0, 0.02), -gap])
        R = _look_at(centre, np.array([0.0, 0.0, back]), rng.uniform(-0.03, 0.03))
        t = -R @ centre
        n = R @ u
        cams[name] = flatport.RefractiveCamera(
            K, np.zeros(5), flatport.FlatPort(n, n @ t, WATER_RATIO, (GLASS,))
        )
        poses[name] = (R, t)
    names = list(cams)
    R0, t0 = poses[names[0]]
    board_R = _rotation_about_y(np.radians(rng.uniform(-3, 3)))
    in_tank = obj @ board_R.T + np.array([0.0, 0.0, back])
    frame, cam_from_ref = {}, {}
    for n in names:
        R, t = poses[n]
        Rr = R @ R0.T
        cam_from_ref[n] = (Rr, t - Rr @ t0)
        uv, ok = _project(cams[n], in_tank @ R.T + t)
        ok = in_image(uv, ok, IMAGE_SIZE, 2)
        frame[n] = (obj[ok].copy(), uv[ok] + rng.normal(0.0, noise_px, (int(ok.sum()), 2)))
    pose = (_rvec(R0 @ board_R), R0 @ np.array([0.0, 0.0, back]) + t0)
    return {n: (K, np.zeros(5)) for n in names}, [frame], cams, cam_from_ref, [pose]
