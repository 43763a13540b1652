"""Rig calibration benchmark: cameras above one water surface (AquaCal's own scenario), flatport's
`calibrate_rig` against AquaCal on the same corners, with the Cramér–Rao bound of the water plane.

The scene is `data_synth.multicam.aquacal_minimal_scene(42)`: AquaCal 2.1.0's "minimal" preset regenerated
from its parameters (2 cameras 0.15 m apart, 1.031 m above the water, 10 frames of a 12 x 9 ChArUco board,
0.3 px); its detections equal AquaCal's own generator's to 6e-13 px. Other noise draws keep the geometry.
flatport runs in fresh child processes, so "cold" is the first calibration of a process, compilation included
(imports and the scene are timed apart); "warm" is the median of later calls. AquaCal runs in its own venv
through benchmarks/aquacal_runner.py with OPENCV_IPP disabled (its notes: 20x faster per-point projection);
its time is its Stages 2 + 3, as the runner measures them.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks.aquacal import aquacal_available, run_aquacal

SEED = 42
# flatport configurations: (label, calibrate_rig keywords)
CONFIGS = (
    ("flatport shared plane, r estimated", dict(shared_port=True)),
    ("flatport shared plane, r = 1.333 given", dict(shared_port=True, ratio=1.333)),
    ("flatport a port per camera, r given", dict(shared_port=False, ratio=1.333)),
    ("flatport each camera alone (calibrate_housing), r given", "alone"),
)


def aquacal_inputs(scene, *, estimate_tilt=True, initial_water_z=0.15, pnp_water_z=None):
    """The runner's `calibrate` inputs for a `MulticamScene` (one row per observed corner)."""
    names = scene.names
    cam, view, corner, px = [], [], [], []
    for v, (frame, ids) in enumerate(zip(scene.frames, scene.corner_ids, strict=True)):
        for c, name in enumerate(names):
            if name in frame:
                cam.append(np.full(len(ids[name]), c))
                view.append(np.full(len(ids[name]), v))
                corner.append(ids[name])
                px.append(frame[name][1])
    out = dict(
        K=np.stack([np.asarray(scene.cameras[n].K) for n in names]),
        dist=np.stack([np.asarray(scene.cameras[n].dist)[:5] for n in names]),
        board_points=scene.board.object_points(),
        board_square=scene.board.square,
        det_cam=np.concatenate(cam),
        det_view=np.concatenate(view),
        det_corner=np.concatenate(corner),
        det_px=np.concatenate(px),
        ratio=float(scene.ratio),
        estimate_tilt=bool(estimate_tilt),
        initial_water_z=float(initial_water_z),
        image_size=np.array(scene.image_size),
    )
    if pnp_water_z is not None:
        out["pnp_water_z"] = float(pnp_water_z)
    return out


