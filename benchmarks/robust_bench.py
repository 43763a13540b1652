"""Calibration that does not depend on a lucky start: peers' published tests and hard ports, against the
maximum-likelihood point and the Cramér–Rao bound.

* calibmar: Calibmar's `BasicHousingCalibrationFlat` rebuilt from its parameters (`data_synth.peers`):
  normal and d estimated, glass and indices held as theirs. Their bar: normal < 0.04 deg, |d - 20 mm| < 10 mm.
  The ML point comes from a many-start search (the truth, and rings of tilted normals at three distances,
  each a full tight fit); the estimate's distance from it is in units of the bound's sigma.
* single_view: one view of a two-plane target through a 260 mm tank (`data_synth.peers.tank_two_plane_scene`).
* planar_once: one view of the typical 9 x 6 board, 0.8 m away and tilted 30 deg, through the typical port
  (accepted since its information has full rank; a view count refused it before issue 11).
* hard_ports: `data_synth.hard_ports` scenes (tilt 0-15 deg, glass 5-20 mm held at its nominal thickness,
  d 5-100 mm, every sixth seed a window 1 mm from the lens), normal, d and r estimated, no model selection.
  Per seed the error over the bound's sigma (z; for the normal its angle over the angular sigma); the summary's
  RMS of z per parameter is the RMSE / CRB, against the issue's bar of 1.25 (`CRB_BAR`). "vs truth fit":
  the cost of a tight fit started at the truth minus the estimate's, in sigma^2 (>= 0: the start found
  the truth's basin or a better one).
"""

import time

import numpy as np

import flatport
from flatport import calib
from flatport.calib._ml_reference import ml_point
from flatport.calib._start import angle_deg
from flatport.data_synth.boards import BoardSpec
from flatport.data_synth.calib_scenes import scene_bound
from flatport.data_synth.hard_ports import hard_port_scene
from flatport.data_synth.peers import (
    CALIBMAR_FLAT,
    CALIBMAR_HELD,
    CALIBMAR_LAYERS,
    CALIBMAR_RATIO,
    calibmar_flat_scene,
    tank_two_plane_scene,
)
from flatport.data_synth.views import typical_camera


def scene_crb(scene, free):
    return scene_bound(scene, free=free)


def calibmar_rows(seeds):
    rows = []
    for seed in seeds:
        scene = calibmar_flat_scene(seed)
        t0 = time.perf_counter()
        res = calib.calibrate_housing(
            scene.object_points, scene.image_points, scene.K, scene.dist, **CALIBMAR_HELD
        )
        dt = time.perf_counter() - t0
        crb = scene_crb(scene, ("normal", "distance"))
        ml = ml_point(scene, CALIBMAR_LAYERS, ["normal", "distance"], CALIBMAR_RATIO)
        n_err = angle_deg(res.port.normal, scene.port.normal)
        d = float(res.port.distance)
        rows.append(
            dict(
                case="calibmar",
                seed=int(seed),
                normal_err_deg=n_err,
                d_mm=d * 1e3,
                d_err_mm=(d - 0.02) * 1e3,
                passes_their_bar=bool(
                    n_err < CALIBMAR_FLAT["bar_normal_deg"] and abs(d - 0.02) < CALIBMAR_FLAT["bar_distance"]
                ),
                crb_normal_deg=crb.normal_deg[""],
                crb_d_mm=crb.std["distance"] * 1e3,
                ml_normal_err_deg=angle_deg(ml["normal"], scene.port.normal),
                ml_d_mm=ml["distance"] * 1e3,
                vs_ml_normal_sigma=angle_deg(res.port.normal, ml["normal"]) / crb.normal_deg[""],
                vs_ml_d_sigma=abs(d - ml["distance"]) / crb.std["distance"],
                ml_starts=ml["starts"],
                verdict_distance=res.verdicts["distance"].text(),
                start=res.start["chosen"],
                starts_run=len(res.start["starts"]),
                rms_px=res.rms,
                seconds=dt,
            )
        )
    return rows


FREE = ("normal", "distance", "ratio")


def hard_port_rows(seeds, log=print):
    rows = []
    for seed in seeds:
        hp, scene = hard_port_scene(seed)
        layers = ((hp.glass, hp.port.layer_ratios[0]),)
        t0 = time.perf_counter()
        res = calib.calibrate_housing(
            scene.object_points,
            scene.image_points,
            scene.K,
            scene.dist,
            layers=layers,
            fix=("thickness",),
            select=False,
        )
        dt = time.perf_counter() - t0
        crb = scene_crb(scene, FREE)
        tr = ml_point(scene, layers, list(FREE), 1.333, distances=())
        sigma2 = scene.noise_px**2
        d = float(res.port.distance)
        row = dict(
            seed=int(seed),
            tilt_deg=hp.tilt_deg,
            d_mm=hp.distance * 1e3,
            glass_mm=hp.glass * 1e3,
            z_normal=angle_deg(res.port.normal, scene.port.normal) / crb.normal_deg[""],
            z_d=(d - hp.distance) / crb.std["distance"],
            z_r=(float(res.port.ratio) - float(scene.port.ratio)) / crb.std["ratio"],
            crb_normal_deg=crb.normal_deg[""],
            crb_d_mm=crb.std["distance"] * 1e3,
            crb_r=crb.std["ratio"],
            d_hat_mm=d * 1e3,
            vs_truth_fit_chi2=(tr["cost"] - (res.rms**2) * sum(len(o) for o in scene.object_points)) / sigma2,
            verdict_d=res.verdicts["distance"].text(),
            start=res.start["chosen"],
            starts_run=len(res.start["starts"]),
            lm_steps=int(res.timings["lm_steps_before_selection"]),
            seconds=dt,
        )
        log(
            f"[robust] hard port seed {seed}: "
            + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items())
        )
        rows.append(row)
    return rows


