"""Two-eye triangulation benchmark: accuracy against the Cramer-Rao bound, fish lengths, the pinhole-in-water
practice's distance-dependent bias, and speed (midpoint / refined pairs per second, AquaCal beside them).

`run_triangulate_bench(out_dir, quick=False) -> dict` writes triangulate_bench.json and .md into out_dir.
Speed: medians of >= 5 warm runs at N = 1M (quick: 64k), on one CPU device and, in a subprocess with
XLA_FLAGS=--xla_force_host_platform_device_count=<cores>, sharded over one device per core.
"""

import json
import os
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from scipy import stats

from flatport import opencv_adapter as cvad
from flatport import reconstruct
from flatport.data_synth.boards import checkerboard_points
from flatport.data_synth.rig import stereo_rig, stereo_scene_points, stereo_views, synthetic_fish

from . import _common
from .aquacal import aquacal_available, run_aquacal
from .triangulate_speed import SIGMA, _sharded_timings, _timings

DEPTH_BINS = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0)


def _crb_stats(rig, n, seed):
    sp = stereo_scene_points(rig, n, depth=(0.5, 8.0), seed=seed, noise_px=SIGMA)
    X = sp.points_left
    crb, _ = reconstruct.triangulation_covariance(rig.left, rig.right, rig.R, rig.t, X, SIGMA)
    crb = np.asarray(crb)
    inv = np.linalg.inv(crb)
    out = {}
    for method in ("midpoint", "refined"):
        res = reconstruct.triangulate(rig, sp.pixels_left, sp.pixels_right, method=method, sigma_px=SIGMA)
        e = np.asarray(res.points) - X
        maha = np.einsum("ni,nij,nj->n", e, inv, e)
        tr = np.trace(crb, axis1=1, axis2=2)
        by_depth = []
        for lo, hi in zip(DEPTH_BINS[:-1], DEPTH_BINS[1:], strict=True):
            m = (X[:, 2] >= lo) & (X[:, 2] < hi)
            by_depth.append(
                dict(
                    z=f"{lo}-{hi}",
                    n=int(m.sum()),
                    rms_ratio=float(np.sqrt(np.sum(e[m] ** 2) / np.sum(tr[m]))),
                )
            )
        out[method] = dict(
            valid=float(np.mean(res.valid)),
            median_ratio=float(np.sqrt(np.median(maha) / stats.chi2.median(3))),
            rms_ratio=float(np.sqrt(np.sum(e * e) / np.sum(tr))),
            median_error_m=float(np.median(np.linalg.norm(e, axis=1))),
            by_depth=by_depth,
        )
    return dict(n=len(X), **out)


# Stereo-video practice screens a length on its own predicted precision; this is the screen reported.
FISH_SCREEN_REL_SIGMA = 0.002


def _fish(rig, n, seed, broadside):
    fish = synthetic_fish(n, length=(0.2, 1.5), distance=(1.0, 5.0), seed=seed, rig=rig)
    sn, tl = fish.snout, fish.tail
    if broadside:
        mid, half = 0.5 * (sn + tl), 0.5 * fish.length[:, None]
        a = np.random.default_rng(seed + 1).uniform(0, 2 * np.pi, n)
        h = np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)
        sn, tl = mid + half * h, mid - half * h
    rng = np.random.default_rng(seed + 2)
    pts = np.stack([sn, tl], axis=1).reshape(-1, 3)
    uv_l = np.asarray(rig.left.project(jnp.asarray(pts))) + rng.normal(0, SIGMA, (len(pts), 2))
    uv_r = np.asarray(rig.right.project(jnp.asarray(rig.to_right(pts)))) + rng.normal(0, SIGMA, (len(pts), 2))
    res = reconstruct.triangulate(rig, uv_l, uv_r, method="refined", sigma_px=SIGMA)
    P = np.asarray(res.points).reshape(-1, 2, 3)
    C = np.asarray(res.covariance).reshape(-1, 2, 3, 3)
    est, sd, ok = reconstruct.segment_lengths(P[:, 0], P[:, 1], C[:, 0], C[:, 1])
    true = np.linalg.norm(sn - tl, axis=1)
    rel = np.abs(est / true - 1)
    keep = ok & (sd / est <= FISH_SCREEN_REL_SIGMA)
    return dict(
        n=n,
        broadside=broadside,
        median_rel_error=float(np.nanmedian(rel)),
        error_over_sigma=float(np.nanmedian(np.abs(est - true) / sd) / stats.norm.ppf(0.75)),
        # the floor: the median error an efficient estimator would have, |N(0, sigma_L)| / L per fish, with
        # sigma_L from the per-point covariance (the Cramer-Rao bound at these pixels)
        bound_median_rel_error=float(np.nanmedian(np.abs(rng.standard_normal(n)) * sd / true)),
        # the precision screen: share of fish whose predicted sigma_L / L passes, and their median error
        screened_fraction=float(keep.mean()),
        screened_median_rel_error=float(np.median(rel[keep])) if keep.any() else None,
    )


