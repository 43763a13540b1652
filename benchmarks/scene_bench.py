"""Calibration from the scene itself (`calib.refine_from_scene`, issue 20): speed and recovery.

The rig is `data_synth.stereo_rig()` with its ports tilted 3 and 2 deg (d 50 and 47 mm) in sea water (1.342);
the sequences are `data_synth.moving_rig_tracks` (a survey pass: 0.06 m sideways and 0.02 m forward per frame,
turning 6 deg, features 1-3.5 m, 0.3 px noise, 1 % gross outliers). Every refinement starts from the
housing's nominal specs: normals along the optical axes, d 10 mm too far, fresh water 1.333.

speed rows: frames x tracks; cold_s: the first call of a new process (tracing and compilation included,
from an empty compilation cache in that process), warm_s: a second call on another noise draw of the same
shapes; *_cpu_s: the same in CPU seconds (both threads; comparable on a loaded machine, load_avg printed
beside); lm_steps: LM steps over all rounds of the warm call; s_per_step, cpu_s_per_step: warm time / lm_steps
(the rounds' other work included). Target (issue 20): 30 frames x 1,500 tracks in <= 20 s on 2 cores.

recovery rows: 20 seeds registered in advance (0..19; --quick: 0..4), one sequence of 8 frames x 150 tracks each; z = (estimate - truth) / the fit's
own marginal std for each port's d, the water's ratio and each normal's angle (angle / angular std, so
positive); rms_z about 1 where the reported std describes the spread; mean_z with its standard error (bias).
"""

import os
import time

import numpy as np

import flatport
from flatport import calib
from flatport import data_synth as ds

SEA = 1.342
TRUTH = ((3.0, 30.0, 0.050), (2.0, 200.0, 0.047))
SEEDS = tuple(range(20))


def _rig(normals, distances, ratio):
    base = ds.stereo_rig()
    cams = [
        flatport.RefractiveCamera(c.K, c.dist, flatport.FlatPort(n, d, ratio))
        for c, n, d in zip(base.cameras, normals, distances, strict=True)
    ]
    return calib.StereoRig(cams[0], cams[1], base.R, base.t, base.image_size)


def truth_and_start():
    truth = _rig([ds.tilted_normal(t, a) for t, a, _ in TRUTH], [d for *_, d in TRUTH], SEA)
    start = _rig([(0.0, 0.0, 1.0)] * 2, [d + 0.010 for *_, d in TRUTH], 1.333)
    return truth, start


def _tracks(truth, n_frames, n_tracks, seed):
    return ds.moving_rig_tracks(
        truth, n_frames, n_tracks, seed, noise_px=0.3, outlier_fraction=0.01,
        sweep_m=0.06 * n_frames, advance_m=0.02 * n_frames,
    )  # fmt: skip


def speed_row(n_frames, n_tracks):
    truth, start = truth_and_start()
    row = dict(frames=n_frames, tracks=n_tracks)
    for key, seed in (("cold_s", 0), ("warm_s", 1)):
        tr = _tracks(truth, n_frames, n_tracks, seed)
        t0, c0 = time.perf_counter(), time.process_time()
        res = calib.refine_from_scene(start, tr.observations)
        row[key] = time.perf_counter() - t0
        row[key.replace("_s", "_cpu_s")] = time.process_time() - c0
    row.update(
        observations=len(tr.observations.frame), lm_steps=res.num_steps, rounds=res.rounds,
        s_per_step=row["warm_s"] / max(res.num_steps, 1),
        cpu_s_per_step=row["warm_cpu_s"] / max(res.num_steps, 1), sigma_px=res.sigma_px,
        success=res.success, load_avg=os.getloadavg()[0],
    )  # fmt: skip
    return row


def recovery_rows(n_frames, n_tracks, seeds=SEEDS, log=print):
    truth, start = truth_and_start()
    z = {k: [] for k in ("left_d", "right_d", "ratio", "left_normal", "right_normal")}
    held = dict.fromkeys(z, 0)  # seeds whose verdict was not "determined" (no std, no z)
    nan = float("nan")
    for seed in seeds:
        res = calib.refine_from_scene(start, _tracks(truth, n_frames, n_tracks, seed).observations)
        for c, name in enumerate(("left", "right")):
            d_true = float(truth.cameras[c].port.distance)
            sd = res.std.get(f"{name}_distance", nan)
            z[f"{name}_d"].append((float(res.cameras[name].port.distance) - d_true) / sd)
            n, n0 = np.asarray(res.cameras[name].port.normal), np.asarray(truth.cameras[c].port.normal)
            ang = np.degrees(np.arccos(np.clip(n @ n0, -1.0, 1.0)))
            z[f"{name}_normal"].append(ang / res.normal_std_deg.get(name, nan))
        z["ratio"].append((float(res.cameras["left"].port.ratio) - SEA) / res.std.get("ratio", nan))
        for k, v in z.items():
            held[k] += int(not np.isfinite(v[-1]))
        log(f"scene recovery seed {seed}: " + ", ".join(f"{k} {v[-1]:+.2f}" for k, v in z.items()))
    rows = []
    for k, v in z.items():
        v = np.asarray(v)
        v = v[np.isfinite(v)]
        rows.append(
            dict(
                parameter=k, frames=n_frames, tracks=n_tracks, seeds=len(seeds), not_determined=held[k],
                rms_z=float(np.sqrt(np.mean(v**2))), mean_z=float(v.mean()),
                mean_z_se=float(v.std(ddof=1) / np.sqrt(len(v))), max_abs_z=float(np.abs(v).max()),
            )
        )  # fmt: skip
    return rows


def run_scene_bench(out=None, quick=False, log=print):
    del out  # (the section writes no files)
    sizes = ((10, 300), (30, 300)) if quick else ((10, 1500), (30, 1500), (100, 1500))
    rows = []
    for n_frames, n_tracks in sizes:
        rows.append(dict(kind="speed", **speed_row(n_frames, n_tracks)))
        log(f"scene speed: {rows[-1]}")
    seeds = SEEDS[:5] if quick else SEEDS
    rows += [dict(kind="recovery", **r) for r in recovery_rows(8, 150, seeds, log)]
    return rows


if __name__ == "__main__":
    import sys

    quick = "--quick" in sys.argv
    for r in run_scene_bench(quick=quick):
        print(r)
