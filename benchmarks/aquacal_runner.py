"""Run one AquaCal task on arrays from an npz file; write the results to another npz file.

Usage (inside AquaCal's own environment, numpy + aquacal only, never flatport/jax):

    .venv-aquacal/bin/python benchmarks/aquacal_runner.py TASK in.npz out.npz

TASK is ``project``, ``triangulate``, ``calibrate`` or ``load_project`` (a calibration.json through
AquaCal's own loader and projector). Cameras are described in our conventions
(benchmarks/AQUACAL_NOTES.md): per camera C, K (C,3,3), dist (C,5) OpenCV k1 k2 p1 p2 k3,
R_cam_from_world (C,3,3), t_cam_from_world (C,3) with x_cam = R x_world + t, and the flat port
{X : port_n . X = port_d} in that camera's frame (port_n unit, camera -> water; port_d > 0, m);
``ratio`` = n_water / n_air. A single camera may drop the leading C axis. AquaCal needs one world
frame whose +Z is the common water direction, so the ports must be parallel in the world frame;
this script rotates the world into such a frame (rotation only) and back, outside the timed calls.
Lengths in metres, pixels with (0,0) the centre of the top-left pixel (same as OpenCV/AquaCal).
"""

import os
import sys
import time
from importlib.metadata import version