def _fish_rigs():
    """(label, rig) for the fish table: the 1280x960, f = 1000 px rig at two baselines, and a 4K rig
    (3840 x 2160, f = 2000 px, an action camera's ~88 degree field in air) at the same baselines."""
    K4 = np.array([[2000.0, 0.0, 1919.5], [0.0, 2000.0, 1079.5], [0.0, 0.0, 1.0]])
    out = []
    for b in (0.2, 0.5):
        out.append((f"1280x960 f=1000, b={b} m", b, stereo_rig(baseline=b)))
    for b in (0.2, 0.5):
        rig4 = stereo_rig(baseline=b, K_left=K4, K_right=K4, image_size=(3840, 2160))
        out.append((f"3840x2160 f=2000, b={b} m", b, rig4))
    return out


def _pinhole_practice(rig, n_points, seed):
    """cv2.calibrateCamera + cv2.stereoCalibrate on underwater board views as if pinhole, then
    cv2.triangulatePoints on undistorted pixels; bias of the depth by distance, refined beside it."""
    board = checkerboard_points(9, 6, 0.04)
    views = stereo_views(rig, board, 25, seed, distance=(0.6, 2.5), noise_px=SIGMA)
    size = rig.image_size
    c1 = cvad.calibrate_camera(views.object_points, views.image_points_left, size)
    c2 = cvad.calibrate_camera(views.object_points, views.image_points_right, size)
    st = cvad.stereo_calibrate(
        views.object_points, views.image_points_left, views.image_points_right,
        c1["K"], c1["dist"], c2["K"], c2["dist"], size,
    )  # fmt: skip
    sp = stereo_scene_points(rig, n_points, depth=(0.5, 8.0), seed=seed + 1, noise_px=SIGMA)
    xl = cvad.undistort_points(sp.pixels_left, st["K1"], st["d1"])
    xr = cvad.undistort_points(sp.pixels_right, st["K2"], st["d2"])
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([st["R"], np.reshape(st["T"], (3, 1))])
    Xp = cvad.triangulate_points(P1, P2, xl, xr)
    ref = np.asarray(reconstruct.triangulate(rig, sp.pixels_left, sp.pixels_right, method="refined").points)
    X = sp.points_left
    rows = []
    for lo, hi in zip(DEPTH_BINS[:-1], DEPTH_BINS[1:], strict=True):
        m = (X[:, 2] >= lo) & (X[:, 2] < hi)
        rel = lambda P, m=m: np.linalg.norm(P[m], axis=1) / np.linalg.norm(X[m], axis=1) - 1  # noqa: B023
        rows.append(
            dict(
                z=f"{lo}-{hi}",
                n=int(m.sum()),
                pinhole_bias_pct=float(100 * np.mean(rel(Xp))),
                pinhole_rms_m=float(np.sqrt(np.mean(np.sum((Xp[m] - X[m]) ** 2, axis=1)))),
                refined_bias_pct=float(100 * np.mean(rel(ref))),
                refined_rms_m=float(np.sqrt(np.mean(np.sum((ref[m] - X[m]) ** 2, axis=1)))),
            )
        )
    return dict(calib_rms_px=[c1["rms"], c2["rms"], float(st["rms"])], by_distance=rows)


