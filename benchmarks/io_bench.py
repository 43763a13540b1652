"""flatport.io against the peers' own code: files written by flatport.io, read and projected by the peer.

AquaCal (its own environment, benchmarks/aquacal.py): a calibration.json from `flatport.io.write_aquacal`, read
by AquaCal's `load_calibration` and projected by its `refractive_project_batch`, against flatport's pixels of
the same points. The rig: data_synth's three cameras above one water surface, each with a distorted lens, in a
reference frame tilted by 2.1 degrees (so that the writer's turn into AquaCal's world is exercised).
"""

import tempfile
from pathlib import Path

import numpy as np

import flatport
from flatport import io
from flatport.calib import Rig
from flatport.data_synth import multicam

BOARD = dict(squares_x=12, squares_y=9, square_size=0.06, marker_size=0.045, dictionary="DICT_5X5_100")
TILT_RVEC = np.array([0.02, -0.03, 0.0])  # the reference frame's tilt from the water-level frame [rad]
DIST = np.array([-0.05, 0.02, 1e-4, -2e-4, 0.003])


def tilted_surface_rig(n_cameras=3):
    """(rig, ref_from_level): data_synth's water-surface rig with distorted lenses, its reference frame the
    level frame (+z down into the water) turned by TILT_RVEC."""
    cams, poses, _, _ = multicam.water_surface_rig(n_cameras)
    Q0 = np.asarray(flatport.rotation_from_rvec(TILT_RVEC))
    cameras = [flatport.RefractiveCamera(c.K, DIST, c.port) for c in cams.values()]
    rig = Rig(
        cameras,
        [poses[k][0] @ Q0.T for k in cams],
        [poses[k][1] for k in cams],
        multicam.AQUACAL_IMAGE_SIZE,
    )
    return rig, Q0


def scene_points(rig, ref_from_level, n=2000, seed=0):
    """Points 0.3-1.0 m under the surface, seen inside every camera's image, in the rig's reference frame."""
    rng = np.random.default_rng(seed)
    level = np.c_[rng.uniform(-0.35, 0.5, (n, 2)), rng.uniform(1.35, 2.05, n)]
    return _in_all_images(rig, level @ ref_from_level.T)


def run_io_aquacal(aquacal_python=None, log=print):
    """One row per camera: the largest |AquaCal - flatport| pixel difference over the scene points."""
    from benchmarks.aquacal import DEFAULT_PYTHON, aquacal_available, run_aquacal

    python = aquacal_python or str(DEFAULT_PYTHON)
    if not aquacal_available(python):
        return [{"peer": "AquaCal", "note": f"AquaCal's environment ({python}) not available: not run"}]
    rig, Q0 = tilted_surface_rig()
    pts = scene_points(rig, Q0)
    notes = []
    with tempfile.TemporaryDirectory(prefix="flatport-io-") as tmp:
        path = Path(tmp) / "calibration.json"
        io.write_aquacal(rig, path, board=BOARD, notes=notes)
        in_aquacal = pts @ io.aquacal.aquacal_world_from_reference(rig).T
        out = run_aquacal(
            "load_project", {"calibration_json": str(path), "points": in_aquacal}, python=python
        )
    log(f"io_aquacal: {len(pts)} points; {notes[0] if notes else 'no rotation'}")
    rows = []
    for c, name in enumerate(np.atleast_1d(out["names"])):
        ours = np.asarray(rig.cameras[c].project(rig.points_in_camera(pts, c)))
        theirs = np.asarray(out["pixels"][c])
        rows.append(
            {
                "peer": f"AquaCal {out['aquacal_version']}",
                "camera": str(name),
                "points": len(pts),
                "max_diff_px": float(np.nanmax(np.abs(theirs - ours))),
                "nan_in_peer": int(np.isnan(theirs).any(axis=1).sum()),
            }
        )
    return rows


OPTV_RUNNER = Path(__file__).resolve().with_name("optv_runner.py")
DEFAULT_OPTV_PYTHON = OPTV_RUNNER.parents[1] / ".venv-optv" / "bin" / "python"


def tank_rig(ratio=1.333, glass=(0.01, 1.49)):
    """Three cameras 0.5-0.55 m before an aquarium wall (the plane z = -0.25 m of the reference frame, tilted
    1.3 deg, then `glass` (thickness [m], ratio), then water of `ratio`), the origin in the water as OpenPTV
    places it; lenses distorted about the sensor centre (OpenPTV's Brown model about its sensor centre holds
    them exactly)."""
    W, H = 1280, 1024
    m = np.array([0.02, -0.01, 1.0]) / np.linalg.norm([0.02, -0.01, 1.0])
    cams, Rs, ts = [], [], []
    for c, (C, rvec) in enumerate(
        (
            ([-0.2, 0.02, -0.8], [0.02, -0.25, 0.01]),
            ([0.0, -0.03, -0.75], [-0.03, 0.0, 0.02]),
            ([0.21, 0.0, -0.78], [0.01, 0.26, -0.01]),
        )
    ):
        R = np.asarray(flatport.rotation_from_rvec(np.array(rvec)))
        K = np.array([[1400.0 + 10 * c, 0.0, W / 2], [0.0, 1400.0 + 10 * c, H / 2], [0.0, 0.0, 1.0]])
        port = flatport.FlatPort(R @ m, -0.25 - m @ np.array(C), ratio, layers=(glass,))
        cams.append(flatport.RefractiveCamera(K, [-0.12, 0.07, 3e-4, -2e-4, 0.01], port))
        Rs.append(R)
        ts.append(-R @ np.array(C))
    return Rig(cams, Rs, ts, (W, H))