# This script's folder holds our bridge module benchmarks/aquacal.py, which would shadow the
# aquacal package (Python puts the script's folder first on sys.path): drop that entry.
_HERE = os.path.dirname(os.path.realpath(__file__))
sys.path[:] = [p for p in sys.path if os.path.realpath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402

# Ports closer to parallel than this (max abs difference of world-frame unit normals) count as one
# water surface; AquaCal cannot represent anything else.
PARALLEL_TOL = 1e-9
AQUACAL_NORMAL = np.array([0.0, 0.0, -1.0])  # AquaCal: unit normal from water toward air


def _cams(inp):
    """Camera arrays from the inputs, each with a leading camera axis; ValueError on bad shapes."""
    if "K" not in inp:
        raise ValueError("inputs: missing 'K' (3,3) or (C,3,3) camera matrix")
    K = np.asarray(inp["K"], np.float64)
    K = K[None] if K.ndim == 2 else K
    c = K.shape[0]
    spec = {
        "dist": (5,),
        "R_cam_from_world": (3, 3),
        "t_cam_from_world": (3,),
        "port_n": (3,),
        "port_d": (),
    }
    cams = {"K": K}
    for key, shape in spec.items():
        if key not in inp:
            raise ValueError(f"inputs: missing {key!r}, shape {shape} or (C,) + {shape}")
        a = np.asarray(inp[key], np.float64)
        a = a.reshape((c,) + shape) if a.shape == shape and c == 1 else a
        if a.shape != (c,) + shape:
            raise ValueError(
                f"inputs: {key!r} has shape {a.shape}, expected {(c,) + shape} (or {shape} for one camera)"
            )
        cams[key] = a
    if K.shape[1:] != (3, 3):
        raise ValueError(f"inputs: 'K' has shape {K.shape}, expected (3,3) or (C,3,3)")
    if np.any(cams["port_d"] <= 0):
        raise ValueError("inputs: 'port_d' must be > 0 (camera in air, in front of the port)")
    nrm = np.linalg.norm(cams["port_n"], axis=1)
    if np.any(np.abs(nrm - 1.0) > 1e-12):
        raise ValueError("inputs: 'port_n' must be unit vectors (normalise them first)")
    return cams


def _rot_to_z(m):
    """Rotation Q with Q @ m = +e_z (minimal rotation); exactly I when m is exactly +e_z."""
    ez = np.array([0.0, 0.0, 1.0])
    if np.array_equal(m, ez):
        return np.eye(3)
    v = np.cross(m, ez)
    s, c = np.linalg.norm(v), float(m @ ez)
    if s < 1e-15:  # m = -e_z: half turn about x
        return np.diag([1.0, -1.0, -1.0])
    k = v / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


def _image_size(inp, K, i):
    """(width, height) for camera i: `image_size` (2,) or (C,2) if given, else from the
    principal point. AquaCal stores it but no projection or calibration step here reads it."""
    if "image_size" in inp:
        s = np.asarray(inp["image_size"]).reshape(-1, 2)
        return int(s[min(i, len(s) - 1), 0]), int(s[min(i, len(s) - 1), 1])
    return int(2 * K[i, 0, 2] + 1), int(2 * K[i, 1, 2] + 1)


def _aquacal_setup(cams, inp):
    """AquaCal Camera list + Interface + world rotation Q (aquacal world = Q @ our world)."""
    from aquacal.config.schema import CameraExtrinsics, CameraIntrinsics
    from aquacal.core.camera import Camera
    from aquacal.core.interface_model import Interface

    R, t, n, d = (cams[k] for k in ("R_cam_from_world", "t_cam_from_world", "port_n", "port_d"))
    m = np.einsum("cji,cj->ci", R, n)  # port normals in our world frame, R^T n
    if np.max(np.abs(m - m[0])) > PARALLEL_TOL:
        raise ValueError(
            "inputs: ports are not parallel in the world frame (R^T port_n differs between "
            "cameras); AquaCal models one water surface normal shared by all cameras"
        )
    Q = _rot_to_z(m[0])
    ratio = float(inp["ratio"])
    n_air = float(inp.get("n_air", 1.0))
    cameras, dists = [], {}
    for i in range(len(R)):
        name = f"cam{i:03d}"  # zero-padded: AquaCal sorts camera names
        intr = CameraIntrinsics(
            K=cams["K"][i].copy(),
            dist_coeffs=cams["dist"][i].copy(),
            image_size=_image_size(inp, cams["K"], i),
        )
        ext = CameraExtrinsics(R=R[i] @ Q.T, t=t[i].copy())
        cameras.append(Camera(name, intr, ext))
        dists[name] = float(d[i] - n[i] @ t[i])  # water Z in aquacal world; h_c = port_d
    iface = Interface(
        normal=AQUACAL_NORMAL.copy(), camera_distances=dists, n_air=n_air, n_water=n_air * ratio
    )
    return cameras, iface, Q


def _median_time(fn, repeats):
    """Median wall and CPU seconds of fn() over `repeats` runs after one warm-up.

    CPU time (process_time) is reported too because the benchmark machines are shared; returns
    (wall, cpu, first output).
    """
    out = fn()
    walls, cpus = [], []
    for _ in range(max(int(repeats), 1)):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.median(cpus)), out


def _timing(n, wall, cpu):
    """Timing outputs for n points."""
    return {"seconds": wall, "cpu_seconds": cpu, "points_per_second": n / wall if wall > 0 else np.inf}


def task_project(inp):
    """points (N,3) world -> pixels (N,2), NaN where AquaCal fails; nan_reason (N,) int8 codes."""
    from aquacal.core.refractive_geometry import refractive_project_batch

    cams = _cams(inp)
    if len(cams["K"]) != 1:
        raise ValueError("project: give exactly one camera")
    pts = np.asarray(inp["points"], np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"inputs: 'points' has shape {pts.shape}, expected (N,3)")
    (cam,), iface, Q = _aquacal_setup(cams, inp)
    pts_a = pts if np.array_equal(Q, np.eye(3)) else pts @ Q.T
    reason = np.zeros(len(pts_a), np.int8)
    pix = refractive_project_batch(cam, iface, pts_a, nan_reason_out=reason)
    wall, cpu, _ = _median_time(
        lambda: refractive_project_batch(cam, iface, pts_a), int(inp.get("repeats", 5))
    )
    out = {"pixels": pix, "nan_reason": reason, "valid": np.all(np.isfinite(pix), axis=1)}
    return out | _timing(len(pts), wall, cpu)


