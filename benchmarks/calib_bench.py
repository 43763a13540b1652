"""Calibration benchmark: accuracy against the Cramér–Rao bound over seeds, speed, AquaCal side by side.

Scenes come from flatport.data_synth (`typical_scene`, and `calib_scenes.stereo_scene` for the rig);
`run_calib_bench` and `run_stereo_calib_bench` run the tables.
"""

import json
import time
from pathlib import Path

import numpy as np

from flatport import calib
from flatport.data_synth.calib_scenes import port_errors, scene_bound, stereo_scene, stereo_scene_bound
from flatport.data_synth.views import typical_scene

_scene = typical_scene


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
