"""From image pairs to 3D: refractive epipolar curves, sparse matching and dense stereo against the pinhole
practice, on rendered textured scenes with exact depth.

`run_dense_bench(out_dir, quick=False) -> dict` of tables (the `dense` section of python -m benchmarks).

- epipolar: on the typical rig (stereo_rig(0.2), 1280 x 960), how far each left pixel's exact epipolar
  curve departs from its best straight line, over a 9 x 7 grid of left pixels; raw pixels (what a matcher on
  the raw images sees) and with the right lens' distortion removed (the pinhole practice's epipolar line
  after cv2.undistortPoints: refraction alone).
- matching: SIFT, Lowe's ratio test, then either flatport's refractive epipolar test (3 sigma, sigma 1 px,
  the calibrated rig) or a fundamental matrix by RANSAC (cv2.findFundamentalMat on undistorted keypoints,
  threshold 1 or 3 px), on the same candidates. A candidate is correct when its right keypoint lies within
  2 px of the exact image of the left keypoint's surface point (ray traced in the scene, visible in both).
  Precision: correct kept / kept; recall: correct kept / correct candidates.
- dense: three approaches on the same pairs, errors against the exact depth (z, left frame):
  pinhole_sgbm: a pinhole rig calibrated in water (cv2.calibrateCamera + stereoCalibrate on 25 rendered-
    geometry board views, as a pinhole user would), cv2.stereoRectify, StereoSGBM, points from the
    rectified disparity by the pinhole (z = f B / d, rotated back by R1^T).
  sgbm_exact: that disparity's pixel pairs mapped back to the raw images (the rectification maps) and
    triangulated with flatport's exact refined triangulation.
  flatport: reconstruct.dense_stereo (depth_range 0.5-4 m, coarse="sweep": the plane sweep, defaults otherwise).
  Per depth band of the truth: median and 90th percentile of |z - z_true| / z_true, the bias (mean signed
  relative error) and its standard error (from the means of 32 x 32 pixel blocks, as neighbouring pixels
  share windows), the share of the band's pixels with a valid depth. Time per pair: wall clock in this
  process; flatport's first call includes its compilation (cold), later calls reuse it (warm); the CPU
  seconds of the process beside it (on a shared machine the wall clock waits for the cores; on 2 free
  cores the wall time of a parallel kernel approaches CPU / 2). sgbm_exact's time includes the SGBM.
- dense_bias_over_seeds: flatport's bias on the target plane over independent texture and noise seeds, its
  standard error from the spread across seeds.
"""

import os
import time

import jax
import numpy as np

from flatport import opencv_adapter as cvad
from flatport import reconstruct
from flatport.data_synth import (
    checkerboard_points,
    fish_scene,
    render_stereo_pair,
    scaled_rig,
    scene_points,
    stereo_rig,
    stereo_views,
    terrain_scene,
    textured_plane,
)

DEPTH_RANGE = (0.5, 4.0)
BANDS = ((0.5, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0))
BLOCK = 32
QUICK_SCENES = ("plane 1.4-3.6 m", "terrain", "fish + background")
OPTICS = dict(supersample=2, blur_px=0.5, noise_std=1.0)


def _scenes():
    return [
        ("plane 0.6-1.1 m", textured_plane(0.8, 30.0, seed=1), OPTICS),
        ("plane 1.4-3.6 m", textured_plane(2.0, 45.0, seed=2), OPTICS),
        ("plane 2.6-4.4 m", textured_plane(3.3, 30.0, seed=3), OPTICS),
        (
            "plane 1.4-3.6 m, haze",
            textured_plane(2.0, 45.0, seed=2),
            dict(OPTICS, attenuation_per_m=0.3, haze=90),
        ),
        ("terrain", terrain_scene(2.0, seed=4), OPTICS),
        ("fish + background", fish_scene(1.2, 2.6, seed=5), OPTICS),
    ]


# ------------------------------------------------------------------ epipolar curves


