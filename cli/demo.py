"""`flatport demo`: the toolkit end to end on a built-in scene, no arguments.

A stereo rig of two housings (5 cm and 4.7 cm flat ports, slightly tilted); rendered 8-bit checkerboard images
through the ports; OpenCV corner detection; mono and stereo housing calibration (port normal, distance,
refraction ratio, rig pose) with uncertainties and the model verdict; refined triangulation of a test grid and of
synthetic fish; dense stereo of a rendered fish scene with the calibrated rig. Prints a compact summary and writes
JSON, YAML, PLY and PNG outputs under ./flatport-demo/.
"""

import time

import numpy as np

from . import _io

N_VIEWS = 10
BOARD = (9, 6, 0.03)  # inner corners per row, per column, square [m]


def add_parser(sub):
    p = sub.add_parser("demo", help="run the toolkit end to end on a built-in underwater scene")
    p.add_argument("--out", default="flatport-demo", help="output folder (default: ./flatport-demo)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=N_VIEWS, help=f"stereo board views (default {N_VIEWS})")
    p.set_defaults(func=run)


class Stages:
    """Times each stage and prints progress."""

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
                    print(f"[demo] {name}: {stages.times[name]:.1f} s", flush=True)

        return _Stage()


def _angle_deg(a, b):
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def _rotation_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _render_and_detect(rig, views, spec, stage, seed):
    from flatport import opencv_adapter
    from flatport.data_synth import render_board_image

    found_l, found_r, idx = [], [], []
    with stage(f"render {2 * len(views.poses_left)} images and detect corners"):
        for i, (pl, pr) in enumerate(zip(views.poses_left, views.poses_right, strict=True)):
            # a real capture's blur and sensor noise; each image its own noise draw
            img_l, img_r = (
                render_board_image(
                    cam,
                    spec,
                    *pose,
                    image_size=rig.image_size,
                    supersample=2,
                    blur_px=0.8,
                    noise_std=1.0,
                    seed=s,
                )
                for cam, pose, s in ((rig.left, pl, seed + i), (rig.right, pr, seed + 100 + i))
            )
            cl = opencv_adapter.find_chessboard_corners(img_l, spec.pattern_size)
            cr = opencv_adapter.find_chessboard_corners(img_r, spec.pattern_size)
            if cl is None or cr is None:
                print(f"  view {i}: board not found in {'left' if cl is None else 'right'} image, skipped")
                continue
            found_l.append(cl)
            found_r.append(cr)
            idx.append(i)
            if i == 0:
                stage.outputs.add_file(
                    stage.out / "view0_left.png", lambda tmp, im=img_l: _save_gray(tmp, im)
                )
    return found_l, found_r, idx


def _port_rows(name, true_port, est, result):
    std = result.std
    rows = [
        (
            f"{name} port distance d [mm]",
            1e3 * float(true_port.distance),
            1e3 * float(est.distance),
            1e3 * std.get("distance", np.nan),
        ),
        (f"{name} ratio r", float(true_port.ratio), float(est.ratio), std.get("ratio", np.nan)),
        (
            f"{name} normal tilt [deg]",
            _angle_deg(true_port.normal, [0, 0, 1]),
            _angle_deg(est.normal, [0, 0, 1]),
            result.normal_std_deg,
        ),
        (f"{name} normal error [deg]", 0.0, _angle_deg(true_port.normal, est.normal), result.normal_std_deg),
    ]
    return rows


def _calibration_step(rig, obj, found_l, found_r, stage, summary):
    """Stereo calibration of the detected corners: prints the truth against the estimates, queues rig.json and
    rig.yaml. Returns (the estimated rig, the calibration result)."""
    from flatport import calib, opencv_adapter

    out, outputs = stage.out, stage.outputs
    with stage("stereo calibration (both housings + rig pose)"):
        res = calib.calibrate_stereo(
            obj, found_l, found_r, rig.left.K, rig.left.dist, rig.right.K, rig.right.dist
        )
    est = res.rig
    rows = _port_rows("left", rig.left.port, est.left.port, res.left) + _port_rows(
        "right", rig.right.port, est.right.port, res.right
    )
    dR = _rotation_deg(np.asarray(est.R) @ np.asarray(rig.R).T)
    dt = 1e3 * float(np.linalg.norm(np.asarray(est.t) - np.asarray(rig.t)))
    rows += [
        ("rig rotation error [deg]", 0.0, dR, res.rotation_std_deg),
        ("rig translation error [mm]", 0.0, dt, np.nan),
    ]
    print(
        f"  RMS {res.rms:.3f} px (left {res.rms_left:.3f}, right {res.rms_right:.3f}), {res.num_steps} solver steps"
    )
    print(f"  {'parameter':32s} {'true':>10s} {'estimated':>10s} {'sigma':>9s}")
    for name, true, value, sigma in rows:
        sig = f"{sigma:9.4f}" if np.isfinite(sigma) else "     held" if "ratio" in name else "        -"
        print(f"  {name:32s} {true:10.4f} {value:10.4f} {sig}")
    for side, r in (("left", res.left), ("right", res.right)):
        for group, why in r.held.items():
            if group not in res.determined.get(side, ()):
                print(f"  {side}: held {group}: {why[1] if isinstance(why, tuple) else why}")
    for t in res.model_tests:
        verdict = "kept free" if t["kept"] else "held"
        print(
            f"  {t['camera']}: {t['group']} re-tested on the joint fit (delta chi2 {t['delta_chi2']:.1f}): {verdict}"
        )
    summary["calibration"] = [
        dict(zip(("parameter", "true", "estimated", "sigma"), r, strict=True)) for r in rows
    ]
    summary["calibration_rms_px"] = float(res.rms)
    outputs.add_json(out / "rig.json", est.to_dict())
    rig_yaml = {
        "K1": np.asarray(est.left.K),
        "dist1": np.asarray(est.left.dist),
        "K2": np.asarray(est.right.K),
        "dist2": np.asarray(est.right.dist),
        "R": np.asarray(est.R),
        "T": np.asarray(est.t).reshape(3, 1),
        "port1_normal": np.asarray(est.left.port.normal).reshape(3, 1),
        "port1_distance": float(est.left.port.distance),
        "port1_ratio": float(est.left.port.ratio),
        "port2_normal": np.asarray(est.right.port.normal).reshape(3, 1),
        "port2_distance": float(est.right.port.distance),
        "port2_ratio": float(est.right.port.ratio),
    }
    outputs.add_file(out / "rig.yaml", lambda tmp: opencv_adapter.write_yaml(tmp, rig_yaml))

    return est, res


def _triangulation_step(rig, est, res, seed, stage, summary):
    """Refined triangulation of a test grid and synthetic fish seen with 0.2 px noise: prints the errors
    against the truth, queues points.ply and demo.png."""
    from flatport import reconstruct
    from flatport.data_synth import synthetic_fish

    out, outputs = stage.out, stage.outputs
    rng = np.random.default_rng(seed)
    with stage("triangulate a test grid and synthetic fish (refined, with covariance)"):
        gx, gy, gz = np.meshgrid(np.linspace(-0.6, 0.6, 7), np.linspace(-0.4, 0.4, 5), [1.0, 2.0, 3.0, 4.0])
        grid = np.c_[gx.ravel() * gz.ravel() / 2, gy.ravel() * gz.ravel() / 2, gz.ravel()]
        fish = synthetic_fish(40, seed=seed, rig=rig)
        pts = np.concatenate([grid, fish.points.reshape(-1, 3)])
        uv_l = np.asarray(rig.left.project(pts)) + rng.normal(0, 0.2, (len(pts), 2))
        uv_r = np.asarray(rig.right.project(np.asarray(rig.to_right(pts)))) + rng.normal(
            0, 0.2, (len(pts), 2)
        )
        tri = reconstruct.triangulate(est, uv_l, uv_r, method="refined", sigma_px=0.2)
        naive = reconstruct.triangulate(est, uv_l, uv_r, method="midpoint")
    P = np.asarray(tri.points)
    err = np.linalg.norm(P - pts, axis=1)
    g = len(grid)
    for depth in (1.0, 2.0, 3.0, 4.0):
        sel = np.isclose(grid[:, 2], depth)
        print(f"  grid at {depth:.0f} m: 3D error median {1e3 * np.nanmedian(err[:g][sel]):6.2f} mm")
    ends = P[g:].reshape(-1, 2, 3)
    lengths = np.linalg.norm(ends[:, 0] - ends[:, 1], axis=1)
    rel = np.abs(lengths - fish.length) / fish.length
    print(
        f"  fish lengths ({len(lengths)} fish, {fish.length.min():.2f}-{fish.length.max():.2f} m): median error {100 * np.nanmedian(rel):.2f} %"
    )
    summary["grid_error_mm_median"] = float(1e3 * np.nanmedian(err[:g]))
    summary["fish_length_error_pct_median"] = float(100 * np.nanmedian(rel))
    summary["midpoint_vs_refined_mm_median"] = float(
        1e3 * np.nanmedian(np.linalg.norm(np.asarray(naive.points) - P, axis=1))
    )
    outputs.add_stream(out / "points.ply", lambda f: _write_ply(f, P[np.all(np.isfinite(P), axis=1)]))
    outputs.add_file(out / "demo.png", lambda tmp: _plots(tmp, grid, err[:g], res))


def run(args):
    from flatport.data_synth import BoardSpec, stereo_rig, stereo_views

    out = _io.check_output_folder(args.out, "--out")
    if args.views < 3:
        raise ValueError(f"--views must be >= 3 (the calibration needs 3 views or more), got {args.views}")
    stage = Stages()
    stage.out = out
    # every file is written at the end, together (a failure on the way leaves nothing half written)
    stage.outputs = outputs = _io.Outputs()
    summary = {"seed": args.seed, "views": args.views}

    with stage("build the scene (stereo rig of two housings, board views)"):
        rig = stereo_rig(baseline=0.2)
        spec = BoardSpec(kind="checkerboard", cols=BOARD[0], rows=BOARD[1], square=BOARD[2])
        views = stereo_views(rig, spec.object_points(), args.views, seed=args.seed, noise_px=0.0)
    found_l, found_r, idx = _render_and_detect(rig, views, spec, stage, args.seed)
    if len(idx) < 3:
        raise ValueError(f"only {len(idx)} views detected in both images; need at least 3")
    obj = [spec.object_points() for _ in idx]
    det_err = np.concatenate(
        [np.linalg.norm(found_l[k] - views.true_image_points_left[i], axis=1) for k, i in enumerate(idx)]
    )
    print(
        f"  detected {len(idx)}/{args.views} views; corner error vs truth {np.sqrt(np.mean(det_err**2)):.3f} px RMS"
    )
    summary["detection_rms_px"] = float(np.sqrt(np.mean(det_err**2)))

    est, res = _calibration_step(rig, obj, found_l, found_r, stage, summary)
    _triangulation_step(rig, est, res, args.seed, stage, summary)
    summary["dense"] = _dense_step(rig, est, stage, out, args.seed)
    summary["stage_seconds"] = stage.times
    summary["total_seconds"] = float(sum(stage.times.values()))
    outputs.add_json(out / "summary.json", summary)
    outputs.commit()
    print(
        f"[demo] total {summary['total_seconds']:.1f} s; wrote {out}/summary.json, rig.json, rig.yaml, points.ply, "
        "dense_cloud.ply, *.png"
    )
    return 0


DENSE_SCALE = 0.5  # the dense step runs on a 640 x 480 pair: a few seconds, not a minute
DENSE_RANGE = (0.5, 4.0)


def _dense_step(rig, est, stage, out, seed):
    """Render a fish in front of a textured background through both ports and reconstruct it densely with
    the rig the demo just calibrated; the truth is the render's exact depth."""
    from flatport import reconstruct
    from flatport.data_synth import fish_scene, render_stereo_pair, scaled_rig

    from .dense import save_depth_picture, write_ply_cloud

    with stage("dense stereo of a rendered fish scene (640x480, calibrated rig)"):
        true_half = scaled_rig(rig, DENSE_SCALE)
        est_half = scaled_rig(est, DENSE_SCALE, image_size=rig.image_size)
        pair = render_stereo_pair(
            true_half, fish_scene(1.2, 2.6, seed=seed), supersample=1, blur_px=0.5, noise_std=1.0, seed=seed
        )
        res = reconstruct.dense_stereo(est_half, pair.left, pair.right, DENSE_RANGE)
    rel = np.abs(res.depth[res.valid] / pair.depth_left[res.valid] - 1)
    print(
        f"  dense: {res.valid.mean():.0%} of {res.valid.size} pixels matched; depth error vs truth median "
        f"{100 * np.median(rel):.2f} %, 90th percentile {100 * np.percentile(rel, 90):.2f} %"
    )
    outputs = stage.outputs
    outputs.add_file(out / "dense_depth.png", lambda tmp: save_depth_picture(tmp, res.depth, DENSE_RANGE))
    grey = np.repeat(pair.left[res.valid][:, None], 3, axis=1)
    outputs.add_file(
        out / "dense_cloud.ply", lambda tmp: write_ply_cloud(tmp, res.points, grey, res.confidence[res.valid])
    )
    outputs.add_file(out / "dense_left.png", lambda tmp: _save_gray(tmp, pair.left))
    return dict(
        valid_share=float(res.valid.mean()),
        median_error_pct=float(100 * np.median(rel)),
        p90_error_pct=float(100 * np.percentile(rel, 90)),
    )


def _save_gray(path, img):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, img, cmap="gray", vmin=0, vmax=255, format="png")


def _write_ply(fh, pts):
    fh.write(
        f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    )
    for p in pts:
        fh.write(f"{p[0]:.9f} {p[1]:.9f} {p[2]:.9f}\n")


def _plots(path, grid, err, res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(grid[:, 2], 1e3 * err, "o", ms=3)
    ax[0].set(xlabel="depth [m]", ylabel="3D error [mm]", title="refined triangulation, 0.2 px noise")
    pv = np.asarray(res.per_view_rms)
    ax[1].bar(np.arange(len(pv)) - 0.2, pv[:, 0], 0.4, label="left")
    ax[1].bar(np.arange(len(pv)) + 0.2, pv[:, 1], 0.4, label="right")
    ax[1].set(xlabel="view", ylabel="RMS residual [px]", title="calibration residuals per view")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)
