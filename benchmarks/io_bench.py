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
    pts = level @ ref_from_level.T
    W, H = rig.image_size
    keep = np.ones(n, bool)
    for c, cam in enumerate(rig.cameras):
        uv = np.asarray(cam.project(rig.points_in_camera(pts, c)))
        keep &= np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1)
        keep &= (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    return pts[keep]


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
