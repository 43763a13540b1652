"""A cv2.stereoCalibrate-style FileStorage YAML (K1, D1, K2, D2, R, T) with the two ports beside it, to and
from a two-camera rig (`StereoRig`).

Facts: cv2.stereoCalibrate returns (rms, K1, D1, K2, D2, R, T, E, F) with x_2 = R x_1 + T (OpenCV's calib3d
documentation, stereoCalibrate); OpenCV's stereo_calib sample and calibration tools store such matrices with
cv2.FileStorage under these names (the sample writes M1/D1/M2/D2 for the intrinsics), image_width/image_height
for the size. The ports are flatport's, in each camera's frame: port1_normal (3 x 1), port1_distance [m],
port1_ratio, port1_layers (n x 2 rows thickness [m], ratio; absent without slabs), and port2_* (the keys the
demo writes). A file without port keys is a pinhole rig: read as ports of ratio 1, which refract nothing
(`_common.air_port`: 1 mm ahead, bounding no scene point). Only flatport/opencv_adapter.py calls OpenCV.
"""

from pathlib import Path

import numpy as np

import flatport
from flatport import opencv_adapter
from flatport._typing import PathLike
from flatport.calib import Rig, StereoRig

from ._common import air_port, layers_of

_K_NAMES = ("K{}", "M{}", "cameraMatrix{}")
_D_NAMES = ("D{}", "dist{}", "distCoeffs{}")


def _pick(doc, names, i, path, expected):
    for n in names:
        key = n.format(i)
        if key in doc:
            return key, doc[key]
    raise ValueError(
        f"{path}: missing key {names[0].format(i)} (or {', '.join(n.format(i) for n in names[1:])}): expected {expected}"
    )


def _port(doc, i, path, notes):
    keys = [f"port{i}_{k}" for k in ("normal", "distance", "ratio")]
    present = [k for k in keys if k in doc]
    if not present:
        if notes is not None:
            notes.append(f"{path}: no port{i}_* keys: camera {i} is a pinhole camera (a port of ratio 1)")
        return air_port()
    if len(present) < 3:
        missing = sorted(set(keys) - set(present))
        raise ValueError(f"{path}: missing key(s) {', '.join(missing)} (a port needs {', '.join(keys)})")
    layers = doc.get(f"port{i}_layers")
    layers = [] if layers is None else np.asarray(layers, np.float64).reshape(-1, 2).tolist()
    try:
        return flatport.FlatPort(
            np.asarray(doc[keys[0]], np.float64).ravel(), doc[keys[1]], doc[keys[2]], layers=layers
        )
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}, port{i}_*: {err}") from None


def read_opencv_stereo(path: PathLike, *, notes: list[str] | None = None) -> StereoRig:
    """The `StereoRig` of a stereoCalibrate-style YAML/XML (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(
            f"{path}: no such file (expected an OpenCV FileStorage YAML with K1, D1, K2, D2, R, T)"
        )
    doc = opencv_adapter.read_yaml(path)
    cams = []
    for i in (1, 2):
        kK, K = _pick(doc, _K_NAMES, i, path, "a 3 x 3 camera matrix")
        kD, D = _pick(doc, _D_NAMES, i, path, "OpenCV's distortion coefficients")
        try:
            cams.append(
                flatport.RefractiveCamera(
                    np.asarray(K, np.float64), np.asarray(D, np.float64).ravel(), _port(doc, i, path, notes)
                )
            )
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}, {kK}/{kD}: {err}") from None
    for key, what in (
        ("R", "the 3 x 3 rotation right_from_left"),
        ("T", "the translation right_from_left [m]"),
    ):
        if key not in doc:
            raise ValueError(f"{path}: missing key {key} ({what}: x_2 = R x_1 + T)")
    size = None
    if "image_width" in doc and "image_height" in doc:
        size = (doc["image_width"], doc["image_height"])
        if not all(isinstance(v, int) and v > 0 for v in size):
            raise ValueError(f"{path}, image_width/image_height: expected integers > 0 [px], got {size}")
    try:
        return StereoRig(
            cams[0], cams[1], np.asarray(doc["R"], np.float64), np.asarray(doc["T"], np.float64).ravel(), size
        )
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}, R/T: {err}") from None


def opencv_stereo_document(rig):
    """The {name: value} of the YAML of a two-camera rig (a `StereoRig`, or a `Rig` of two cameras)."""
    if rig.n_cameras != 2:
        raise ValueError(
            f"a stereoCalibrate YAML holds two cameras; the rig has {rig.n_cameras}: write rig.pair(i, j)"
        )
    pair = rig if isinstance(rig, StereoRig) else rig.pair(0, 1)
    doc = {}
    for i, cam in ((1, pair.left), (2, pair.right)):
        doc[f"K{i}"] = np.asarray(cam.K, np.float64)
        doc[f"D{i}"] = (
            np.asarray(cam.dist, np.float64).reshape(1, -1) if np.asarray(cam.dist).size else np.zeros((1, 5))
        )
    doc["R"] = np.asarray(pair.R, np.float64)
    doc["T"] = np.asarray(pair.t, np.float64).reshape(3, 1)
    if pair.image_size is not None:
        doc["image_width"], doc["image_height"] = int(pair.image_size[0]), int(pair.image_size[1])
    for i, cam in ((1, pair.left), (2, pair.right)):
        doc[f"port{i}_normal"] = np.asarray(cam.port.normal, np.float64).reshape(3, 1)
        doc[f"port{i}_distance"] = float(cam.port.distance)
        doc[f"port{i}_ratio"] = float(cam.port.ratio)
        if layers_of(cam.port):
            doc[f"port{i}_layers"] = np.asarray(layers_of(cam.port), np.float64)
    return doc


def opencv_stereo_writer(rig):
    """write(path) of the YAML (cv2.FileStorage chooses YAML or XML by the path's suffix)."""
    doc = opencv_stereo_document(rig)
    return lambda path: opencv_adapter.write_yaml(path, doc)


def write_opencv_stereo(rig: Rig, path: PathLike) -> None:
    """Write the YAML of a two-camera rig to path (through a temporary file renamed into place)."""
    from ._common import save_files

    save_files({Path(path): opencv_stereo_writer(rig)})
