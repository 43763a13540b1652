"""AquaCal's calibration.json: cameras above one water surface, to and from a `Rig` whose ports are that one
surface (the same plane of the reference frame in front of every camera).

Facts of the format, from AquaCal's own source (tlancaster6/AquaCal):
  * src/aquacal/io/serialization.py (save_calibration / load_calibration): a JSON object with "version" ("1.0",
    checked on loading), "cameras" (name -> {"name", "intrinsics": {"K" 3 x 3, "dist_coeffs", "image_size"
    [w, h], optional "is_fisheye"}, "extrinsics": {"R" 3 x 3, "t" 3}, "water_z", optional "is_auxiliary"}),
    "interface" ({"normal", "n_air", "n_water"}), "board" ({"squares_x", "squares_y", "square_size",
    "marker_size", "dictionary"}), "diagnostics" and "metadata"; its loader reads all of them.
  * src/aquacal/core/interface_model.py: the normal is the unit vector from the water towards the air
    ([0, 0, -1] in its world frame, +z down into the water); water_z is the world z of the water surface for
    each camera; the interface point of a camera is (C_x, C_y, water_z), C its centre; the camera-to-water gap
    is water_z - C_z.
  * docs/guide/coordinates.md (and core/camera.py): extrinsics are world-to-camera, x_cam = R x_world + t, in
    OpenCV's camera frame; K and dist_coeffs are OpenCV's (pixel centre of the top-left pixel at 0, 0).

AquaCal's projector takes only the normal [0, 0, -1] (core/refractive_geometry.py, refractive_project_batch,
refuses any other; a tilt is its cameras' rotation, never the surface's), and its loader also reads the legacy
key "interface_distance" for water_z (serialization.py).

Mapping: reading, the rig's reference frame is AquaCal's world frame; camera c's port is the plane through
(C_x, C_y, water_z_c) with the normal -normal (into the water), ratio n_water / n_air, no slab. Writing, the
cameras must share one normal m (in the reference frame) and index, and have no slab (AquaCal has none: the
writer refuses and names what would be lost); AquaCal's world is the reference frame turned by the smallest
rotation Q with Q m = +e_z (`aquacal_world_from_reference`; Q = I, no rounding, when m is already +e_z):
R' = R Q^T, t' = t, water_z_c = D_c of the camera's plane {m . X = D_c}. The cameras' frames, hence every
pixel, are unchanged; the rotation is stated in `notes`. AquaCal's loader needs the ChArUco board, which a rig
does not hold: pass it.
"""

import datetime
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import flatport
from flatport._typing import Float, PathLike
from flatport.calib import Rig
from flatport.calib._rig import _read_json

from ._common import layers_of, port_in_reference, rotation_onto_z

VERSION = "1.0"
BOARD_KEYS = ("squares_x", "squares_y", "square_size", "marker_size", "dictionary")


def _get(d, key, path, where, expected):
    if not isinstance(d, dict) or key not in d:
        raise ValueError(f"{path}, {where}: missing key {key!r} (expected {expected})")
    return d[key]


def _array(value, shape, path, where):
    """value as finite float64 numbers of `shape` (None: any shape); ValueError naming the key otherwise."""
    what = {None: "numbers", (): "a number"}.get(shape, f"numbers of shape {shape}")
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}, {where}: expected {what}, got {value!r}") from None
    if (shape is not None and a.shape != shape) or not np.all(np.isfinite(a)):
        raise ValueError(f"{path}, {where}: expected finite {what}, got {value!r}")
    return a