# The bar over the sweep: RMS error within 1.25x the CRB sigma, per parameter.
CRB_BAR = 1.25


def summarise(rows):
    z = {k: np.array([r[f"z_{k}"] for r in rows]) for k in ("normal", "d", "r")}
    ratio = {k: float(np.sqrt(np.mean(v**2))) for k, v in z.items()}
    return dict(
        n_seeds=len(rows),
        rmse_over_crb=ratio,
        bar=CRB_BAR,
        within_bar={k: bool(v <= CRB_BAR) for k, v in ratio.items()},
        n_touching=int(sum(r["d_mm"] < 2.0 for r in rows)),
        max_abs_z={k: float(np.max(np.abs(v))) for k, v in z.items()},
        mean_z={k: float(np.mean(z[k])) for k in ("d", "r")},
        worst_vs_truth_fit_chi2=float(min(r["vs_truth_fit_chi2"] for r in rows)),
        seconds_median=float(np.median([r["seconds"] for r in rows[1:]] or [rows[0]["seconds"]])),
    )


def single_view_rows(seeds):
    """One view of the two-plane target through the 260 mm tank (`tank_two_plane_scene`): the water's
    thickness against its bound, and the verdicts."""
    rows = []
    for seed in seeds:
        scene = tank_two_plane_scene(seed)
        t0 = time.perf_counter()
        res = calib.calibrate_housing(
            scene.object_points, scene.image_points, scene.K, scene.dist, ratio=1.0, layers=((0.2, 1.333),)
        )
        dt = time.perf_counter() - t0
        crb = scene_crb(scene, ("normal", "thickness"))
        tau = float(scene.port.thicknesses[0])
        rows.append(
            dict(
                case="tank, one view, 144 corners on two planes",
                seed=int(seed),
                water_mm=tau * 1e3,
                water_err_mm=(float(res.port.thicknesses[0]) - tau) * 1e3,
                std_water_mm=res.std.get("thickness0", float("nan")) * 1e3,
                crb_water_mm=crb.std["thickness0"] * 1e3,
                verdict_water=res.verdicts["thickness0"].text(),
                z_normal=angle_deg(res.port.normal, scene.port.normal) / crb.normal_deg[""],
                verdicts="; ".join(f"{k}: {v.kind}" for k, v in res.verdicts.items()),
                seconds=dt,
            )
        )
    return rows


PLANAR_ONCE_NOISE_PX = 0.2


def planar_once_rows(seeds):
    """One view of the typical board (centred, 0.8 m, tilted 30 deg about (1, 0.5, 0)) through the typical
    port, one noise draw per seed: the normal against its bound, the verdicts."""
    cam = typical_camera()
    board = BoardSpec().object_points()
    board = board - board.mean(axis=0)
    rvec = np.radians(30.0) * np.array([1.0, 0.5, 0.0]) / np.hypot(1.0, 0.5)
    R = np.asarray(flatport.rotation_from_rvec(rvec))
    t = np.array([0.0, 0.0, 0.8])
    clean = np.asarray(cam.project(board @ R.T + t))
    crb = calib.cramer_rao_bound(
        [board], cam.K, cam.dist, cam.port, rvec[None], t[None], PLANAR_ONCE_NOISE_PX, free=FREE
    )
    rows = []
    for seed in seeds:
        img = clean + np.random.default_rng(seed).normal(0.0, PLANAR_ONCE_NOISE_PX, clean.shape)
        t0 = time.perf_counter()
        res = calib.calibrate_housing([board], [img], cam.K, cam.dist)
        dt = time.perf_counter() - t0
        rows.append(
            dict(
                case="planar board, one view, 54 corners",
                seed=int(seed),
                normal_err_deg=angle_deg(res.port.normal, cam.port.normal),
                crb_normal_deg=crb.normal_deg[""],
                z_normal=angle_deg(res.port.normal, cam.port.normal) / crb.normal_deg[""],
                d_mm=float(res.port.distance) * 1e3,
                true_d_mm=float(cam.port.distance) * 1e3,
                crb_d_mm=crb.std["distance"] * 1e3,
                verdicts="; ".join(f"{k}: {v.text()}" for k, v in res.verdicts.items()),
                warnings="; ".join(res.warnings),
                rms_px=res.rms,
                seconds=dt,
            )
        )
    return rows


# 40 seeds: an RMSE over n draws has a relative sampling spread of about 1 / sqrt(2 n), 11 % here
HARD_SEEDS = 40


def run_robust_bench(out_dir, quick=False, log=print):
    del out_dir
    cm = calibmar_rows(range(2) if quick else range(5))
    sv = single_view_rows(range(1) if quick else range(3))
    po = planar_once_rows(range(1) if quick else range(3))
    hp = hard_port_rows(range(4) if quick else range(HARD_SEEDS), log=log)
    return dict(
        calibmar=cm, single_view=sv, planar_once=po, hard_ports_summary=[summarise(hp)], hard_ports=hp
    )