def epipolar_rows(rig):
    w, h = rig.image_size
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    grid = np.c_[gu.ravel(), gv.ravel()]
    rows = []
    for zr in ((0.3, 100.0), (0.5, 4.0)):
        for und in (False, True):
            dep = reconstruct.epipolar_departure(rig, grid, zr, rig.image_size, undistorted=und)
            rows.append(
                dict(
                    depths_m=f"{zr[0]}-{zr[1]:g}",
                    pixels="undistorted (refraction alone)" if und else "raw",
                    median_px=float(np.nanmedian(dep)),
                    p90_px=float(np.nanpercentile(dep, 90)),
                    max_px=float(np.nanmax(dep)),
                    grid_pixels=int(np.isfinite(dep).sum()),
                )
            )
    return rows


# ------------------------------------------------------------------ sparse matching


def _truth_right(rig, scene, uv_left):
    """Exact right pixels of the left pixels' surface points, and whether the right camera sees them."""
    X, hit = scene_points(rig, scene, uv_left, "left")
    uvr = np.asarray(rig.right.project(np.where(hit[:, None], X, 1.0) @ rig.R.T + rig.t))
    ok = hit & np.all(np.isfinite(uvr), axis=1)
    Xr, hit_r = scene_points(rig, scene, np.where(ok[:, None], uvr, 0.0), "right")
    return uvr, ok & hit_r & (np.linalg.norm(Xr - X, axis=1) < 1e-3 * np.abs(X[:, 2]))


def matching_rows(rig, pairs, ratios=(0.8, 0.95)):
    rows = []
    for name, scene, pair in pairs:
        for ratio in ratios:
            t0 = time.perf_counter()
            m = reconstruct.match_features(rig, pair.left, pair.right, ratio=ratio, k_sigma=3.0, sigma_px=1.0)
            dt = time.perf_counter() - t0
            c = m.candidates
            uvr, seen = _truth_right(rig, scene, m.keypoints_left[c[:, 0]])
            correct = seen & (np.linalg.norm(m.keypoints_right[c[:, 1]] - uvr, axis=1) <= 2.0)
            kept = np.isin(np.arange(len(c)), np.flatnonzero(m.candidate_epipolar_px <= 3.0 * np.sqrt(2.0)))
            ul = cvad.undistort_pixels(m.keypoints_left[c[:, 0]], rig.left.K, rig.left.dist)
            ur = cvad.undistort_pixels(m.keypoints_right[c[:, 1]], rig.right.K, rig.right.dist)
            tests = [("flatport epipolar curve, 3 sigma", kept, dt)]
            for thr in (1.0, 3.0):
                t1 = time.perf_counter()
                _, mask = cvad.find_fundamental_ransac(ul, ur, thr, seed=0)
                tests.append((f"F RANSAC {thr:g} px", mask, time.perf_counter() - t1))
            for test, acc, seconds in tests:
                tp = int(np.sum(acc & correct))
                rows.append(
                    dict(
                        scene=name,
                        ratio=ratio,
                        candidates=len(c),
                        correct_candidates=int(correct.sum()),
                        test=test,
                        kept=int(acc.sum()),
                        precision=tp / max(int(acc.sum()), 1),
                        recall=tp / max(int(correct.sum()), 1),
                        seconds=seconds,
                    )
                )
    return rows


# ------------------------------------------------------------------ dense stereo: the pinhole practice


def pinhole_rig(rig, seed=41):
    """A pinhole stereo calibration in water, as the pinhole practice does it (cv2 on board views)."""
    board = checkerboard_points(9, 6, 0.04)
    views = stereo_views(rig, board, 25, seed, distance=(0.6, 2.5), noise_px=0.2)
    size = rig.image_size
    c1 = cvad.calibrate_camera(views.object_points, views.image_points_left, size)
    c2 = cvad.calibrate_camera(views.object_points, views.image_points_right, size)
    return cvad.stereo_calibrate(
        views.object_points, views.image_points_left, views.image_points_right,
        c1["K"], c1["dist"], c2["K"], c2["dist"], size,
    )  # fmt: skip


