"""`flatport demo`: the toolkit end to end on a built-in scene, no arguments.

Stage 1 (always): a checkerboard at 1-3 m behind a 5 cm flat port; the pixel error of the pinhole
approximation against exact refraction, and the projection speed. Later stages (when the calibration and
reconstruction packages are present) render the board, detect it, calibrate, triangulate. Outputs go to
./flatport-demo/ (or --out).
"""

import json
import time
from pathlib import Path

import numpy as np

K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])


def add_parser(sub):
    p = sub.add_parser("demo", help="run the toolkit on a built-in underwater scene")
    p.add_argument("--out", default="flatport-demo", help="output folder (default: ./flatport-demo)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


class Stages:
    def __init__(self):
        self.times = {}

    def __call__(self, name):
        stages = self

        class _Stage:
            def __enter__(self):
                print(f"[demo] {name} ...", flush=True)
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                stages.times[name] = time.perf_counter() - self.t0
                if exc[0] is None:
                    print(f"[demo] {name}: {stages.times[name]:.2f} s", flush=True)

        return _Stage()


def board_scene(rng):
    """A 9x6 board (30 mm squares) at 1-3 m, tilted, behind a 5 cm port tilted 1 degree."""
    import flatport

    cols, rows, sq = 9, 6, 0.03
    gx, gy = np.meshgrid(np.arange(cols) * sq, np.arange(rows) * sq)
    board = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    board -= board.mean(axis=0)
    poses = []
    for depth in np.linspace(1.0, 3.0, 5):
        rvec = rng.uniform(-0.5, 0.5, 3)
        tvec = np.array([rng.uniform(-0.3, 0.3) * depth, rng.uniform(-0.2, 0.2) * depth, depth])
        poses.append((rvec, tvec))
    tilt = np.radians(1.0)
    port = flatport.FlatPort([np.sin(tilt), 0.0, np.cos(tilt)], 0.05, 1.333)
    return board, poses, port


def stage_pinhole_error(stage, out, rng):
    import jax

    import flatport

    board, poses, port = board_scene(rng)
    cam = flatport.RefractiveCamera(K, DIST, port)
    air = flatport.RefractiveCamera(K, DIST, flatport.FlatPort(port.normal, 0.05, 1.0))
    Kw = K.copy()
    Kw[:2, :2] *= 1.333
    wet = flatport.RefractiveCamera(Kw, DIST, flatport.FlatPort(port.normal, 0.05, 1.0))
    rows = []
    with stage("refractive projection vs pinhole"):
        for rvec, tvec in poses:
            pts = np.asarray(flatport.transform_points(flatport.rotation_from_rvec(rvec), tvec, board))
            uv = np.asarray(cam.project(pts))
            e_air = np.linalg.norm(np.asarray(air.project(pts)) - uv, axis=1)
            e_wet = np.linalg.norm(np.asarray(wet.project(pts)) - uv, axis=1)
            rows.append(
                {
                    "board_distance_m": float(tvec[2]),
                    "pinhole_port_ignored_px_max": float(np.nanmax(e_air)),
                    "pinhole_in_water_f_times_r_px_max": float(np.nanmax(e_wet)),
                    "visible_corners": int(np.sum(np.isfinite(uv[:, 0]))),
                }
            )
    print("  board at  | pinhole, port ignored | pinhole in water (f*r) | corners in view")
    for r in rows:
        print(
            f"  {r['board_distance_m']:6.2f} m | {r['pinhole_port_ignored_px_max']:14.1f} px max"
            f" | {r['pinhole_in_water_f_times_r_px_max']:14.2f} px max | {r['visible_corners']}"
        )
    with stage("projection speed (1M points, warm)"):
        n = 1_000_000
        z = rng.uniform(1.0, 3.0, n)
        pts = np.c_[rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.45, 0.45, n) * z, z]
        fn = jax.jit(lambda p: cam.project(p))
        jax.block_until_ready(fn(pts))
        t0 = time.perf_counter()
        jax.block_until_ready(fn(pts))
        dt = time.perf_counter() - t0
    print(f"  RefractiveCamera.project: {n / dt / 1e6:.1f} M points/s ({dt * 1e9 / n:.1f} ns/point)")
    return {"pinhole_error": rows, "project_M_points_per_s": n / dt / 1e6}


def run(args):
    import flatport  # noqa: F401  (enables float64)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    stage = Stages()
    summary = {"seed": args.seed}
    summary |= stage_pinhole_error(stage, out, rng)
    summary["stage_seconds"] = stage.times
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(out / "summary.json")
    print(f"[demo] wrote {out / 'summary.json'}")
    return 0