def _aquacal(n):
    """AquaCal's triangulate_point on the same kind of pairs (ports parallel in the world: AquaCal's model)."""
    if not aquacal_available():
        return {"available": False}
    import flatport

    base = stereo_rig(baseline=0.2, dist_left=None, dist_right=None)
    n_l = np.array([0.0, 0.0, 1.0])
    left = flatport.RefractiveCamera(base.left.K, None, flatport.FlatPort(n_l, 0.05, 1.333))
    n_r = base.R @ n_l
    d_r = 0.05 + float(n_r @ base.t)  # the same water surface seen from the right camera
    right = flatport.RefractiveCamera(base.right.K, None, flatport.FlatPort(n_r, d_r, 1.333))
    rig = type(base)(left, right, base.R, base.t, base.image_size)
    sp = stereo_scene_points(rig, n, depth=(0.5, 8.0), seed=12, noise_px=SIGMA)
    inputs = dict(
        K=np.stack([left.K, right.K]),
        dist=np.zeros((2, 5)),
        R_cam_from_world=np.stack([np.eye(3), rig.R]),
        t_cam_from_world=np.stack([np.zeros(3), rig.t]),
        port_n=np.stack([n_l, n_r]),
        port_d=np.array([0.05, d_r]),
        ratio=1.333,
        pixels=np.stack([sp.pixels_left, sp.pixels_right]),
        repeats=1,
    )
    try:
        out = run_aquacal("triangulate", inputs, env={"OPENCV_IPP": "disabled"})
    except RuntimeError as err:
        return {"available": True, "error": str(err)[-500:]}
    ours = np.asarray(reconstruct.triangulate(rig, sp.pixels_left, sp.pixels_right, method="refined").points)
    ea = np.linalg.norm(out["points"] - sp.points_left, axis=1)
    eo = np.linalg.norm(ours - sp.points_left, axis=1)
    return dict(
        available=True,
        n=n,
        pairs_per_s=float(out["points_per_second"]),
        median_error_m=float(np.nanmedian(ea)),
        ours_refined_median_error_m=float(np.median(eo)),
        valid=float(np.mean(out["valid"])),
    )


