"""Refractive COLMAP (colmap_underwater): a text model folder (cameras.txt, images.txt, points3D.txt) whose
cameras carry its FLATPORT parameters, to and from a `Rig` (one rig camera per image).

Facts of the format, from the peers' own files:
  * cameras.txt (hendrick404/clomp_underwater, src/colmap/scene/reconstruction.cc, ReadCamerasText): one line
    per camera, space-separated: CAMERA_ID MODEL WIDTH HEIGHT, the model's parameters, then optionally the
    refractive model's name and its parameters; lines starting with '#' are comments. A line without a
    refractive model (COLMAP's own) is a camera in air: read as a port of ratio 1 (stated in `notes`).
  * FLATPORT's 8 parameters (src/colmap/sensor/models_refrac.h, FlatPort::CamFromImg): Nx Ny Nz (the
    interface normal in the camera frame), int_dist (camera centre to the first interface, along the normal),
    int_thick (glass thickness), na, ng, nw (indices of air, glass, water); the ray refracts na -> ng at
    {N . X = int_dist} and ng -> nw at {N . X = int_dist + int_thick}. DOMEPORT is a dome (not read here).
  * images.txt (reconstruction.cc, ReadImagesText): IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then a
    line of 2D points; (QW, QX, QY, QZ, T) is cam_from_world, x_cam = R(q) x_world + t.
  * camera models (colmap/colmap doc/cameras.rst, src/colmap/sensor/models.h): SIMPLE_PINHOLE f cx cy;
    PINHOLE fx fy cx cy; SIMPLE_RADIAL f cx cy k; RADIAL f cx cy k1 k2; OPENCV fx fy cx cy k1 k2 p1 p2;
    FULL_OPENCV fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV's distortion); none has a skew.
  * pixels: COLMAP puts the centre of the upper-left pixel at (0.5, 0.5) (reconstruction.cc,
    ExtractColorsForImage), OpenCV and flatport at (0, 0): cx_flatport = cx_colmap - 0.5 (and cy).

Units are the model's (metres here: flatport's). Mapping: the port is the plane {N/|N| . X = int_dist/|N|}
with one slab (int_thick, ng/na) (none when int_thick = 0), ratio nw/na. flatport's ratios are relative to the
camera side, so the writer writes na = 1; a port without slabs is written with int_thick = 0 and ng = na
(exact: a zero-thickness layer of the camera side's index refracts nothing). A port of two or more slabs, or a
K with skew, cannot be written: the writer refuses and names what would be lost.
"""

from pathlib import Path

import numpy as np

import flatport
from flatport._typing import PathLike
from flatport.calib import Rig

from ._common import (
    air_port,
    bad,
    layers_of,
    num,
    quaternion_wxyz_from_rotation,
    read_text,
    rotation_from_quaternion_wxyz,
)

PIXEL_SHIFT = 0.5  # COLMAP's pixel coordinates minus OpenCV's
MODELS = {  # name -> parameter names (models.h)
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}
FLATPORT_PARAMS = ("Nx", "Ny", "Nz", "int_dist", "int_thick", "na", "ng", "nw")


