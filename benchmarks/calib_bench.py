"""Calibration benchmark: accuracy against the Cramér–Rao bound over seeds, speed, AquaCal side by side.

`typical_scene` is the issue's scene (20 views of a 9x6 board with 30 mm squares at 0.5-2 m, tilts up to
40 degrees, 0.2 px noise, port 50 mm from the centre tilted 1 degree); `run_calib_bench` runs the table.
"""

import json
import time
from pathlib import Path

import numpy as np

import flatport
from flatport import calib

# The typical scene's camera: 1280 x 960 pixels, fx = fy = 1000 px (about 65 degrees across).
TYPICAL_K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
TYPICAL_SIZE = (1280, 960)


def board_points(cols=9, rows=6, square=0.03):
    """(cols*rows, 3) inner-corner coordinates [m] in the board frame (z = 0), row-major like OpenCV."""
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square, j.ravel() * square, np.zeros(i.size)], axis=1)


def _rot(axis, angle):
    return np.asarray(flatport.rotation_from_rvec(np.asarray(axis) * angle))


def typical_port(tilt_deg=1.0, distance=0.05, ratio=1.333, layers=()):
    a = np.radians(tilt_deg)
    return flatport.FlatPort([np.sin(a), 0.0, np.cos(a)], distance, ratio, layers=layers)


def random_poses(rng, camera, obj, n_views, depth=(0.5, 2.0), max_tilt_deg=40.0, size=TYPICAL_SIZE):
    """(rvecs, tvecs) of boards whose every corner projects inside the image (rejection sampling)."""
    centre = obj.mean(axis=0)
    rv, tv = [], []
    while len(rv) < n_views:
        tilt = np.radians(rng.uniform(0, max_tilt_deg))
        phi = rng.uniform(0, 2 * np.pi)
        R = _rot([np.cos(phi), np.sin(phi), 0.0], tilt) @ _rot([0, 0, 1.0], rng.uniform(-0.3, 0.3))
        z = rng.uniform(*depth)
        xy = rng.uniform(-0.35, 0.35, 2) * z
        t = np.array([xy[0], xy[1], z]) - R @ centre
        uv = np.asarray(camera.project(obj @ R.T + t))
        margin = 10
        if np.all(np.isfinite(uv)) and np.all((uv > margin) & (uv < np.array(size) - margin)):
            rv.append(np.asarray(flatport.rvec_from_rotation(R)))
            tv.append(t)
    return np.asarray(rv), np.asarray(tv)