def _markdown(r):
    lines = [
        "# Two-eye triangulation benchmark",
        "",
        f"Machine: {r['machine'].get('cpu')}, {r['machine'].get('cores')} cores",
        "",
    ]
    a = r["accuracy"]
    lines += [
        f"## Accuracy vs the Cramer-Rao bound ({a['n']} points, 0.5-8 m, sigma {SIGMA} px, b = 0.2 m)",
        "",
    ]
    lines += ["| method | median ratio | RMS ratio | median error [m] |", "|---|---|---|---|"]
    for m in ("midpoint", "refined"):
        x = a[m]
        lines.append(f"| {m} | {x['median_ratio']:.3f} | {x['rms_ratio']:.3f} | {x['median_error_m']:.4f} |")
    lines += [
        "",
        "## Fish lengths (0.2-1.5 m at 1-5 m, refined, sigma = 0.2 px)",
        "",
        "Error / predicted sigma near 1: the lengths are as precise as the pixels allow (no estimator does",
        "better on one stereo pair). Screen: keep a length whose predicted sigma_L / L <= "
        f"{100 * r.get('fish_screen_rel_sigma', FISH_SCREEN_REL_SIGMA):.1f} % (`reconstruct.segment_lengths`).",
        "",
        "Floor: the median error of an efficient estimator, |N(0, sigma_L)| / L per fish with sigma_L from the",
        "per-point covariance (the Cramer-Rao bound): a target below it cannot be met with that rig.",
        "",
        "| rig | headings | median rel. error | floor (bound) | error / predicted sigma | passing the screen "
        "| their median error |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in r["fish"]:
        head = "broadside" if f["broadside"] else "any azimuth"
        label = f.get("rig", f"b={f['baseline']} m")
        frac = f.get("screened_fraction")
        sm = f.get("screened_median_rel_error")
        lines.append(
            f"| {label} | {head} | {100 * f['median_rel_error']:.3f} % | "
            + (f"{100 * f['bound_median_rel_error']:.3f} % | " if "bound_median_rel_error" in f else "- | ")
            + f"{f['error_over_sigma']:.3f} | "
            + (f"{100 * frac:.0f} % | " if frac is not None else "- | ")
            + (f"{100 * sm:.3f} % |" if sm is not None else "- |")
        )
    p = r["pinhole"]
    lines += ["", f"## Pinhole-in-water practice (calibration RMS {p['calib_rms_px']} px)", ""]
    lines += [
        "| z [m] | n | pinhole bias | pinhole RMS [m] | refined bias | refined RMS [m] |",
        "|---|---|---|---|---|---|",
    ]
    for x in p["by_distance"]:
        lines.append(
            f"| {x['z']} | {x['n']} | {x['pinhole_bias_pct']:+.3f} % | {x['pinhole_rms_m']:.4f} | "
            f"{x['refined_bias_pct']:+.3f} % | {x['refined_rms_m']:.4f} |"
        )
    lines += ["", f"## Speed (N = {r['speed_n']}, pairs/s, median of {r['repeats']} warm runs)", ""]
    lines += ["| case | 1 device | sharded, 1 device per core |", "|---|---|---|"]
    sh = r["speed_sharded"]
    for k, v in r["speed"].items():
        if k == "compile_options":
            continue
        s = sh.get(k, {}).get("pairs_per_s", float("nan")) if isinstance(sh, dict) else float("nan")
        lines.append(f"| {k} | {v['pairs_per_s'] / 1e6:.2f} M | {s / 1e6:.2f} M |")
    co = r["speed"].get("compile_options")
    if co:
        lines += [
            "",
            "flatport.COMPILER_OPTIONS against XLA's default compile options, interleaved run by run:",
            "",
        ]
        lines += ["| case | flatport options | XLA defaults | speed-up |", "|---|---|---|---|"]
        for k, v in co.items():
            lines.append(
                f"| {k} | {v['pairs_per_s'] / 1e6:.2f} M | {v['xla_default_pairs_per_s'] / 1e6:.2f} M | "
                f"{v['speedup']:.2f}x |"
            )
    aq = r["aquacal"]
    if aq.get("pairs_per_s"):
        lines += ["", f"AquaCal triangulate_point: {aq['pairs_per_s']:.0f} pairs/s on {aq['n']} pairs, median error "
                  f"{aq['median_error_m']:.4f} m (ours refined {aq['ours_refined_median_error_m']:.4f} m)."]  # fmt: skip
    else:
        lines += ["", f"AquaCal: {aq}"]
    return "\n".join(lines) + "\n"


def run_triangulate_bench(out_dir, quick=False) -> dict:
    """Run everything; write triangulate_bench.json / .md into out_dir; return the results dict."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n_speed = 1 << 16 if quick else 1_000_000
    repeats = 5
    rig = stereo_rig(baseline=0.2)
    r = dict(machine=_common.machine_info(), speed_n=n_speed, repeats=repeats)
    r["accuracy"] = _crb_stats(rig, 2000 if quick else 12000, seed=21)
    r["fish"] = []
    for label, b, rb in _fish_rigs():
        for broadside in (False, True):
            r["fish"].append(dict(rig=label, baseline=b, **_fish(rb, 300 if quick else 2000, 31, broadside)))
    r["fish_screen_rel_sigma"] = FISH_SCREEN_REL_SIGMA
    r["pinhole"] = _pinhole_practice(rig, 2000 if quick else 12000, seed=41)
    r["speed"] = _timings(n_speed, repeats)
    r["speed_sharded"] = _sharded_timings(n_speed, repeats, os.cpu_count() or 2)
    r["aquacal"] = _aquacal(200 if quick else 2000)
    (out_dir / "triangulate_bench.json").write_text(json.dumps(r, indent=2))
    (out_dir / "triangulate_bench.md").write_text(_markdown(r))
    return r


if __name__ == "__main__":
    res = run_triangulate_bench(sys.argv[1] if len(sys.argv) > 1 else "docs", quick="--quick" in sys.argv)
    print(_markdown(res))