class PinholeSGBM:
    """Rectification (maps once per rig) and StereoSGBM over the disparities of DEPTH_RANGE."""

    def __init__(self, st, size):
        self.size = size
        self.rect = cvad.stereo_rectify(st["K1"], st["d1"], st["K2"], st["d2"], size, st["R"], st["T"])
        self.maps_l = cvad.rectify_maps(st["K1"], st["d1"], self.rect["R1"], self.rect["P1"], size)
        self.maps_r = cvad.rectify_maps(st["K2"], st["d2"], self.rect["R2"], self.rect["P2"], size)
        P2 = self.rect["P2"]
        self.f, self.fb = P2[0, 0], -P2[0, 3]  # d = f B / z
        self.d_lo = int(np.floor(0.9 * self.fb / DEPTH_RANGE[1]))
        self.d_n = int(np.ceil(1.1 * self.fb / DEPTH_RANGE[0])) - self.d_lo

    def disparity(self, left, right):
        a = cvad.remap(left, *self.maps_l)
        b = cvad.remap(right, *self.maps_r)
        return cvad.stereo_sgbm(a, b, self.d_lo, self.d_n, block_size=5)

    def pinhole_points(self, disp):
        """Points (N, 3) in the left camera frame from the rectified disparity, and the rectified pixels."""
        v, u = np.nonzero(np.isfinite(disp))
        d = disp[v, u]
        P1 = self.rect["P1"]
        z = self.fb / d
        x = (u - P1[0, 2]) * z / P1[0, 0]
        y = (v - P1[1, 2]) * z / P1[1, 1]
        X_rect = np.stack([x, y, z], -1)
        return X_rect @ self.rect["R1"], u, v, d

    def raw_pixels(self, u, v, d):
        """Raw left and right pixels of rectified left pixels (u, v) with disparities d."""
        left = np.stack([self.maps_l[0][v, u], self.maps_l[1][v, u]], -1).astype(np.float64)
        ur = u - d
        u0 = np.clip(np.floor(ur).astype(int), 0, self.size[0] - 2)
        f = (ur - u0)[:, None]
        mr = np.stack(self.maps_r, -1).astype(np.float64)
        right = (1 - f) * mr[v, u0] + f * mr[v, u0 + 1]
        return left, right


# ------------------------------------------------------------------ dense stereo: error statistics


def _band_stats(rel, z_true, u, v, band):
    """Statistics of relative errors rel (valid entries) at pixels (u, v) whose truth lies in the band."""
    sel = (z_true >= band[0]) & (z_true < band[1]) & np.isfinite(rel)
    e = rel[sel]
    if e.size < 10:
        return dict(median_pct=None, p90_pct=None, bias_pct=None, bias_se_pct=None, n=int(e.size))
    keys = (v[sel] // BLOCK) * 100_000 + u[sel] // BLOCK
    _, inv = np.unique(keys, return_inverse=True)
    means = np.bincount(inv, e) / np.bincount(inv)
    se = float(np.std(means, ddof=1) / np.sqrt(len(means))) if len(means) > 1 else np.nan
    return dict(
        median_pct=100 * float(np.median(np.abs(e))),
        p90_pct=100 * float(np.percentile(np.abs(e), 90)),
        bias_pct=100 * float(np.mean(e)),
        bias_se_pct=100 * se,
        n=int(e.size),
    )


def _rows_for(scene_name, method, rel, z_true, u, v, gt_map):
    rows = []
    for band in BANDS:
        total = int(np.sum((gt_map >= band[0]) & (gt_map < band[1])))
        if total == 0:
            continue
        s = _band_stats(rel, z_true, u, v, band)
        share = min(1.0, s["n"] / total)
        rows.append(
            dict(scene=scene_name, method=method, depth_m=f"{band[0]}-{band[1]}", **s, valid_share=share)
        )
    return rows


def dense_rows(rig, pairs, pin):
    rows = []
    times = {"pinhole_sgbm": [], "sgbm_exact": [], "flatport": []}
    cpu = {k: [] for k in times}
    for name, scene, pair in pairs:
        gt = pair.depth_left
        t0, c0 = time.perf_counter(), time.process_time()
        disp = pin.disparity(pair.left, pair.right)
        Xp, ur, vr, d = pin.pinhole_points(disp)
        t_sgbm, c_sgbm = time.perf_counter() - t0, time.process_time() - c0
        uv_l, uv_r = pin.raw_pixels(ur, vr, d)
        t1, c1 = time.perf_counter(), time.process_time()
        tri = reconstruct.triangulate(rig, uv_l, uv_r, method="refined")
        jax.block_until_ready(tri.points)  # numpy in, numpy out: already there; jax arrays: wait
        t_exact, c_exact = t_sgbm + time.perf_counter() - t1, c_sgbm + time.process_time() - c1
        X_true, hit = scene_points(rig, scene, uv_l, "left")
        z_true = np.where(hit, X_true[:, 2], np.nan)
        ul, vl = np.rint(uv_l[:, 0]).astype(int), np.rint(uv_l[:, 1]).astype(int)
        rows += _rows_for(name, "pinhole_sgbm", Xp[:, 2] / z_true - 1, z_true, ul, vl, gt)
        z_exact = np.where(np.asarray(tri.valid), np.asarray(tri.points)[:, 2], np.nan)
        rows += _rows_for(name, "sgbm_exact", z_exact / z_true - 1, z_true, ul, vl, gt)
        t2, c2 = time.perf_counter(), time.process_time()
        res = reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTH_RANGE, coarse="sweep")
        t_fp, c_fp = time.perf_counter() - t2, time.process_time() - c2
        vv, uu = np.mgrid[0 : gt.shape[0], 0 : gt.shape[1]]
        rel = (res.depth / gt - 1).ravel()
        rows += _rows_for(name, "flatport", rel, gt.ravel(), uu.ravel(), vv.ravel(), gt)
        for key, wall, used in (
            ("pinhole_sgbm", t_sgbm, c_sgbm),
            ("sgbm_exact", t_exact, c_exact),
            ("flatport", t_fp, c_fp),
        ):
            times[key].append(wall)
            cpu[key].append(used)
    size = f"{rig.image_size[0]}x{rig.image_size[1]}"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    speed = [
        dict(
            method=m,
            image=size,
            cores=cores,
            first_pair_s=t[0],
            median_later_pairs_s=float(np.median(t[1:])) if len(t) > 1 else None,
            median_later_pairs_cpu_s=float(np.median(cpu[m][1:])) if len(t) > 1 else None,
            load_average=os.getloadavg()[0],
        )
        for m, t in times.items()
    ]
    return rows, speed