def typical_scene(seed, n_views=20, sigma=0.2, max_tilt_deg=40.0, port=None, K=TYPICAL_K, outliers=0.0):
    """Synthetic observations: dict with object_points, image_points (lists), K, dist, port, rvecs, tvecs,
    sigma, outlier masks. Outliers: that fraction of corners moved by 20-40 px in a random direction."""
    rng = np.random.default_rng(seed)
    port = typical_port() if port is None else port
    cam = flatport.RefractiveCamera(K, np.zeros(5), port)
    obj = board_points()
    rv, tv = random_poses(rng, cam, obj, n_views, max_tilt_deg=max_tilt_deg)
    objs, imgs, outs = [], [], []
    for r, t in zip(rv, tv, strict=True):
        R = np.asarray(flatport.rotation_from_rvec(r))
        uv = np.asarray(cam.project(obj @ R.T + t)) + rng.normal(0, sigma, (len(obj), 2))
        out = rng.random(len(obj)) < outliers
        ang = rng.uniform(0, 2 * np.pi, out.sum())
        uv[out] += rng.uniform(20, 40, out.sum())[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
        objs.append(obj.copy())
        imgs.append(uv)
        outs.append(out)
    return dict(
        object_points=objs,
        image_points=imgs,
        K=K,
        dist=np.zeros(5),
        port=port,
        rvecs=rv,
        tvecs=tv,
        sigma=sigma,
        outliers=outs,
    )


def port_errors(port, truth):
    """Errors of an estimated port: normal angle [deg], d [m], r, thicknesses [m]."""
    c = float(np.clip(np.asarray(port.normal) @ np.asarray(truth.normal), -1, 1))
    return dict(
        normal_deg=float(np.degrees(np.arccos(c))),
        distance=float(port.distance - truth.distance),
        ratio=float(port.ratio - truth.ratio),
        thickness=[float(a - b) for a, b in zip(port.thicknesses, truth.thicknesses, strict=True)],
    )


def stereo_scene(seed, n_views=20, sigma=0.2):
    """Synthetic rig: left/right cameras (each its own port), right_from_left R, t; boards seen whole by both."""
    rng = np.random.default_rng(seed)
    port_l = typical_port(1.0, 0.05)
    port_r = flatport.FlatPort([0.0, np.sin(np.radians(-0.7)), np.cos(np.radians(-0.7))], 0.04, 1.333)
    K2 = TYPICAL_K.copy()
    K2[0, 0] = K2[1, 1] = 1050.0
    cam_l = flatport.RefractiveCamera(TYPICAL_K, np.zeros(5), port_l)
    cam_r = flatport.RefractiveCamera(K2, np.zeros(5), port_r)
    R = _rot([0.0, 1.0, 0.0], np.radians(-4.0))
    t = np.array([-0.12, 0.002, 0.004])
    obj = board_points()
    rv, tv, imgs_l, imgs_r = [], [], [], []
    while len(rv) < n_views:
        r1, t1 = random_poses(rng, cam_l, obj, 1)
        R1 = np.asarray(flatport.rotation_from_rvec(r1[0]))
        pl = obj @ R1.T + t1[0]
        pr = pl @ R.T + t
        ul, ur = np.asarray(cam_l.project(pl)), np.asarray(cam_r.project(pr))
        if not (np.all(np.isfinite(ur)) and np.all((ur > 10) & (ur < np.array(TYPICAL_SIZE) - 10))):
            continue
        rv.append(r1[0])
        tv.append(t1[0])
        imgs_l.append(ul + rng.normal(0, sigma, ul.shape))
        imgs_r.append(ur + rng.normal(0, sigma, ur.shape))
    return dict(
        object_points=[obj.copy() for _ in rv],
        image_points_left=imgs_l,
        image_points_right=imgs_r,
        K1=TYPICAL_K,
        dist1=np.zeros(5),
        K2=K2,
        dist2=np.zeros(5),
        port_left=port_l,
        port_right=port_r,
        R=R,
        t=t,
        rvecs=np.asarray(rv),
        tvecs=np.asarray(tv),
        sigma=sigma,
    )


def _scene(seed, **kw):
    from flatport.data_synth.views import typical_scene as ds_typical_scene

    return ds_typical_scene(seed, **kw)


def _aquacal_row(scene):
    """AquaCal's calibration of the same corners (one camera, ratio given, tilt estimated), or why not."""
    from benchmarks.aquacal import aquacal_available, run_aquacal

    if not aquacal_available():
        return dict(method="aquacal", status="unavailable (.venv-aquacal missing)")
    V = len(scene.image_points)
    M = len(scene.object_points[0])
    inputs = dict(
        K=scene.K[None],
        dist=scene.dist[None, :5],
        board_points=scene.object_points[0],
        det_cam=np.zeros(V * M, int),
        det_view=np.repeat(np.arange(V), M),
        det_corner=np.tile(np.arange(M), V),
        det_px=np.concatenate(scene.image_points),
        ratio=float(scene.port.ratio),
        estimate_tilt=True,
    )
    try:
        out = run_aquacal("calibrate", inputs, env={"OPENCV_IPP": "disabled"})
    except RuntimeError as err:
        return dict(method="aquacal", status=f"failed: {str(err)[:300]}")
    n = np.asarray(out["port_n"]).reshape(-1, 3)[0]
    c = float(np.clip(n @ np.asarray(scene.port.normal), -1, 1))
    return dict(
        method="aquacal",
        status="ok",
        seconds=float(out["seconds"]),
        normal_err_deg=float(np.degrees(np.arccos(c))),
        distance_err=float(np.asarray(out["port_d"]).reshape(-1)[0] - float(scene.port.distance)),
        rms_px=float(out["rms_px"]),
    )


def run_calib_bench(out_dir, quick=False):
    """Accuracy over seeds against the Cramér–Rao bound (typical scene, plain and with 5 % outliers),
    speed (cold = first call in this process, warm = later calls) and AquaCal on the same corners.

    Returns dict(rows=[...], summary={...}); writes out_dir/calib_bench.json only when everything ran.
    """
    # 50 seeds: the standard error of a mean bias is then 0.14 sigma (0.18 at 30), small against the 0.2 mark
    seeds = range(5) if quick else range(50)
    rows, errs, crbs, times = [], [], [], []
    for k, seed in enumerate(seeds):
        scene = _scene(seed)
        t0 = time.perf_counter()
        res = calib.calibrate_housing(
            scene.object_points, scene.image_points, scene.K, scene.dist, select=False
        )
        dt = time.perf_counter() - t0
        crb = scene_bound(scene)
        e = port_errors(res.port, scene.port)
        errs.append([e["normal_deg"], e["distance"], e["ratio"]])
        crbs.append([crb.normal_deg[""], crb.std["distance"], crb.std["ratio"]])
        times.append(dt)
        rows.append(
            dict(
                case="typical",
                seed=int(seed),
                seconds=dt,
                cold=k == 0,
                **{f"err_{a}": v for a, v in zip(("normal_deg", "distance", "ratio"), errs[-1], strict=True)},
                **{f"crb_{a}": v for a, v in zip(("normal_deg", "distance", "ratio"), crbs[-1], strict=True)},
                stage_seconds=res.timings,
            )
        )
    E, C = np.asarray(errs), np.asarray(crbs)
    crb_rms = np.sqrt(np.mean(C**2, axis=0))
    summary = dict(
        n_seeds=len(E),
        rmse_over_crb=dict(
            zip(
                ("normal", "distance", "ratio"),
                (np.sqrt(np.mean(E**2, axis=0)) / crb_rms).tolist(),
                strict=True,
            )
        ),
        bias_over_crb=dict(
            distance=float(E[:, 1].mean() / crb_rms[1]), ratio=float(E[:, 2].mean() / crb_rms[2])
        ),
        # standard error of those means, in the same units: |bias| below ~2 of these is not distinguishable
        bias_standard_error_over_crb=dict(
            distance=float(E[:, 1].std(ddof=1) / np.sqrt(len(E)) / crb_rms[1]),
            ratio=float(E[:, 2].std(ddof=1) / np.sqrt(len(E)) / crb_rms[2]),
        ),
        seconds_cold=float(times[0]),
        seconds_warm_median=float(np.median(times[1:])) if len(times) > 1 else None,
    )
    # the default call (model selection on), as a user runs it: its warm time is the speed figure
    default_times = []
    for seed in seeds[: 3 if quick else 10]:
        scene = _scene(seed)
        t0 = time.perf_counter()
        calib.calibrate_housing(scene.object_points, scene.image_points, scene.K, scene.dist)
        default_times.append(time.perf_counter() - t0)
    summary["seconds_warm_median_default_call"] = float(np.median(default_times))
    rob = []
    for seed in seeds[: 3 if quick else 20]:
        scene = _scene(seed, outlier_fraction=0.05, outlier_px=(20.0, 60.0))
        res = calib.calibrate_housing(
            scene.object_points, scene.image_points, scene.K, scene.dist, robust=True, select=False
        )
        e = port_errors(res.port, scene.port)
        rob.append([e["normal_deg"], e["distance"], e["ratio"]])
        rows.append(
            dict(
                case="robust_5pct",
                seed=int(seed),
                err_normal_deg=e["normal_deg"],
                err_distance=e["distance"],
                err_ratio=e["ratio"],
            )
        )
    R = np.asarray(rob)
    summary["robust_rmse_over_crb"] = dict(
        zip(("normal", "distance", "ratio"), (np.sqrt(np.mean(R**2, axis=0)) / crb_rms).tolist(), strict=True)
    )
    aq = _aquacal_row(_scene(0))
    rows.append(aq)
    summary["aquacal"] = aq
    out = dict(rows=rows, summary=summary)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / "calib_bench.json.tmp"
    tmp.write_text(json.dumps(out, indent=2, default=float))
    tmp.replace(out_dir / "calib_bench.json")
    return out


def scene_bound(scene, sigma_px=None, **kw):
    """`calib.cramer_rao_bound` of a data_synth scene at its truth (pixel noise: the scene's, unless given)."""
    return calib.cramer_rao_bound(
        scene.object_points,
        scene.K,
        scene.dist,
        scene.port,
        np.array(scene.rvecs),
        np.array(scene.tvecs),
        scene.noise_px if sigma_px is None else sigma_px,
        **kw,
    )


def stereo_scene_bound(s, res):
    """`calib.stereo_cramer_rao_bound` of a `stereo_scene` at its truth, for the groups the fit `res` kept."""
    truth = calib.StereoRig(
        flatport.RefractiveCamera(s["K1"], s["dist1"], s["port_left"]),
        flatport.RefractiveCamera(s["K2"], s["dist2"], s["port_right"]),
        s["R"],
        s["t"],
    )
    return calib.stereo_cramer_rao_bound(
        s["object_points"], truth, s["rvecs"], s["tvecs"], s["sigma"],
        free_left=res.determined["left"], free_right=res.determined["right"],
    )  # fmt: skip


def run_stereo_calib_bench(out_dir, quick=False):
    """Stereo calibration over seeds of `stereo_scene` against `calib.stereo_cramer_rao_bound` at the truth
    (with the groups each fit kept free): RMSE / bound for both ports' d and normal and the rig's t."""
    del out_dir
    rows, errs, crbs = [], [], []
    keys = (
        "left_distance",
        "right_distance",
        "left_normal_deg",
        "right_normal_deg",
        "rig_t0",
        "rig_t1",
        "rig_t2",
    )
    # 40 seeds: an RMSE from n draws has a relative sampling spread of about 1/sqrt(2 n), 11 % here
    for seed in range(2 if quick else 40):
        s = stereo_scene(seed)
        t0 = time.perf_counter()
        res = calib.calibrate_stereo(
            s["object_points"], s["image_points_left"], s["image_points_right"],
            s["K1"], s["dist1"], s["K2"], s["dist2"],
        )  # fmt: skip
        dt = time.perf_counter() - t0
        crb = stereo_scene_bound(s, res)
        el, er = (
            port_errors(res.rig.left.port, s["port_left"]),
            port_errors(res.rig.right.port, s["port_right"]),
        )
        e = [el["distance"], er["distance"], el["normal_deg"], er["normal_deg"], *(res.t - s["t"])]
        c = [
            crb.std.get("left_distance", np.nan),
            crb.std.get("right_distance", np.nan),
            crb.normal_deg.get("left_", np.nan),
            crb.normal_deg.get("right_", np.nan),
            *(crb.std[f"rig_t{i}"] for i in range(3)),
        ]
        errs.append(e)
        crbs.append(c)
        rows.append(dict(seed=seed, seconds=dt, **{f"err_{k}": v for k, v in zip(keys, e, strict=True)},
                         **{f"crb_{k}": v for k, v in zip(keys, c, strict=True)}))  # fmt: skip
    E, C = np.asarray(errs), np.asarray(crbs)
    ratio = np.sqrt(np.nanmean(E**2, axis=0)) / np.sqrt(np.nanmean(C**2, axis=0))
    summary = dict(
        n_seeds=len(E),
        rmse_over_crb=dict(zip(keys, ratio.tolist(), strict=True)),
        seconds_warm_median=float(np.median([r["seconds"] for r in rows[1:]])) if len(rows) > 1 else None,
    )
    return dict(rows=rows, summary=summary)