def lens_from_params(model, params, where):
    """(K, dist) of a COLMAP camera model's parameters (COLMAP pixels -> OpenCV's)."""
    if model not in MODELS:
        raise bad(where[0], where[1], f"a camera model of {', '.join(MODELS)}", model)
    names = MODELS[model]
    if len(params) != len(names):
        raise bad(
            where[0],
            where[1],
            f"{len(names)} parameters of {model} ({' '.join(names)})",
            f"{len(params)} values",
        )
    p = dict(zip(names, params, strict=True))
    fx = p.get("fx", p.get("f"))
    fy = p.get("fy", p.get("f"))
    K = [[fx, 0.0, p["cx"] - PIXEL_SHIFT], [0.0, fy, p["cy"] - PIXEL_SHIFT], [0.0, 0.0, 1.0]]
    if model in ("SIMPLE_PINHOLE", "PINHOLE"):
        dist = []
    elif model == "SIMPLE_RADIAL":
        dist = [p["k"], 0.0, 0.0, 0.0]
    elif model == "RADIAL":
        dist = [p["k1"], p["k2"], 0.0, 0.0]
    elif model == "OPENCV":
        dist = [p["k1"], p["k2"], p["p1"], p["p2"]]
    else:
        dist = [p[k] for k in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")]
    return K, dist


def params_from_lens(camera, c):
    """(model, params) of a flatport camera's lens; ValueError for a skew (no COLMAP model has one)."""
    K = np.asarray(camera.K, np.float64)
    if K[0, 1] != 0.0:
        raise ValueError(
            f"camera {c}'s K has a skew ({K[0, 1]:g} px); COLMAP's camera models have none: it would be lost"
        )
    base = [K[0, 0], K[1, 1], K[0, 2] + PIXEL_SHIFT, K[1, 2] + PIXEL_SHIFT]
    d = np.asarray(camera.dist, np.float64)  # flatport keeps 8 (k1 k2 p1 p2 k3 k4 k5 k6), zero-padded
    if not d.any():
        return "PINHOLE", base
    if not d[4:].any():
        return "OPENCV", base + list(d[:4])
    return "FULL_OPENCV", base + list(d[:8])


def port_from_params(refrac, where):
    """A FlatPort of FLATPORT's 8 parameters (see the module docstring)."""
    if len(refrac) != 8:
        raise bad(
            where[0],
            where[1],
            f"8 FLATPORT parameters ({' '.join(FLATPORT_PARAMS)})",
            f"{len(refrac)} values",
        )
    N = np.asarray(refrac[:3], np.float64)
    norm = float(np.linalg.norm(N))
    dist, thick, na, ng, nw = refrac[3:]
    if not norm > 0:
        raise bad(where[0], where[1], "a non-zero interface normal Nx Ny Nz", refrac[:3])
    for name, v in (("na", na), ("ng", ng), ("nw", nw)):
        if not v > 0:
            raise bad(where[0], where[1], f"an index {name} > 0", v)
    if thick < 0:
        raise bad(where[0], where[1], "int_thick >= 0", thick)
    layers = ((thick, ng / na),) if thick > 0 else ()
    try:
        return flatport.FlatPort(N / norm, dist / norm, nw / na, layers=layers)
    except ValueError as err:
        raise bad(where[0], where[1], "a valid flat port", f"{err}") from None


def params_from_port(port, c):
    """FLATPORT's 8 parameters of a flatport port (na = 1); ValueError naming what a second slab would lose."""
    layers = layers_of(port)
    if len(layers) > 1:
        raise ValueError(
            f"camera {c}'s port has {len(layers)} slabs; FLATPORT models one glass layer: slabs 2..{len(layers)} "
            f"({layers[1:]}) would be lost"
        )
    thick, ng = layers[0] if layers else (0.0, 1.0)
    return [*np.asarray(port.normal, np.float64), float(port.distance), thick, 1.0, ng, float(port.ratio)]


def _camera_line(path, k, line, notes):
    parts = line.split()
    where = (path, f"line {k}")
    if len(parts) < 4:
        raise bad(path, f"line {k}", "CAMERA_ID MODEL WIDTH HEIGHT PARAMS[] [FLATPORT PARAMS[8]]", line)
    try:
        cam_id, width, height = int(parts[0]), int(parts[2]), int(parts[3])
    except ValueError:
        raise bad(path, f"line {k}", "integers CAMERA_ID, WIDTH and HEIGHT", " ".join(parts[:4])) from None
    if not (width > 0 and height > 0):
        raise bad(path, f"line {k}", "WIDTH and HEIGHT > 0 [px]", f"{width} {height}")
    model = parts[1]
    if model not in MODELS:
        raise bad(path, f"line {k}", f"a camera model of {', '.join(MODELS)}", model)
    n = len(MODELS[model])
    try:
        params = [float(v) for v in parts[4 : 4 + n]]
        rest = parts[4 + n :]
        refrac = [float(v) for v in rest[1:]]
    except ValueError as err:
        raise bad(path, f"line {k}", "numbers for the parameters", str(err)) from None
    K, dist = lens_from_params(model, params, where)
    if not rest:  # COLMAP's own camera line: a camera in air, as a port that refracts nothing
        port = air_port()
        if notes is not None:
            notes.append(
                f"{path}, line {k}: camera {cam_id} has no FLATPORT: a camera in air (a port of ratio 1)"
            )
    elif rest[0] != "FLATPORT":
        raise bad(
            path, f"line {k}", "the refractive model FLATPORT (flatport models flat ports only)", rest[0]
        )
    else:
        port = port_from_params(refrac, where)
    try:
        camera = flatport.RefractiveCamera(K, dist, port)
    except ValueError as err:
        raise bad(path, f"line {k}", "a valid camera", str(err)) from None
    return cam_id, camera, (width, height)


def _data_lines(path):
    return [
        (k + 1, ln.strip()) for k, ln in enumerate(read_text(path, "a COLMAP text model file").splitlines())
    ]


def read_colmap(folder: PathLike, *, notes: list[str] | None = None) -> Rig:
    """The `Rig` of a refractive COLMAP text model folder: one rig camera per image of images.txt (its
    camera's lens and port, its cam_from_world pose), in the file's order. Without images.txt, cameras.txt
    must hold one camera (then at the reference frame's origin)."""
    folder = Path(folder)
    cams_path = folder / "cameras.txt"
    if not cams_path.is_file():
        raise ValueError(f"{folder}: no cameras.txt (a COLMAP text model folder: cameras.txt, images.txt)")
    cameras = {}
    for k, line in _data_lines(cams_path):
        if line and not line.startswith("#"):
            cam_id, camera, size = _camera_line(cams_path, k, line, notes)
            if cam_id in cameras:
                raise bad(cams_path, f"line {k}", "unique CAMERA_IDs", cam_id)
            cameras[cam_id] = (camera, size)
    if not cameras:
        raise bad(cams_path, "line 1", "at least one camera line", "none")
    images_path = folder / "images.txt"
    entries = []
    if images_path.is_file():
        lines = [(k, ln) for k, ln in _data_lines(images_path) if not ln.startswith("#")]
        i = 0
        while i < len(lines):
            k, ln = lines[i]
            if not ln:
                i += 1
                continue
            parts = ln.split()
            if len(parts) < 10:
                raise bad(images_path, f"line {k}", "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", ln)
            try:
                q = [float(v) for v in parts[1:5]]
                t = np.array([float(v) for v in parts[5:8]])
                cam_id = int(parts[8])
            except ValueError:
                raise bad(
                    images_path, f"line {k}", "numbers QW QX QY QZ TX TY TZ and an integer CAMERA_ID", ln
                ) from None
            if cam_id not in cameras:
                raise bad(images_path, f"line {k}", f"a CAMERA_ID of cameras.txt ({sorted(cameras)})", cam_id)
            if not np.linalg.norm(q) > 0 or not np.all(np.isfinite(q + list(t))):
                raise bad(
                    images_path, f"line {k}", "a finite non-zero quaternion and translation", parts[1:8]
                )
            entries.append((cameras[cam_id], rotation_from_quaternion_wxyz(q), t))
            i += 2  # the POINTS2D line follows
    elif len(cameras) == 1:
        entries.append((next(iter(cameras.values())), np.eye(3), np.zeros(3)))
    else:
        raise ValueError(
            f"{folder}: no images.txt, and cameras.txt holds {len(cameras)} cameras: their poses are unknown"
        )
    if not entries:
        raise bad(images_path, "line 1", "at least one image line", "none")
    sizes = {size for (_, size), _, _ in entries}
    if len(sizes) > 1 and notes is not None:
        notes.append(f"{folder}: the cameras' image sizes differ ({sorted(sizes)}); the rig keeps none")
    return Rig(
        [cam for (cam, _), _, _ in entries],
        [R for _, R, _ in entries],
        [t for _, _, t in entries],
        sizes.pop() if len(sizes) == 1 else None,
    )


def colmap_files(rig, folder, *, names=None, notes=None):
    """{path: text} of the refractive COLMAP text model of `rig`: cameras.txt (camera c + 1 for rig camera c),
    images.txt (one image per camera, named `names[c]` or camN, with its pose) and an empty points3D.txt."""
    if rig.image_size is None:
        raise ValueError("the rig has no image_size; COLMAP's cameras.txt needs WIDTH and HEIGHT")
    names = [f"cam{c + 1}" for c in range(rig.n_cameras)] if names is None else list(names)
    W, H = rig.image_size
    cam_lines, img_lines = [], []
    for c, cam in enumerate(rig.cameras):
        model, params = params_from_lens(cam, c)
        refrac = params_from_port(cam.port, c)
        cam_lines.append(
            f"{c + 1} {model} {W} {H} {' '.join(num(v) for v in params)} FLATPORT {' '.join(num(v) for v in refrac)}"
        )
        q = quaternion_wxyz_from_rotation(rig.rotations[c])
        t = rig.translations[c]
        img_lines.append(
            f"{c + 1} {' '.join(num(v) for v in q)} {' '.join(num(v) for v in t)} {c + 1} {names[c]}\n"
        )
    folder = Path(folder)
    head = "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[], OPTIONAL[REFRAC_MODEL REFRAC_PARAMS[]]\n"
    ihead = "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
    return {
        folder / "cameras.txt": head + "\n".join(cam_lines) + "\n",
        folder / "images.txt": ihead + "".join(line + "\n" for line in img_lines),
        folder / "points3D.txt": "# 3D point list (empty: flatport writes the cameras only)\n",
    }


def write_colmap(rig: Rig, folder: PathLike, **options: object) -> None:
    """Write `colmap_files(rig, folder, **options)` (each file atomically)."""
    from ._common import save_files

    save_files(colmap_files(rig, folder, **options))