def _calibration_result(cameras, iface, board_config=None):
    """A CalibrationResult shell holding cameras + interface (what triangulate_point reads)."""
    from aquacal.config.schema import (
        BoardConfig,
        CalibrationMetadata,
        CalibrationResult,
        CameraCalibration,
        DiagnosticsData,
        InterfaceParams,
    )

    cc = {
        c.name: CameraCalibration(
            name=c.name,
            intrinsics=c.intrinsics,
            extrinsics=c.extrinsics,
            water_z=iface.get_water_z(c.name),
        )
        for c in cameras
    }
    board_config = board_config or BoardConfig(2, 2, 1.0, 0.5, "DICT_4X4_50")
    return CalibrationResult(
        cameras=cc,
        interface=InterfaceParams(normal=iface.normal, n_air=iface.n_air, n_water=iface.n_water),
        board=board_config,
        diagnostics=DiagnosticsData(0.0, {}, 0.0, 0.0),
        metadata=CalibrationMetadata("", version("aquacal"), "", 0, 0),
    )


def task_triangulate(inp):
    """pixels (C,N,2), NaN = unseen -> points (N,3) world via aquacal triangulate_point."""
    from aquacal.triangulation.triangulate import triangulate_point

    cams = _cams(inp)
    px = np.asarray(inp["pixels"], np.float64)
    c = len(cams["K"])
    if c < 2 or px.ndim != 3 or px.shape[0] != c or px.shape[2] != 2:
        raise ValueError(
            f"inputs: 'pixels' has shape {px.shape}, expected (C,N,2) with C >= 2 cameras (C = {c} here)"
        )
    cameras, iface, Q = _aquacal_setup(cams, inp)
    calib = _calibration_result(cameras, iface)
    names = [cm.name for cm in cameras]
    seen = np.all(np.isfinite(px), axis=2)  # (C,N)
    obs = [{names[i]: px[i, j] for i in range(c) if seen[i, j]} for j in range(px.shape[1])]

    def run():
        out = np.full((len(obs), 3), np.nan)
        for j, o in enumerate(obs):
            X = triangulate_point(calib, o)
            if X is not None:
                out[j] = X
        return out

    wall, cpu, X_a = _median_time(run, int(inp.get("repeats", 1)))
    X = X_a if np.array_equal(Q, np.eye(3)) else X_a @ Q  # back to our world: Q^T x
    return {"points": X, "valid": np.all(np.isfinite(X), axis=1)} | _timing(len(obs), wall, cpu)


def _board(inp):
    """AquaCal BoardGeometry: native ChArUco grid, or our own corner table `board_points`."""
    from aquacal.config.schema import BoardConfig
    from aquacal.core.board import BoardGeometry

    if "board_points" in inp:
        bp = np.asarray(inp["board_points"], np.float64)
        if bp.ndim != 2 or bp.shape[1] != 3:
            raise ValueError(f"inputs: 'board_points' has shape {bp.shape}, expected (M,3)")
        cfg = BoardConfig(len(bp) + 1, 2, float(inp.get("board_square", 0.01)), 0.005, "DICT_4X4_50")
        board = BoardGeometry(cfg)
        # AquaCal reads corners only through this table (get_corner_array, transform_corners).
        board._corner_positions = {i: p.copy() for i, p in enumerate(bp)}
        return board
    for k in ("board_cols", "board_rows", "board_square"):
        if k not in inp:
            raise ValueError(f"inputs: give 'board_points' (M,3) or board_cols/rows/square; missing {k!r}")
    sq = float(inp["board_square"])
    cfg = BoardConfig(int(inp["board_cols"]) + 1, int(inp["board_rows"]) + 1, sq, 0.75 * sq, "DICT_4X4_50")
    return BoardGeometry(cfg)


