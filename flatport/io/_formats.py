"""The formats by name: which reader and which files writer, and whether a format is a folder or a file.

A writer gives {path: text | write(temporary_path)}; `write_rig` writes them one by one (each atomically), the
CLI queues them in its `Outputs` (all or nothing).
"""

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

from flatport._typing import PathLike
from flatport.calib import Rig, StereoRig

from . import aquacal, calibmar, colmap, opencv_yaml, openptv
from ._common import save_files


@dataclasses.dataclass(frozen=True)
class Format:
    name: str
    folder: bool  # a folder of files (else one file)
    suffixes: tuple  # of a file format's path
    read: object  # read(path, **options) -> Rig
    files: object  # files(rig, path, **options) -> {Path: text | write(tmp)}
    about: str


def _read_flatport(path, notes=None):
    return Rig.load(path)


def _flatport_files(rig, path, notes=None):
    """A two-camera rig is written as flatport's stereo rig (what triangulate, match and dense read), its
    reference frame camera 0's; any other as a rig."""
    if rig.n_cameras == 2 and not isinstance(rig, StereoRig):
        rig = rig.pair(0, 1)
        if notes is not None:
            notes.append("two cameras: written as a stereo rig, camera 0 (left) the reference frame")
    return {Path(path): json.dumps(rig.to_dict(), indent=2, allow_nan=False)}


FORMATS = {
    f.name: f
    for f in (
        Format(
            "flatport", False, (".json",), _read_flatport, _flatport_files, "flatport's rig JSON (Rig.save)"
        ),
        Format(
            "openptv",
            True,
            (),
            openptv.read_openptv,
            openptv.openptv_files,
            "OpenPTV project folder (parameters/ptv.par, cal/*.ori, *.addpar)",
        ),
        Format(
            "colmap",
            True,
            (),
            colmap.read_colmap,
            colmap.colmap_files,
            "refractive COLMAP text model folder (cameras.txt FLATPORT, images.txt)",
        ),
        Format(
            "calibmar",
            False,
            (".yaml", ".yml"),
            calibmar.read_calibmar,
            lambda rig, path, notes=None: {Path(path): calibmar.calibmar_text(rig)},
            "calibmar's housing calibration YAML (one camera)",
        ),
        Format(
            "aquacal",
            False,
            (".json",),
            aquacal.read_aquacal,
            aquacal.aquacal_files,
            "AquaCal's calibration.json (one water surface)",
        ),
        Format(
            "opencv",
            False,
            (".yaml", ".yml", ".xml"),
            opencv_yaml.read_opencv_stereo,
            lambda rig, path, notes=None: {Path(path): opencv_yaml.opencv_stereo_writer(rig)},
            "stereoCalibrate-style FileStorage YAML with the ports",
        ),
    )
}


def _format(name):
    if name not in FORMATS:
        raise ValueError(f"unknown format {name!r}: one of {', '.join(FORMATS)}")
    return FORMATS[name]


def read_rig(path: PathLike, format: str, **options: object) -> Rig:
    """The `Rig` held at `path` (a file or folder) in `format` (a name of FORMATS); options go to its reader
    (notes=list collects what a conversion states, max_error_px for OpenPTV's lenses)."""
    return _format(format).read(path, **options)


def rig_files(
    rig: Rig, format: str, path: PathLike, **options: object
) -> dict[Path, str | Callable[[Path], None]]:
    """{path: text | write(temporary_path)} of `rig` in `format` at `path` (nothing written yet); options go
    to its writer (notes=list, every writer: what it states; pixel_size_mm and max_error_px: OpenPTV's; board
    and names: AquaCal's; names: COLMAP's)."""
    return _format(format).files(rig, path, **options)


def write_rig(rig: Rig, path: PathLike, format: str, **options: object) -> None:
    """Write `rig` in `format` at `path` (each file through a temporary file renamed into place)."""
    save_files(rig_files(rig, format, path, **options))
