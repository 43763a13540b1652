"""Rig calibration benchmark: N cameras above one water surface (AquaCal's own scenario), flatport's
`calibrate_rig` against AquaCal on the same corners, with the Cramér–Rao bound of the water plane.

The scene is `data_synth.multicam.aquacal_minimal_scene` (AquaCal 2.1.0's "minimal" preset regenerated from
its parameters; its noise-free pixels equal AquaCal's own generator's to 6e-13 px). AquaCal runs in its own
venv through benchmarks/aquacal_runner.py, OPENCV_IPP disabled (its notes: 20x faster per-point projection).
"""

import numpy as np

from benchmarks.aquacal import aquacal_available, run_aquacal


def aquacal_inputs(scene, *, estimate_tilt=True, initial_water_z=0.15, pnp_water_z=None):
    """The runner's `calibrate` inputs for a `MulticamScene` (one row per observed corner)."""
    names = scene.names
    cam, view, corner, px = [], [], [], []
    for v, (frame, ids) in enumerate(zip(scene.frames, scene.corner_ids, strict=True)):
        for c, name in enumerate(names):
            if name in frame:
                n = len(ids[name])
                cam.append(np.full(n, c))
                view.append(np.full(n, v))
                corner.append(ids[name])
                px.append(frame[name][1])
    out = dict(
        K=np.stack([np.asarray(scene.cameras[n].K) for n in names]),
        dist=np.stack([np.zeros(5) + np.pad(np.asarray(scene.cameras[n].dist), (0, 5))[:5] for n in names]),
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


def aquacal_row(scene, label, python=None, **kw):
    """AquaCal's calibration of the scene: water-plane errors [mm] and its wall time, or why it did not run."""
    kwargs = {} if python is None else dict(python=python)
    if not aquacal_available(**kwargs):
        return dict(method=f"aquacal ({label})", status="unavailable (.venv-aquacal missing)")
    try:
        out = run_aquacal("calibrate", aquacal_inputs(scene, **kw), env={"OPENCV_IPP": "disabled"}, **kwargs)
    except RuntimeError as err:
        return dict(method=f"aquacal ({label})", status=f"failed: {str(err)[-300:]}")
    truth = scene.water_distances()
    d = np.asarray(out["port_d"]).reshape(-1)
    n = np.asarray(out["port_n"]).reshape(-1, 3)
    tilt = [np.degrees(np.arccos(np.clip(n[i] @ np.asarray(scene.cameras[k].port.normal), -1, 1))) for i, k in
            enumerate(scene.names)]  # fmt: skip
    return dict(
        method=f"aquacal ({label})",
        status="ok",
        plane_d_err_mm=1e3 * (float(out["water_z"]) - scene.interface_distance),
        per_camera_d_err_mm=[1e3 * (d[i] - truth[k]) for i, k in enumerate(scene.names)],
        normal_err_deg=max(tilt),
        rms_px=float(out["rms_px"]),
        seconds=float(out["seconds"]),
        cpu_seconds=float(out["cpu_seconds"]),
    )