def _angle_deg(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def aquacal_row(scene, label, **kw):
    """AquaCal's calibration of the scene: water-plane errors [mm] and its time, or why it did not run."""
    if not aquacal_available():
        return dict(method=f"AquaCal ({label})", status="unavailable (.venv-aquacal missing)")
    try:
        out = run_aquacal("calibrate", aquacal_inputs(scene, **kw), env={"OPENCV_IPP": "disabled"})
    except RuntimeError as err:
        return dict(method=f"AquaCal ({label})", status=f"failed: {str(err)[-300:]}")
    truth = scene.water_distances()
    d = np.asarray(out["port_d"]).reshape(-1)
    n = np.asarray(out["port_n"]).reshape(-1, 3)
    return dict(
        method=f"AquaCal ({label})",
        status="ok",
        plane_d_err_mm=1e3 * (float(out["water_z"]) - scene.interface_distance),
        per_camera_d_err_mm=[round(float(1e3 * (d[i] - truth[k])), 3) for i, k in enumerate(scene.names)],
        normal_err_deg=_angle_deg(n[0], scene.cameras[scene.names[0]].port.normal),
        rms_px=float(out["rms_px"]),
        seconds=float(out["seconds"]),
        cpu_seconds=float(out["cpu_seconds"]),
    )


# ------------------------------------------------------------------------- flatport, in a child process


def _flatport_summary(scene, res):
    """Errors of a `RigResult` (or of per-camera `HousingResult`s) against the scene's truth."""
    truth = scene.water_distances()
    if isinstance(res, dict):  # each camera alone
        ports = {n: r.port for n, r in res.items()}
        return dict(
            per_camera_d_err_mm=[round(1e3 * (float(ports[n].distance) - truth[n]), 3) for n in scene.names],
            normal_err_deg=max(
                _angle_deg(ports[n].normal, scene.cameras[n].port.normal) for n in scene.names
            ),
            sigma_d_mm=[round(1e3 * res[n].std.get("distance", np.nan), 3) for n in scene.names],
        )
    out = dict(
        per_camera_d_err_mm=[round(1e3 * (float(res.ports[n].distance) - truth[n]), 3) for n in scene.names],
        normal_err_deg=max(
            _angle_deg(res.ports[n].normal, scene.cameras[n].port.normal) for n in scene.names
        ),
        rms_px=res.rms,
        determined=", ".join(f"{k}: {'/'.join(v)}" for k, v in res.determined.items()),
    )
    if res.shared_port:
        out["plane_d_err_mm"] = 1e3 * (float(res.interface.distance) - scene.interface_distance)
        out["sigma_d_mm"] = 1e3 * res.std["distance"]
    else:
        out["sigma_d_mm"] = [round(1e3 * res.std[f"{n}_distance"], 3) for n in scene.names]
    return out


def _calibrate(scene, kw):
    from flatport import calib

    if kw == "alone":
        return {
            n: calib.calibrate_housing(
                [f[n][0] for f in scene.frames],
                [f[n][1] for f in scene.frames],
                *scene.in_air[n],
                ratio=1.333,
            )
            for n in scene.names
        }
    return calib.calibrate_rig(scene.in_air, scene.frames, **kw)


def _child_main(config, repeats, noise_seeds, cache_dir=None):
    """In a fresh process: time the first (cold) and later (warm) calibrations of the scene with CONFIGS[config],
    then the errors over the noise seeds; prints one JSON line. cache_dir: use flatport's persistent
    compilation cache there (`flatport.enable_compilation_cache`, the CLI's default)."""
    t0 = time.perf_counter()
    import flatport
    from flatport import calib
    from flatport.data_synth.multicam import aquacal_minimal_scene

    if cache_dir is not None:
        flatport.enable_compilation_cache(cache_dir)

    t_import = time.perf_counter() - t0
    scene = aquacal_minimal_scene(SEED)
    label, kw = CONFIGS[config]
    t1 = time.perf_counter()
    res = _calibrate(scene, kw)
    cold = time.perf_counter() - t1
    warm = []
    for _ in range(repeats):
        t2 = time.perf_counter()
        _calibrate(scene, kw)
        warm.append(time.perf_counter() - t2)
    row = dict(method=label, **_flatport_summary(scene, res), seconds_cold=cold,
               seconds_warm=float(np.median(warm)) if warm else None, seconds_import=t_import)  # fmt: skip
    seeds = []
    for s in noise_seeds:
        sc = aquacal_minimal_scene(SEED, noise_seed=s)
        seeds.append(dict(noise_seed=s, **_flatport_summary(sc, _calibrate(sc, kw))))
    extra = {}
    if config == 1:  # the bound of the shared plane, for the models AquaCal and flatport fit
        for name, free in (("d", ("distance",)), ("normal+d", ("normal", "distance")),
                           ("normal+d+r", ("normal", "distance", "ratio"))):  # fmt: skip
            crb = calib.rig_cramer_rao_bound(
                scene.cameras, scene.cam_from_ref, scene.frames, scene.ref_from_board, scene.noise_px,
                shared_port=True, free=free,
            )  # fmt: skip
            extra[f"crb_d_mm ({name})"] = 1e3 * crb.std["distance"]
    print(json.dumps(dict(row=row, seeds=seeds, crb=extra), default=float), flush=True)


def _wall_child_main(repeats):
    """In a fresh process: three cameras behind one aquarium wall (glass + water), the shared-interface fit
    against the truth and the bound for the groups it kept; prints one JSON line."""
    from flatport import calib
    from flatport.data_synth.multicam import aquarium_wall_scene

    scene = aquarium_wall_scene(3, seed=1)
    kw = dict(shared_port=True, layers=((0.008, 1.49),))
    t1 = time.perf_counter()
    res = calib.calibrate_rig(scene.in_air, scene.frames, **kw)
    cold = time.perf_counter() - t1
    warm = []
    for _ in range(repeats):
        t2 = time.perf_counter()
        calib.calibrate_rig(scene.in_air, scene.frames, **kw)
        warm.append(time.perf_counter() - t2)
    free = res.determined["shared"]
    crb = calib.rig_cramer_rao_bound(
        scene.cameras, scene.cam_from_ref, scene.frames, scene.ref_from_board, scene.noise_px,
        shared_port=True, free=[g for g in free if not g.startswith("thickness")] + (["thickness"] if any(
            g.startswith("thickness") for g in free) else []),
    )  # fmt: skip
    port = res.interface
    row = dict(
        method="flatport, 3 cameras behind one aquarium wall (10 mm glass, start 8 mm), r estimated",
        plane_d_err_mm=1e3 * (float(port.distance) - scene.interface_distance),
        sigma_d_mm=1e3 * res.std["distance"],
        crb_d_mm=1e3 * crb.std["distance"],
        normal_err_deg=_angle_deg(port.normal, scene.interface_normal),
        normal_std_deg=res.normal_std_deg["shared"],
        crb_normal_deg=crb.normal_deg.get(""),
        determined="/".join(free),
        held=", ".join(f"{g} ({v[1].split(':')[0]})" for g, v in res.held["shared"].items()),
        rms_px=res.rms,
        seconds_cold=cold,
        seconds_warm=float(np.median(warm)) if warm else None,
    )
    print(json.dumps(dict(row=row, seeds=[], crb={}), default=float), flush=True)


def _run_child(config, repeats, noise_seeds, cache_dir=None):
    if config == "wall":
        code = f"from benchmarks.rig_bench import _wall_child_main; _wall_child_main({repeats})"
    else:
        args = f"{config}, {repeats}, {list(noise_seeds)!r}, {cache_dir!r}"
        code = f"from benchmarks.rig_bench import _child_main; _child_main({args})"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root)
    if out.returncode != 0:
        return dict(
            row=dict(method=CONFIGS[config][0], status=f"failed: {out.stderr[-400:]}"), seeds=[], crb={}
        )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_rig_bench(out_dir=None, quick=False, log=print):
    """Water-plane errors and times of flatport's rig calibration and AquaCal's on AquaCal's scenario, the
    bound, and (full run) errors over further noise draws of the same geometry.

    Speed: flatport's cold child (shared plane, r given: AquaCal's model) and AquaCal on the same corners run
    in turns, `timing_runs` times, so both see the same load on the shared machine; the ratio is of medians.
    """
    from flatport.data_synth.multicam import aquacal_minimal_scene

    del out_dir
    noise_seeds = () if quick else tuple(range(1, 6))
    repeats = 2 if quick else 3
    timing_runs = 1 if quick else 3
    scene = aquacal_minimal_scene(SEED)
    rows, seed_rows, crb, timing = [], [], {}, []
    for k, (label, _) in enumerate(CONFIGS):
        log(f"[rig] {label}")
        child = _run_child(k, repeats, noise_seeds if k == 1 else ())
        rows.append(child["row"])
        seed_rows += [dict(method=label, **r) for r in child["seeds"]]
        crb.update(child["crb"])
    aq_label = "defaults: tilt estimated, water seeded at 0.15 m"
    with tempfile.TemporaryDirectory(prefix="rig-bench-cache-") as cache:
        _run_child(1, 0, (), cache)  # fills the compile cache
        for i in range(timing_runs):
            log(f"[rig] speed, run {i + 1} of {timing_runs}: flatport cold, with the compile cache, AquaCal")
            cold = _run_child(1, repeats, ())["row"]
            cached = _run_child(1, 0, (), cache)["row"]
            aq = aquacal_row(scene, aq_label)
            timing.append(dict(run=i + 1, flatport_cold_s=cold.get("seconds_cold"),
                               flatport_warm_s=cold.get("seconds_warm"),
                               flatport_cold_compile_cache_s=cached.get("seconds_cold"),
                               aquacal_s=aq.get("seconds"), aquacal_status=aq.get("status")))  # fmt: skip
    rows.append(aq)
    if not quick:
        log("[rig] AquaCal, its synthetic pipeline's settings")
        rows.append(aquacal_row(scene, "its synthetic pipeline: no tilt, seeded at the truth",
                                estimate_tilt=False, initial_water_z=scene.interface_distance,
                                pnp_water_z=scene.interface_distance))  # fmt: skip
        for s_ in noise_seeds:
            log(f"[rig] AquaCal, noise draw {s_}")
            r = aquacal_row(aquacal_minimal_scene(SEED, noise_seed=s_), "defaults")
            seed_rows.append(dict(noise_seed=s_, **r))
    log("[rig] flatport, aquarium wall")
    wall = _run_child("wall", repeats, ())["row"]
    return dict(rows=rows, bound=crb, speed=timing, noise_draws=seed_rows, aquarium_wall=[wall],
                summary=_summary(rows, seed_rows, crb, timing))  # fmt: skip