def _in_all_images(rig, pts):
    W, H = rig.image_size
    keep = np.ones(len(pts), bool)
    for c, cam in enumerate(rig.cameras):
        uv = np.asarray(cam.project(rig.points_in_camera(pts, c)))
        keep &= np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1)
        keep &= (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    return pts[keep]


def _run_peer(python, runner, inputs):
    """Run `runner` (a script: in.npz out.npz) under `python`, a peer's own environment; its outputs."""
    import subprocess

    with tempfile.TemporaryDirectory(prefix="flatport-peer-") as tmp:
        fin, fout = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(fin, **inputs)
        r = subprocess.run([python, str(runner), str(fin), str(fout)], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"{runner.name} failed (exit {r.returncode}):\n{r.stderr}")
        with np.load(fout) as f:
            return {k: f[k] for k in f.files}


def run_io_openptv(optv_python=None, log=print):
    """Per medium (water behind glass; air) and camera: |optv - flatport| on the OpenPTV folder flatport.io
    wrote, and |flatport - flatport| after optv read and rewrote the calibration files (its writer's layout)."""
    python = optv_python or str(DEFAULT_OPTV_PYTHON)
    if not Path(python).exists():
        return [{"peer": "OpenPTV (optv)", "note": f"optv's environment ({python}) not available: not run"}]
    rows = []
    rng = np.random.default_rng(0)
    for medium, rig in (
        ("water behind 10 mm glass", tank_rig()),
        ("air (ratio 1)", tank_rig(1.0, (0.01, 1.0))),
    ):
        pts = _in_all_images(rig, rng.uniform(-1.0, 1.0, (2000, 3)) * [0.12, 0.1, 0.15])
        with tempfile.TemporaryDirectory(prefix="flatport-io-") as tmp:
            folder, again = Path(tmp) / "ptv", Path(tmp) / "again"
            io.write_openptv(rig, folder)
            out = _run_peer(
                python,
                OPTV_RUNNER,
                dict(
                    folder=str(folder), num_cams=rig.n_cameras, points_mm=pts * 1000.0, rewrite_to=str(again)
                ),
            )
            theirs, ver = out["pixels"], str(out["optv_version"])
            reread = io.read_openptv(again)
        for c in range(rig.n_cameras):
            ours = np.asarray(rig.cameras[c].project(rig.points_in_camera(pts, c)))
            rows.append(
                {
                    "peer": f"OpenPTV (optv {ver})",
                    "medium": medium,
                    "camera": c + 1,
                    "points": len(pts),
                    "max_diff_px": float(np.abs(theirs[c] - ours).max()),
                    "reread_after_optv_write_px": float(
                        np.abs(
                            np.asarray(reread.cameras[c].project(reread.points_in_camera(pts, c))) - ours
                        ).max()
                    ),
                }
            )
        log(f"io_openptv: {medium}: {len(pts)} points")
    return rows


PYCOLMAP_RUNNER = OPTV_RUNNER.with_name("pycolmap_runner.py")
DEFAULT_PYCOLMAP_PYTHON = OPTV_RUNNER.parents[1] / ".venv-pycolmap" / "bin" / "python"


def run_io_colmap(pycolmap_python=None, log=print):
    """Per camera: |COLMAP - flatport| for world points, COLMAP (pycolmap, its Python bindings) reading the text
    model flatport.io wrote. COLMAP itself has no FLATPORT model (colmap_underwater does): the rig's ports are
    of ratio 1 (no refraction), so the model without its FLATPORT part is the same camera; what this checks is
    the lens models (FULL_OPENCV, OPENCV, PINHOLE), the pixel convention and the poses of images.txt."""
    import re

    python = pycolmap_python or str(DEFAULT_PYCOLMAP_PYTHON)
    if not Path(python).exists():
        return [
            {"peer": "COLMAP (pycolmap)", "note": f"pycolmap's environment ({python}) not available: not run"}
        ]
    air = tank_rig(1.0, (0.01, 1.0))
    dists = ([-0.12, 0.07, 3e-4, -2e-4, 0.01, 0.001, -0.002, 5e-4], [-0.12, 0.07, 3e-4, -2e-4], [])
    cams = [flatport.RefractiveCamera(c.K, d, c.port) for c, d in zip(air.cameras, dists, strict=True)]
    rig = Rig(cams, air.rotations, air.translations, air.image_size)
    pts = _in_all_images(rig, np.random.default_rng(0).uniform(-1.0, 1.0, (2000, 3)) * [0.12, 0.1, 0.15])
    with tempfile.TemporaryDirectory(prefix="flatport-io-") as tmp:
        io.write_colmap(rig, Path(tmp))
        cams_txt = Path(tmp) / "cameras.txt"
        cams_txt.write_text(re.sub(r" FLATPORT[^\n]*", "", cams_txt.read_text()))
        out = _run_peer(python, PYCOLMAP_RUNNER, dict(folder=tmp, points=pts))
    rows = []
    for c in range(rig.n_cameras):
        ours = np.asarray(rig.cameras[c].project(rig.points_in_camera(pts, c)))
        rows.append(
            {
                "peer": f"COLMAP (pycolmap {out['pycolmap_version']})",
                "camera": c + 1,
                "model": str(out["models"][c]),
                "points": len(pts),
                "max_diff_px": float(np.abs(out["pixels"][c] - 0.5 - ours).max()),  # its pixel centres at 0.5
            }
        )
    log(f"io_colmap: {len(pts)} points")
    return rows
