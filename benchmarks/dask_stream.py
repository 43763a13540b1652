"""A large archive through `flatport triangulate` on Dask: bounded memory.

An archive of N_ROWS matched observations (left and right id,u,v Parquet files, N_FILES pairs of one segment
each) streams through `flatport triangulate --left 'L_*.parquet' --right 'R_*.parquet' --out points.parquet`
in a child process; its peak resident memory (getrusage ru_maxrss of the child) against the size of the data
says whether the archive was held in memory or streamed. The rows are the triangulation bench's rig and scene
points, tiled (each file its own ids).
"""

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def write_archive(folder, n_files, rows_per_file):
    import pandas as pd

    from flatport.calib import StereoRig
    from flatport.data_synth.rig import stereo_rig, stereo_scene_points

    rig = stereo_rig(baseline=0.2)
    StereoRig(rig.left, rig.right, rig.R, rig.t).save(folder / "rig.json")
    sp = stereo_scene_points(rig, 4096, depth=(0.5, 8.0), seed=11, noise_px=0.2)
    reps = -(-rows_per_file // 4096)
    uv_l = np.tile(sp.pixels_left, (reps, 1))[:rows_per_file]
    uv_r = np.tile(sp.pixels_right, (reps, 1))[:rows_per_file]
    nbytes = 0
    for k in range(n_files):
        ids = np.arange(k * rows_per_file, (k + 1) * rows_per_file, dtype=np.int64)
        for side, uv in (("L", uv_l), ("R", uv_r)):
            path = folder / f"{side}_{k:04d}.parquet"
            pd.DataFrame(dict(id=ids, u=uv[:, 0], v=uv[:, 1])).to_parquet(path, index=False)
            nbytes += path.stat().st_size
    return nbytes


def run_dask_stream(out_dir=None, quick=False, log=print):
    n_files, rows = (8, 250_000) if quick else (50, 1_000_000)
    with tempfile.TemporaryDirectory(prefix="flatport-stream-") as tmp:
        d = Path(tmp)
        log(f"  stream: writing {n_files} x 2 Parquet files of {rows:,} rows")
        nbytes = write_archive(d, n_files, rows)
        argv = [
            sys.executable,
            "-m",
            "flatport.cli.main",
            "triangulate",
            "--rig",
            str(d / "rig.json"),
            "--left",
            str(d / "L_*.parquet"),
            "--right",
            str(d / "R_*.parquet"),
            "--method",
            "midpoint",
            "--out",
            str(d / "points.parquet"),
            "--quiet",
        ]
        env = dict(os.environ, PYTHONPATH=str(ROOT), FLATPORT_CACHE_DIR=str(d / "cache"))
        t0 = time.perf_counter()
        r = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT)
        wall = time.perf_counter() - t0
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        n = n_files * rows
        out = {
            "rows": n,
            "file_pairs": n_files,
            "command": "flatport triangulate --left 'L_*.parquet' --right 'R_*.parquet' --method midpoint --out points.parquet",
            "input_parquet_MB": nbytes / 1e6,
            "output_parquet_MB": (d / "points.parquet").stat().st_size / 1e6 if r.returncode == 0 else None,
            # the arrays alone, had it all been loaded: 4 input pixels + 3 coordinates, gap, 2 errors and id (8 B each)
            "in_memory_arrays_MB": n * 8 * 11 / 1e6,
            "peak_rss_MB": usage.ru_maxrss / 1024,
            "wall_s": wall,
            "rows_per_s": n / wall,
            "exit_code": r.returncode,
            "stdout": r.stdout.strip()[-200:],
        }
        if r.returncode:
            out["error"] = r.stderr[-500:]
        log(
            f"  stream: {n:,} rows in {wall:.0f} s, peak RSS {out['peak_rss_MB']:.0f} MB, exit {r.returncode}"
        )
        return [out]