def read_aquacal(path: PathLike, *, notes: list[str] | None = None) -> Rig:
    """The `Rig` of an AquaCal calibration.json (cameras in the file's order; names in `notes`)."""
    path = Path(path)
    doc = _read_json(path)
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a JSON object (AquaCal's calibration.json)")
    version = _get(doc, "version", path, "top level", f'"{VERSION}"')
    if version != VERSION:
        raise ValueError(f"{path}, key 'version': expected {VERSION!r} (AquaCal's format), got {version!r}")
    iface = _get(doc, "interface", path, "top level", "{normal, n_air, n_water}")
    normal = _array(
        _get(iface, "normal", path, "interface", "a unit 3-vector"), (3,), path, "interface.normal"
    )
    n_air, n_water = (
        float(_array(_get(iface, k, path, "interface", "a refractive index"), (), path, f"interface.{k}"))
        for k in ("n_air", "n_water")
    )
    if not (n_air > 0 and n_water > 0) or not np.linalg.norm(normal) > 0:
        raise ValueError(f"{path}, interface: expected indices > 0 and a non-zero normal")
    into_water = -normal / np.linalg.norm(normal)
    cams = _get(doc, "cameras", path, "top level", "an object name -> camera")
    if not isinstance(cams, dict) or not cams:
        raise ValueError(f"{path}, key 'cameras': expected a non-empty object name -> camera")
    cameras, Rs, ts, sizes = [], [], [], set()
    for name, cam in cams.items():
        where = f"cameras.{name}"
        intr = _get(cam, "intrinsics", path, where, "{K, dist_coeffs, image_size}")
        if intr.get("is_fisheye", False) if isinstance(intr, dict) else False:
            raise ValueError(
                f"{path}, {where}.intrinsics.is_fisheye: a fisheye lens; flatport models OpenCV's pinhole lens"
            )
        K = _array(
            _get(intr, "K", path, where + ".intrinsics", "a 3 x 3 matrix"),
            (3, 3),
            path,
            where + ".intrinsics.K",
        )
        dist = _array(
            _get(intr, "dist_coeffs", path, where + ".intrinsics", "OpenCV's coefficients"),
            None,
            path,
            where + ".intrinsics.dist_coeffs",
        ).ravel()
        size = _array(
            _get(intr, "image_size", path, where + ".intrinsics", "[width, height]"),
            (2,),
            path,
            where + ".intrinsics.image_size",
        )
        if not np.all((size > 0) & (size == np.round(size))):
            raise ValueError(
                f"{path}, {where}.intrinsics.image_size: expected [width, height] > 0 [px], got {size}"
            )
        ext = _get(cam, "extrinsics", path, where, "{R, t}")
        R = _array(
            _get(ext, "R", path, where + ".extrinsics", "a 3 x 3 rotation"),
            (3, 3),
            path,
            where + ".extrinsics.R",
        )
        t = _array(
            _get(ext, "t", path, where + ".extrinsics", "a 3-vector [m]"), (3,), path, where + ".extrinsics.t"
        ).ravel()
        legacy = isinstance(cam, dict) and "water_z" not in cam and "interface_distance" in cam
        key = "interface_distance" if legacy else "water_z"  # AquaCal's loader reads either
        water_z = float(
            _array(_get(cam, key, path, where, "the water surface's world z [m]"), (), path, f"{where}.{key}")
        )
        C = -R.T @ t
        d = float(into_water @ (np.array([C[0], C[1], water_z]) - C))
        if not d > 0:
            raise ValueError(
                f"{path}, {where}.water_z: expected the water surface beyond the camera (gap {d:.6g} m)"
            )
        try:
            port = flatport.FlatPort(R @ into_water, d, n_water / n_air)
            cameras.append(flatport.RefractiveCamera(K, dist, port))
        except ValueError as err:
            raise ValueError(f"{path}, {where}: {err}") from None
        Rs.append(R)
        ts.append(t)
        sizes.add((int(size[0]), int(size[1])))
    if notes is not None:
        notes.append(f"{path}: cameras {', '.join(cams)} (rig cameras 0..{len(cams) - 1})")
    try:
        return Rig(cameras, Rs, ts, sizes.pop() if len(sizes) == 1 else None)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def aquacal_world_from_reference(rig: Rig) -> Float[np.ndarray, "3 3"]:
    """Q (3, 3): AquaCal's world frame (+z into the water) from the rig's reference frame, the smallest
    rotation taking camera 0's port normal onto +z (the identity when it is +z already)."""
    return rotation_onto_z(port_in_reference(rig, 0)[0])


def aquacal_document(rig, *, board, names=None, notes=None):
    """AquaCal's calibration.json of `rig` (a dict). board: {squares_x, squares_y, square_size [m],
    marker_size [m], dictionary} of the ChArUco board (AquaCal's loader reads it; a rig does not hold it).
    Its world frame is `aquacal_world_from_reference(rig)` times the reference frame (see the module
    docstring); `notes` gets the angle of that rotation when it is not the identity."""
    if not isinstance(board, dict) or any(k not in board for k in BOARD_KEYS):
        raise ValueError(
            f"AquaCal's calibration.json needs the ChArUco board ({', '.join(BOARD_KEYS)}), which a rig does not "
            "hold: pass board=dict(squares_x=12, squares_y=9, square_size=0.06, marker_size=0.045, "
            "dictionary='DICT_5X5_100') (the CLI: --aquacal-board 12x9,0.06,0.045,DICT_5X5_100)"
        )
    if rig.image_size is None:
        raise ValueError("the rig has no image_size; AquaCal's intrinsics need image_size")
    names = [f"cam{c}" for c in range(rig.n_cameras)] if names is None else list(names)
    if len(names) != rig.n_cameras or len(set(names)) != len(names):
        raise ValueError(f"names must be {rig.n_cameras} distinct camera names, got {names!r}")
    m0, _ = port_in_reference(rig, 0)
    ratio0 = float(rig.cameras[0].port.ratio)
    Q = aquacal_world_from_reference(rig)
    cams = {}
    for c, cam in enumerate(rig.cameras):
        if layers_of(cam.port):
            raise ValueError(
                f"camera {c}'s port has slabs {layers_of(cam.port)}; AquaCal models one air-water surface: "
                "they would be lost"
            )
        m, D = port_in_reference(rig, c)
        if not np.allclose(m, m0, rtol=0, atol=1e-12) or not np.isclose(
            float(cam.port.ratio), ratio0, rtol=1e-12
        ):
            raise ValueError(
                f"camera {c}'s port (normal {np.round(m, 9).tolist()}, ratio {float(cam.port.ratio):g} in the "
                f"reference frame) differs from camera 0's ({np.round(m0, 9).tolist()}, {ratio0:g}); AquaCal has "
                "one water normal and index"
            )
        cams[names[c]] = dict(
            name=names[c],
            intrinsics=dict(
                K=np.asarray(cam.K).tolist(),
                dist_coeffs=np.asarray(cam.dist).tolist(),
                image_size=list(rig.image_size),
            ),
            extrinsics=dict(R=(rig.rotations[c] @ Q.T).tolist(), t=rig.translations[c].tolist()),
            water_z=float(D),
        )
    if notes is not None and not np.array_equal(Q, np.eye(3)):
        angle = np.degrees(np.arccos(np.clip(m0[2], -1.0, 1.0)))
        notes.append(
            f"AquaCal's world is the rig's reference frame turned by {angle:.6g} deg, so that its +z is the water "
            "normal (AquaCal's projector takes only the normal [0, 0, -1]); the cameras and pixels are unchanged"
        )
    return dict(
        version=VERSION,
        cameras=cams,
        interface=dict(normal=[0.0, 0.0, -1.0], n_air=1.0, n_water=ratio0),
        board={k: board[k] for k in BOARD_KEYS},
        diagnostics=dict(
            reprojection_error_rms=None,
            reprojection_error_per_camera={},
            validation_3d_error_mean=None,
            validation_3d_error_std=None,
        ),
        metadata=dict(
            calibration_date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            software_version="flatport (converted; not an AquaCal calibration)",
            config_hash="",
            num_frames_used=0,
            num_frames_holdout=0,
        ),
    )


def aquacal_files(rig, path, *, board=None, names=None, notes=None):
    """{path: text} of `aquacal_document(rig, board=board, names=names, notes=notes)` as JSON."""
    doc = aquacal_document(rig, board=board, names=names, notes=notes)
    return {Path(path): json.dumps(doc, indent=2, allow_nan=False)}


def write_aquacal(
    rig: Rig,
    path: PathLike,
    *,
    board: dict,
    names: Sequence[str] | None = None,
    notes: list[str] | None = None,
) -> None:
    """Write `aquacal_files(rig, path, ...)` (atomically)."""
    from ._common import save_files

    save_files(aquacal_files(rig, path, board=board, names=names, notes=notes))
