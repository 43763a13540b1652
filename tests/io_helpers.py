"""Rigs and the peers' own projection equations for the tests of flatport.io (tests/test_io_*.py).

Each peer projection here is written from the peer's documented equations (the docstrings of flatport/io's
modules cite the files), independently of flatport's projection, so that "the same pixel through both" tests
the conversion and not one implementation against itself.
"""

import numpy as np

import flatport
from flatport.calib import Rig


def rotation(rvec):
    """Rodrigues, written out (numpy)."""
    r = np.asarray(rvec, np.float64)
    th = np.linalg.norm(r)
    if th == 0:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def rig_behind_plane(m, D, ratio, layers, Ks, dists, centres, rvecs, image_size):
    """Cameras (cam_from_ref R = rotation(rvec), centre C) behind one plane {m . X = D} of the reference frame
    (m into the water), each camera's port that plane in its own frame."""
    m = np.asarray(m, np.float64) / np.linalg.norm(m)
    cams, Rs, ts = [], [], []
    for K, dist, C, rv in zip(Ks, dists, centres, rvecs, strict=True):
        R = rotation(rv)
        C = np.asarray(C, np.float64)
        cams.append(
            flatport.RefractiveCamera(K, dist, flatport.FlatPort(R @ m, D - m @ C, ratio, layers=layers))
        )
        Rs.append(R)
        ts.append(-R @ C)
    return Rig(cams, Rs, ts, image_size)


def tank_rig(distorted=True, centred=False):
    """Three cameras 0.45-0.55 m before an aquarium wall (10 mm glass, water), the reference frame's origin in
    the water 0.25 m behind the wall (as OpenPTV places it): the wall is {z = -0.25}, cameras at z ~ -0.8."""
    W, H = 1280, 1024
    Ks, dists = [], []
    for c in range(3):
        cx, cy = (W / 2, H / 2) if centred else (W / 2 + 7.3 - 3 * c, H / 2 - 4.1 + c)
        Ks.append(np.array([[1400.0 + 10 * c, 0.0, cx], [0.0, 1400.0 + 10 * c, cy], [0.0, 0.0, 1.0]]))
        dists.append([-0.12, 0.07, 3e-4, -2e-4, 0.01] if distorted else [])
    centres = [[-0.2, 0.02, -0.8], [0.0, -0.03, -0.75], [0.21, 0.0, -0.78]]
    rvecs = [[0.02, -0.25, 0.01], [-0.03, 0.0, 0.02], [0.01, 0.26, -0.01]]
    return rig_behind_plane(
        [0.02, -0.01, 1.0], -0.25, 1.333, ((0.01, 1.49),), Ks, dists, centres, rvecs, (W, H)
    )


def scene_points(rig, n=200, seed=0, centre=(0.0, 0.0, 0.0), half=(0.12, 0.1, 0.15)):
    """(n, 3) reference-frame points in the box centre +- half [m], kept where every camera sees them inside
    its image."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(centre) + rng.uniform(-1.0, 1.0, (n, 3)) * np.asarray(half)
    ok = np.ones(n, bool)
    W, H = rig.image_size
    for c, cam in enumerate(rig.cameras):
        uv = np.asarray(cam.project(rig.points_in_camera(pts, c)))
        ok &= (
            np.all(np.isfinite(uv), axis=1)
            & (uv[:, 0] > 0)
            & (uv[:, 0] < W)
            & (uv[:, 1] > 0)
            & (uv[:, 1] < H)
        )
    return pts[ok]


def pixels(rig, c, pts):
    return np.asarray(rig.cameras[c].project(rig.points_in_camera(pts, c)))


def opencv_distort(x, y, d):
    """OpenCV's distortion (k1, k2, p1, p2, k3), written out."""
    d = np.concatenate([np.asarray(d, np.float64), np.zeros(5)])[:5]
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    return x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y


def snell_planar_offset(depths, indices, r):
    """The ray through parallel layers (vertical extents `depths` (..., L), indices `indices` (L,), first = camera
    side) that advances r (...) sideways: the ray invariant p = n_j sin(theta_j) with sum_j depth_j tan(theta_j)
    = r, by bisection then Newton in float64 (to the last bit), for all rows at once; the first layer's
    tan(theta) (...)."""
    depths, indices = np.asarray(depths, np.float64), np.asarray(indices, np.float64)
    r = np.asarray(r, np.float64)

    def f(p):
        return np.sum(depths * p[..., None] / np.sqrt(indices**2 - p[..., None] ** 2), axis=-1) - r

    lo = np.zeros(np.broadcast_shapes(depths.shape[:-1], r.shape))
    hi = np.full(lo.shape, float(indices.min()) * (1 - 1e-15))
    for _ in range(80):  # the bracket [0, n_min) halves to below an ulp of p
        mid = 0.5 * (lo + hi)
        below = f(mid) < 0
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    p = 0.5 * (lo + hi)
    for _ in range(3):
        fp = np.sum(depths * indices**2 / (indices**2 - p[..., None] ** 2) ** 1.5, axis=-1)
        p = p - f(p) / fp
    return p / np.sqrt(indices[0] ** 2 - p * p)


def vector_snell(v, normal, n_from, n_to):
    """Unit directions (N, 3) after refraction of unit rows v (N, 3) at a plane with unit normal (3,) along the
    propagation."""
    r = n_from / n_to
    c = (v @ normal)[:, None]
    return r * v + (np.sqrt(1.0 - r * r * (1.0 - c * c)) - r * c) * normal[None, :]


def down_rig(distorted=True):
    """Three cameras about 1 m above a slightly tilted water surface (AquaCal's setting: the reference frame's
    +z points down into the water), the reference frame camera 0's."""
    W, H = 1920, 1080
    Ks = [
        np.array([[1660.0 + 5 * c, 0.0, 959.5 + c], [0.0, 1661.0, 539.5 - c], [0.0, 0.0, 1.0]])
        for c in range(3)
    ]
    dists = [[-0.05, 0.02, 1e-4, -2e-4, 0.003] if distorted else [] for _ in range(3)]
    centres = [[0.0, 0.0, 0.0], [0.15, 0.01, -0.003], [-0.14, 0.02, 0.002]]
    rvecs = [[0.0, 0.0, 0.0], [0.01, -0.02, 0.08], [-0.01, 0.015, -0.06]]
    return rig_behind_plane([0.03, -0.02, 1.0], 1.03, 1.333, (), Ks, dists, centres, rvecs, (W, H))