def task_calibrate(inp):
    """Corner detections (flat rows) -> AquaCal Stage 2+3 estimate, in our conventions."""
    from aquacal.calibration.extrinsics import build_pose_graph, estimate_extrinsics
    from aquacal.calibration.interface_estimation import optimize_interface
    from aquacal.config.schema import CameraIntrinsics, Detection, DetectionResult, FrameDetections
    from aquacal.core.camera import Camera
    from aquacal.core.interface_model import Interface
    from aquacal.core.refractive_geometry import refractive_project_batch
    from aquacal.utils.transforms import rvec_to_matrix

    K = np.asarray(inp["K"], np.float64)
    K = K[None] if K.ndim == 2 else K
    c = len(K)
    dist = np.asarray(inp["dist"], np.float64).reshape(c, 5)
    cam_i, view_i, corner_i = (
        np.asarray(inp[k]).astype(np.int64) for k in ("det_cam", "det_view", "det_corner")
    )
    det_px = np.asarray(inp["det_px"], np.float64)
    if det_px.shape != (len(cam_i), 2) or not (len(cam_i) == len(view_i) == len(corner_i)):
        raise ValueError(
            "inputs: det_cam, det_view, det_corner (D,) and det_px (D,2) must "
            "have one row per observed corner"
        )
    board = _board(inp)
    names = [f"cam{i:03d}" for i in range(c)]
    ref = names[int(inp.get("reference_camera", 0))]
    ratio, n_air = float(inp["ratio"]), float(inp.get("n_air", 1.0))
    intr = {
        names[i]: CameraIntrinsics(
            K=K[i].copy(), dist_coeffs=dist[i].copy(), image_size=_image_size(inp, K, i)
        )
        for i in range(c)
    }
    views = np.unique(view_i)
    frames = {}
    for v in views:
        dets = {}
        for i in range(c):
            sel = (view_i == v) & (cam_i == i)
            if np.any(sel):
                dets[names[i]] = Detection(
                    corner_ids=corner_i[sel].astype(np.int32), corners_2d=det_px[sel].copy()
                )
        frames[int(v)] = FrameDetections(frame_idx=int(v), detections=dets)
    detections = DetectionResult(frames=frames, camera_names=names, total_frames=len(views))
    estimate_tilt = bool(inp.get("estimate_tilt", True))
    wz0 = float(inp.get("initial_water_z", 0.15))  # AquaCal's own default seed, metres

    c0, t0 = time.process_time(), time.perf_counter()
    graph = build_pose_graph(detections, min_cameras=2 if c >= 2 else 1)
    # AquaCal's own synthetic pipeline (datasets.pipelines.calibrate_synthetic) gives Stage 2 the interface
    # height for a refractive PnP; `pnp_water_z` does the same (default: plain PnP, as calibrate_from_detections)
    pnp_wz = {nm: float(inp["pnp_water_z"]) for nm in names} if "pnp_water_z" in inp else None
    ext0 = estimate_extrinsics(
        graph, intr, board, ref, water_zs=pnp_wz, interface_normal=AQUACAL_NORMAL.copy(), n_air=n_air,
        n_water=n_air * ratio,
    )  # fmt: skip
    ext, wz, poses, rms_opt = optimize_interface(
        detections=detections,
        intrinsics=intr,
        initial_extrinsics=ext0,
        board=board,
        reference_camera=ref,
        initial_water_zs={nm: wz0 for nm in names},
        interface_normal=AQUACAL_NORMAL.copy(),
        n_air=n_air,
        n_water=n_air * ratio,
        loss=str(inp.get("loss", "huber")),
        loss_scale=float(inp.get("loss_scale", 1.0)),
        min_corners=int(inp.get("min_corners", 4)),
        verbose=0,
        normal_fixed=not estimate_tilt,
    )
    sec, cpu = time.perf_counter() - t0, time.process_time() - c0

    # Reprojection RMS over corners, |detected - projected| (AquaCal's definition).
    pose_by_view = {bp.frame_idx: bp for bp in poses}
    iface = Interface(AQUACAL_NORMAL.copy(), dict(wz), n_air=n_air, n_water=n_air * ratio)
    res = []
    for v, fd in frames.items():
        if v not in pose_by_view:
            continue
        bp = pose_by_view[v]
        Rb = rvec_to_matrix(bp.rvec)
        for nm, det in fd.detections.items():
            pts = board.get_corner_array(det.corner_ids) @ Rb.T + bp.tvec
            proj = refractive_project_batch(Camera(nm, intr[nm], ext[nm]), iface, pts)
            res.append(det.corners_2d - proj)
    res = np.concatenate(res)
    ok = np.all(np.isfinite(res), axis=1)
    rms = float(np.sqrt(np.mean(np.sum(res[ok] ** 2, axis=1))))

    R = np.stack([ext[nm].R for nm in names])
    t = np.stack([ext[nm].t for nm in names])
    water_z = float(wz[ref])
    Cz = np.array([ext[nm].C[2] for nm in names])
    board_rvec = np.full((len(views), 3), np.nan)
    board_tvec = np.full((len(views), 3), np.nan)
    for j, v in enumerate(views):
        if int(v) in pose_by_view:
            board_rvec[j], board_tvec[j] = pose_by_view[int(v)].rvec, pose_by_view[int(v)].tvec
    return {
        "R_cam_from_world": R,
        "t_cam_from_world": t,  # AquaCal world: Z = into water
        "water_z": water_z,
        "port_n": R[:, :, 2],  # R e_z: water direction in each camera frame
        "port_d": np.array([wz[nm] for nm in names]) - Cz,
        "ratio": ratio,
        "ratio_estimated": False,
        "rms_px": rms,
        "rms_optimizer": float(rms_opt),
        "n_invalid": int(np.sum(~ok)),
        "views": views,
        "board_rvec": board_rvec,
        "board_tvec": board_tvec,
        "seconds": sec,
        "cpu_seconds": cpu,
    }


