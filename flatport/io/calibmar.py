"""Calibmar's housing calibration YAML (one camera and its housing), to and from a one-camera `Rig`.

Facts of the format, from calibmar's own source (MDSKiel/calibmar, src/calibmar/core/report.cpp,
GenerateCalibrationYaml and ImportedParameters::ImportFromYaml): lines
    model: <COLMAP camera model name>
    parameters: [p1, p2, ...]
    non_svp_model: FLATPORT | DOMEPORT | NONE
    non_svp_parameters: [Nx, Ny, Nz, int_dist, int_thick, na, ng, nw]   ([] for NONE)
    width: <px>
    height: <px>
with comment lines ('#') between them (parameter names, standard deviations, RMS, the target). The camera and
the housing are COLMAP's (calibmar builds on colmap_underwater: its camera is a colmap::Camera), so the
parameter order, the FLATPORT parameters and the pixel convention (upper-left pixel centre at 0.5, 0.5) are
those of `flatport.io.colmap`; calibmar's own flat-port test uses a principal point (640, 512) for a
1280 x 1024 image, the image centre in that convention (tests/calibrators/housing_calibrator_test.cpp).
calibmar writes its numbers with C++'s default 6 significant digits; flatport writes them in full.
"""

from pathlib import Path

import numpy as np

import flatport
from flatport._typing import PathLike
from flatport.calib import Rig

from . import colmap
from ._common import air_port, bad, num, read_text


def _list(text, path, k, key):
    body = text.strip()
    if not (body.startswith("[") and body.endswith("]")):
        raise bad(path, f"line {k} ({key})", "a list [a, b, ...]", text)
    inner = body[1:-1].strip()
    try:
        return [float(v) for v in inner.split(",")] if inner else []
    except ValueError:
        raise bad(path, f"line {k} ({key})", "numbers separated by commas", text) from None


def read_calibmar(path: PathLike, *, notes: list[str] | None = None) -> Rig:
    """The one-camera `Rig` (camera at the origin) of a calibmar calibration YAML."""
    path = Path(path)
    doc = {}
    for k, line in enumerate(read_text(path, "a calibmar calibration YAML").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise bad(path, f"line {k}", "key: value", line)
        doc[key.strip()] = (k, value.strip())
    for key in ("model", "parameters", "non_svp_model", "non_svp_parameters", "width", "height"):
        if key not in doc:
            raise bad(
                path,
                f"key {key!r}",
                f"the key {key} (calibmar writes model, parameters, non_svp_model, non_svp_parameters, width, height)",
            )
    k, model = doc["model"]
    params = _list(doc["parameters"][1], path, doc["parameters"][0], "parameters")
    K, dist = colmap.lens_from_params(model, params, (path, f"line {k} (model)"))
    k, housing = doc["non_svp_model"]
    kp, text = doc["non_svp_parameters"]
    if housing == "NONE":  # an in-air calibration: a pinhole camera, as a port that refracts nothing
        port = air_port()
        if notes is not None:
            notes.append(f"{path}: non_svp_model NONE: a camera in air (a port of ratio 1)")
    elif housing != "FLATPORT":
        raise bad(path, f"line {k} (non_svp_model)", "FLATPORT or NONE (flatport models flat ports)", housing)
    else:
        port = colmap.port_from_params(
            _list(text, path, kp, "non_svp_parameters"), (path, f"line {kp} (non_svp_parameters)")
        )
    size = []
    for key in ("width", "height"):
        k, v = doc[key]
        try:
            size.append(int(v))
        except ValueError:
            raise bad(path, f"line {k} ({key})", "an integer [px]", v) from None
        if size[-1] <= 0:
            raise bad(path, f"line {k} ({key})", "a positive integer [px]", v)
    try:
        camera = flatport.RefractiveCamera(K, dist, port)
    except ValueError as err:
        raise ValueError(f"{path}: not a valid camera ({err})") from None
    return Rig([camera], [np.eye(3)], [np.zeros(3)], tuple(size))


def calibmar_text(rig):
    """The calibmar YAML of a one-camera rig (its pose is not part of the format)."""
    if rig.n_cameras != 1:
        raise ValueError(
            f"calibmar's calibration file holds one camera; the rig has {rig.n_cameras} (write one with "
            "Rig([rig.cameras[c]], [np.eye(3)], [np.zeros(3)], rig.image_size))"
        )
    if rig.image_size is None:
        raise ValueError("the rig has no image_size; calibmar's file needs width and height")
    cam = rig.cameras[0]
    model, params = colmap.params_from_lens(cam, 0)
    refrac = colmap.params_from_port(cam.port, 0)
    W, H = rig.image_size
    return (
        f"model: {model}\n# {', '.join(colmap.MODELS[model])}\nparameters: [{', '.join(num(v) for v in params)}]\n"
        f"non_svp_model: FLATPORT\n# {', '.join(colmap.FLATPORT_PARAMS)}\n"
        f"non_svp_parameters: [{', '.join(num(v) for v in refrac)}]\nwidth: {W}\nheight: {H}\n"
    )


def write_calibmar(rig: Rig, path: PathLike) -> None:
    """Write `calibmar_text(rig)` to path (atomically)."""
    from ._common import save_files

    save_files({Path(path): calibmar_text(rig)})