def _median(rows, key):
    v = [r[key] for r in rows if isinstance(r.get(key), float)]
    return float(np.median(v)) if v else None


def _summary(rows, seed_rows, crb, timing):
    """Speed ratios (medians of AquaCal's time over flatport's, run in turns) and RMS plane errors over the
    noise draws (AquaCal's own draw and the further ones)."""
    out = {}
    aq = _median(timing, "aquacal_s")
    for key, name in (("flatport_cold_s", "cold"), ("flatport_cold_compile_cache_s", "cold_compile_cache"),
                      ("flatport_warm_s", "warm")):  # fmt: skip
        fp = _median(timing, key)
        if aq and fp:
            out[f"aquacal_over_flatport_{name} (medians)"] = aq / fp
    first = {r["method"]: r for r in rows}
    own = [
        first.get(CONFIGS[1][0], {}),
        next((r for r in rows if r["method"].startswith("AquaCal (defaults")), {}),
    ]
    for prefix, r0 in zip((CONFIGS[1][0], "AquaCal"), own, strict=True):
        e = [r["plane_d_err_mm"] for r in seed_rows if r.get("method", "").startswith(prefix) and
             "plane_d_err_mm" in r]  # fmt: skip
        if "plane_d_err_mm" in r0:
            e.append(r0["plane_d_err_mm"])
        if e:
            out[f"rms_plane_d_err_mm over {len(e)} noise draws ({prefix})"] = float(
                np.sqrt(np.mean(np.square(e)))
            )
    if crb:
        out["crb_d_mm"] = crb
    return out