def bias_seed_rows(rig, n_seeds, **options):
    """flatport's bias on the target plane (1.4-3.6 m) over independent texture and noise seeds: the mean
    signed relative error per seed and band, then their mean and its standard error across seeds (seeds are
    independent, whatever the spatial correlation of the errors within one image). options: dense_stereo's
    (e.g. coarse="sgbm")."""
    bands = ((1.0, 2.0), (2.0, 3.0), (1.0, 3.0))
    per = {b: [] for b in bands}
    for k in range(n_seeds):
        pair = render_stereo_pair(rig, textured_plane(2.0, 45.0, seed=100 + k), seed=200 + k, **OPTICS)
        res = reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTH_RANGE, **options)
        rel = res.depth / pair.depth_left - 1
        for b in bands:
            sel = res.valid & (pair.depth_left >= b[0]) & (pair.depth_left < b[1])
            per[b].append(float(np.mean(rel[sel])))
    rows = []
    for b, m in per.items():
        mean, se = float(np.mean(m)), float(np.std(m, ddof=1) / np.sqrt(len(m)))
        rows.append(
            dict(
                depth_m=f"{b[0]}-{b[1]}",
                seeds=len(m),
                bias_pct=100 * mean,
                se_pct=100 * se,
                bias_over_se=mean / se if se > 0 else None,
                per_seed_pct=", ".join(f"{100 * x:+.5f}" for x in m),
            )
        )
    return rows


def run_dense_bench(out_dir=None, quick=False) -> dict:
    del out_dir
    full = stereo_rig(baseline=0.2)
    rig = scaled_rig(full, 0.5) if quick else full
    out = {"epipolar": epipolar_rows(full)}
    scenes = [s for s in _scenes() if s[0] in QUICK_SCENES] if quick else _scenes()
    pairs = [(n, s, render_stereo_pair(rig, s, seed=i, **o)) for i, (n, s, o) in enumerate(scenes)]
    out["matching"] = matching_rows(rig, [p for p in pairs if "haze" not in p[0]][: 3 if not quick else 2])
    pin = PinholeSGBM(pinhole_rig(rig), rig.image_size)
    out["dense"], out["dense_speed"] = dense_rows(rig, pairs, pin)
    out["dense_bias_over_seeds"] = bias_seed_rows(rig, 3 if quick else 12, coarse="sweep")
    return out