def task_load_project(inp):
    """A calibration.json read by AquaCal's own loader, then points (N,3) of its world projected by each of
    its cameras (the file's order) with AquaCal's projector -> pixels (C,N,2), names (C,)."""
    from aquacal.core.camera import Camera
    from aquacal.core.interface_model import Interface
    from aquacal.core.refractive_geometry import refractive_project_batch
    from aquacal.io.serialization import load_calibration

    result = load_calibration(str(inp["calibration_json"]))
    pts = np.asarray(inp["points"], np.float64)
    iface = Interface(
        normal=np.asarray(result.interface.normal, np.float64),
        camera_distances={name: cam.water_z for name, cam in result.cameras.items()},
        n_air=result.interface.n_air,
        n_water=result.interface.n_water,
    )
    pix = [
        refractive_project_batch(Camera(name, cam.intrinsics, cam.extrinsics), iface, pts)
        for name, cam in result.cameras.items()
    ]
    return {"pixels": np.stack(pix), "names": np.array(list(result.cameras))}


TASKS = {
    "project": task_project,
    "triangulate": task_triangulate,
    "calibrate": task_calibrate,
    "load_project": task_load_project,
}


def main(argv):
    """CLI entry: TASK in.npz out.npz; exit 2 on usage error, exception text on stderr."""
    if len(argv) != 4 or argv[1] not in TASKS:
        sys.stderr.write(f"usage: {argv[0]} {{{','.join(TASKS)}}} in.npz out.npz\n")
        return 2
    with np.load(argv[2], allow_pickle=False) as f:
        inp = {k: f[k] for k in f.files}
    out = TASKS[argv[1]](inp)
    import cv2  # AquaCal's own dependency; its IPP state sets AquaCal's speed (see notes)

    out["aquacal_version"] = version("aquacal")
    out["opencv_version"] = cv2.__version__
    out["opencv_ipp"] = bool(cv2.ipp.useIPP())
    np.savez(argv[3], **{k: np.asarray(v) for k, v in out.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
