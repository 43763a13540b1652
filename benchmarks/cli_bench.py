"""Cold starts of the `flatport` command: every sub-command run as a new process, first with an empty
persistent compilation cache (what the very first run on a machine pays) and then again on the cache it filled
(every later run). Wall and CPU seconds of each process (getrusage of the children), same inputs both times.

Inputs, made once: 20 rendered views of the typical housing (mono calibration, detection included), 10 rendered
stereo pairs of the demo rig, and matched pixels of that rig for triangulation (one CSV pair, and a glob of
Parquet pairs for the Dask path).
"""

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _save_png(path, img):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, img, cmap="gray", vmin=0, vmax=255)


def make_inputs(folder, n_mono=20, n_stereo=10, n_points=200_000):
    from flatport.calib import StereoRig
    from flatport.data_synth import BoardSpec, render_board_image, stereo_rig, stereo_views
    from flatport.data_synth.rig import stereo_scene_points
    from flatport.data_synth.views import typical_scene

    folder = Path(folder)
    spec = BoardSpec(kind="checkerboard", cols=9, rows=6, square=0.03)
    scene = typical_scene(21, n_views=n_mono, noise_px=0.0)
    (folder / "mono").mkdir(parents=True)
    for i, (rvec, tvec) in enumerate(scene.poses):
        img = render_board_image(
            scene.camera, spec, rvec, tvec, image_size=scene.image_size, supersample=2, blur_px=0.8, seed=i
        )
        _save_png(folder / "mono" / f"view{i:02d}.png", img)
    (folder / "mono_intrinsics.json").write_text(
        json.dumps({"K": np.asarray(scene.K).tolist(), "dist": np.asarray(scene.dist).tolist()})
    )
    rig = stereo_rig(baseline=0.2)
    views = stereo_views(rig, spec.object_points(), n_stereo, seed=0, noise_px=0.0)
    for side in ("left", "right"):
        (folder / "stereo" / side).mkdir(parents=True)
    for i, (pl, pr) in enumerate(zip(views.poses_left, views.poses_right, strict=True)):
        for side, cam, pose in (("left", rig.left, pl), ("right", rig.right, pr)):
            img = render_board_image(
                cam, spec, *pose, image_size=rig.image_size, supersample=2, blur_px=0.8, seed=i
            )
            _save_png(folder / "stereo" / side / f"pair{i:02d}.png", img)
    intr = {"K1": rig.left.K, "dist1": rig.left.dist, "K2": rig.right.K, "dist2": rig.right.dist}
    (folder / "stereo_intrinsics.json").write_text(
        json.dumps({k: np.asarray(v).tolist() for k, v in intr.items()})
    )
    StereoRig(rig.left, rig.right, rig.R, rig.t).save(folder / "rig.json")
    sp = stereo_scene_points(rig, n_points, depth=(0.5, 8.0), seed=3, noise_px=0.2)
    ids = np.char.add("p", np.arange(n_points).astype(str))
    for side, uv in (("L", sp.pixels_left), ("R", sp.pixels_right)):
        np.savetxt(
            folder / f"{side}.csv", np.c_[ids, uv], fmt="%s", delimiter=",", header="id,u,v", comments=""
        )
    import pandas as pd

    (folder / "parts").mkdir()
    for k, sl in enumerate(np.array_split(np.arange(n_points), 4)):
        for side, uv in (("L", sp.pixels_left), ("R", sp.pixels_right)):
            pd.DataFrame(dict(id=ids[sl], u=uv[sl, 0], v=uv[sl, 1])).to_parquet(
                folder / "parts" / f"{side}_{k}.parquet"
            )


def commands(d, sizes):
    n_mono, n_stereo, n_points = sizes
    cal = ["--board", "9x6", "--square", "0.03", "--quiet"]
    k = f"{n_points // 1000}k"
    return [
        (
            f"calibrate ({n_mono} rendered views, detection included)",
            [
                "calibrate",
                "--images",
                f"{d}/mono",
                "--intrinsics",
                f"{d}/mono_intrinsics.json",
                "--out",
                f"{d}/o_mono.json",
                *cal,
            ],
        ),
        (
            f"calibrate-stereo ({n_stereo} rendered pairs)",
            [
                "calibrate-stereo",
                "--images",
                f"{d}/stereo",
                "--intrinsics",
                f"{d}/stereo_intrinsics.json",
                "--out",
                f"{d}/o_stereo.json",
                *cal,
            ],
        ),
        (
            f"triangulate refined, {k} points, one CSV pair",
            [
                "triangulate",
                "--rig",
                f"{d}/rig.json",
                "--left",
                f"{d}/L.csv",
                "--right",
                f"{d}/R.csv",
                "--out",
                f"{d}/o_points.csv",
                "--quiet",
            ],
        ),
        (
            f"triangulate refined, {k} points, glob of 4 Parquet pairs (Dask)",
            [
                "triangulate",
                "--rig",
                f"{d}/rig.json",
                "--left",
                f"{d}/parts/L_*.parquet",
                "--right",
                f"{d}/parts/R_*.parquet",
                "--out",
                f"{d}/o_points.parquet",
                "--quiet",
            ],
        ),
        (
            f"demo ({n_stereo} stereo views: render, detect, calibrate, triangulate)",
            ["demo", "--out", f"{d}/demo", "--views", str(n_stereo)],
        ),
    ]


def _timed(argv, env):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "flatport.cli.main", *argv], capture_output=True, text=True, env=env, cwd=ROOT
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, r.returncode, (r.stderr or r.stdout)[-300:]


def run_cli_bench(out_dir=None, quick=False, log=print):
    with tempfile.TemporaryDirectory(prefix="flatport-cli-bench-") as tmp:
        d = Path(tmp)
        log("  cli: rendering the inputs")
        sizes = (8, 5, 20_000) if quick else (20, 10, 200_000)
        make_inputs(d, *sizes)
        rows = []
        for k, (name, argv) in enumerate(commands(d, sizes)):
            # a cache folder of its own per command: its first process starts from nothing
            cache = d / f"jax-cache-{k}"
            env = dict(os.environ, FLATPORT_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
            times = {}
            for run in ("first", "second"):
                wall, cpu, rc, tail = _timed(argv, env)
                times[run] = (wall, cpu, rc, tail)
                log(f"  cli: {name}: {run} process {wall:.1f} s wall, {cpu:.1f} s CPU, exit {rc}")
            row = {
                "command": name,
                "first_process_wall_s": times["first"][0],
                "first_process_cpu_s": times["first"][1],
                "second_process_wall_s": times["second"][0],
                "second_process_cpu_s": times["second"][1],
                "exit_codes": [times["first"][2], times["second"][2]],
                "cache_MB": sum(f.stat().st_size for f in cache.rglob("*") if f.is_file()) / 1e6,
            }
            if times["first"][2] or times["second"][2]:
                row["error"] = times["second"][3] or times["first"][3]
            rows.append(row)
        return rows
