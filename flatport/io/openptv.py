"""OpenPTV: a project folder's `parameters/ptv.par` and per-camera `cal/*.ori` + `.addpar`, to and from a `Rig`;
its calibration-target files as a 3D target.

Facts of the format, each from OpenPTV's own source (OpenPTV/openptv, liboptv):
  * `.ori` (calibration.c, write_ori / read_ori): whitespace-separated numbers in this order: the camera
    position x0 y0 z0; the angles omega phi kappa [rad]; the 3 x 3 rotation matrix dm, row by row; the
    principal point xh yh and the focal length cc [mm]; the glass vector (vec_x, vec_y, vec_z). read_calibration
    recomputes dm from the angles (rotation_matrix: dm = [[cp ck, -cp sk, sp], [co sk + so sp ck, co ck - so sp
    sk, -so cp], [so sk - co sp ck, so ck + co sp sk, co cp]]), so the angles are what OpenPTV uses; the
    matrix in the file is not read back here either.
  * `.addpar` (calibration.c): k1 k2 k3 p1 p2 scx she; a missing file means 0 0 0 0 0 1 0.
  * `ptv.par` (parameters.c, read_control_par): num_cams, then per camera the image and calibration-image
    names, then hp_flag, allCam_flag, tiff_flag, imx, imy [px], pix_x, pix_y [mm], chfield, n1 (air), n2 (glass),
    n3 (water) and d, the glass thickness [mm]; one value each for all cameras.
  * projection (imgcoord.c, flat_image_coord / img_coord; trafo.c): with Xc = dm^T (X - X0), the flat image
    point is x = -cc Xc_x / Xc_z, y = -cc Xc_y / Xc_z (the camera looks along its -z; image y up); flat_to_dist
    adds (xh, yh) and applies Brown's distortion about the sensor centre, x += x (k1 r^2 + k2 r^4 + k3 r^6) +
    p1 (r^2 + 2 x^2) + 2 p2 x y, y += y (...) + p2 (r^2 + 2 y^2) + 2 p1 x y, then x1 = scx x - sin(she) y,
    y1 = cos(she) y; metric_to_pixel: u = x1 / pix_x + imx / 2, v = imy / 2 - y1 / pix_y.
  * glass (multimed.c, trans_Cam_Point and multimed_r_nlay): the glass vector G = |G| g is the normal of the
    glass's water side, the plane {X : g . X = |G|}, g pointing from the water towards the camera; the glass
    (thickness d, index n2) lies between that plane and {g . X = |G| + d}, the camera in air (n1) beyond it,
    the points in n3. The ray is solved exactly by Snell's law (to 1e-3 mm in multimed_r_nlay's iteration).
  * calibration target (sortgrid.c, read_calblock): lines "id X Y Z" [mm].

Mapping to flatport (metres, OpenCV camera frame): the rig's reference frame is OpenPTV's world frame scaled
by 1/1000 (writing, moved first to `openptv_origin` where the rig's origin is not in the water); cam_from_ref R = diag(1, -1, -1) dm^T, t = -R x0 / 1000. K = [[scx cc / pix_x, sin(she) cc / pix_x,
imx / 2 + (scx xh - sin(she) yh) / pix_x], [0, cos(she) cc / pix_y, imy / 2 - cos(she) yh / pix_y], [0, 0, 1]]
(exact: the same pixels). OpenPTV's pixel coordinates are taken as OpenCV's (the centre of the top-left pixel at
0, 0; its targets are centroids of pixel indices). The distortion is exact when the principal point is the
sensor centre (xh = yh = 0): dist = (k1 cc^2, k2 cc^4, -p2 cc, p1 cc, k3 cc^6); otherwise OpenPTV centres it
on the sensor and OpenCV on the principal point, and the conversion is a least-squares fit whose worst error
over the image is stated (appended to `notes`) and refused above `max_error_px`. The port: ratio n3 / n1, one
slab (d, n2 / n1) unless d = 0 or n2 = n1, its first interface the plane {g . X = |G| + d}.
"""

import re
from pathlib import Path

import numpy as np

import flatport
from flatport._typing import ArrayLike, Float, Int, PathLike, Real
from flatport.calib import Rig

from . import _lens
from ._common import Tokens, air_port, bad, layers_of, num, port_in_reference

FLIP = np.diag([1.0, -1.0, -1.0])  # OpenCV's camera axes from OpenPTV's (y up, looking along -z)
DEFAULT_PIXEL_SIZE_MM = 0.01  # OpenPTV's own example value (parameters.c: "0.010 = 10 micron pixel")
_ZERO_ADDPAR = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def _natural_key(path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", path.name)]


def _find_ptv_par(folder):
    for p in (folder / "parameters" / "ptv.par", folder / "ptv.par"):
        if p.is_file():
            return p
    raise ValueError(f"{folder}: no parameters/ptv.par or ptv.par (an OpenPTV project folder holds one)")


def read_ptv_par(path):
    """ptv.par as a dict: num_cams, names, imx, imy, pix_x, pix_y, n1, n2, n3, d [mm]."""
    tok = Tokens(path, "OpenPTV's ptv.par")
    n = tok.integer("num_cams")
    if n < 1:
        raise bad(path, "line 1", "num_cams >= 1", n)
    names = [
        (tok.word(f"image name of camera {c + 1}"), tok.word(f"calibration image of camera {c + 1}"))
        for c in range(n)
    ]
    out = dict(num_cams=n, names=names)
    for key in ("hp_flag", "allCam_flag", "tiff_flag", "imx", "imy"):
        out[key] = tok.integer(key)
    for key in ("pix_x", "pix_y"):
        out[key] = tok.number(key + " [mm]")
    out["chfield"] = tok.integer("chfield")
    for key in ("n1", "n2", "n3"):
        out[key] = tok.number(key + " (refractive index)")
    out["d"] = tok.number("d (glass thickness [mm])")
    for key in ("imx", "imy", "pix_x", "pix_y", "n1", "n2", "n3"):
        if not out[key] > 0:
            raise bad(path, key, f"{key} > 0", out[key])
    if out["d"] < 0:
        raise bad(path, "d", "a glass thickness >= 0 [mm]", out["d"])
    return out


def read_ori(path):
    """A .ori file as a dict: x0 (3,) [mm], angles (omega, phi, kappa) [rad], xh, yh, cc [mm], glass (3,)."""
    tok = Tokens(path, "an OpenPTV .ori file")
    x0 = np.array([tok.number(f"camera position {a} [mm]") for a in "xyz"])
    angles = np.array([tok.number(f"angle {a} [rad]") for a in ("omega", "phi", "kappa")])
    for i in range(9):
        tok.number(f"rotation matrix entry {i // 3 + 1},{i % 3 + 1}")
    xh, yh, cc = (
        tok.number(f"{a} [mm]") for a in ("xh (principal point)", "yh (principal point)", "cc (focal length)")
    )
    glass = np.array([tok.number(f"glass vector {a}") for a in "xyz"])
    if not cc > 0:
        raise bad(path, "cc", "a focal length cc > 0 [mm]", cc)
    return dict(x0=x0, angles=angles, xh=xh, yh=yh, cc=cc, glass=glass)


def read_addpar(path):
    """(k1, k2, k3, p1, p2, scx, she) of an .addpar file; OpenPTV's defaults when the file is missing."""
    if not Path(path).is_file():
        return _ZERO_ADDPAR
    tok = Tokens(path, "an OpenPTV .addpar file")
    vals = tuple(tok.number(k) for k in ("k1", "k2", "k3", "p1", "p2", "scx", "she"))
    if not vals[5] > 0:
        raise bad(path, "scx", "an x scale scx > 0", vals[5])
    return vals


def rotation_from_angles(omega, phi, kappa):
    """OpenPTV's dm (calibration.c, rotation_matrix): X_world - X0 = dm @ X_camera."""
    co, so, cp, sp, ck, sk = (
        np.cos(omega),
        np.sin(omega),
        np.cos(phi),
        np.sin(phi),
        np.cos(kappa),
        np.sin(kappa),
    )
    return np.array(
        [
            [cp * ck, -cp * sk, sp],
            [co * sk + so * sp * ck, co * ck - so * sp * sk, -so * cp],
            [so * sk - co * sp * ck, so * ck + co * sp * sk, co * cp],
        ]
    )


def angles_from_rotation(dm):
    """(omega, phi, kappa) with rotation_from_angles(...) == dm."""
    phi = np.arcsin(np.clip(dm[0, 2], -1.0, 1.0))
    return np.arctan2(-dm[1, 2], dm[2, 2]), phi, np.arctan2(-dm[0, 1], dm[0, 0])


def _brown_mm(xy, k1, k2, k3, p1, p2):
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    return np.stack(
        [
            x + x * radial + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y,
            y + y * radial + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y,
        ],
        axis=1,
    )


def _camera(ori, add, par, path, max_error_px, notes):
    k1, k2, k3, p1, p2, scx, she = add
    cc, xh, yh = ori["cc"], ori["xh"], ori["yh"]
    px, py, W, H = par["pix_x"], par["pix_y"], par["imx"], par["imy"]
    K = np.array(
        [
            [scx * cc / px, np.sin(she) * cc / px, W / 2 + (scx * xh - np.sin(she) * yh) / px],
            [0.0, np.cos(she) * cc / py, H / 2 - np.cos(she) * yh / py],
            [0.0, 0.0, 1.0],
        ]
    )
    if k1 == k2 == k3 == p1 == p2 == 0.0:
        dist = []
    elif xh == 0.0 and yh == 0.0:
        dist = [k1 * cc**2, k2 * cc**4, -p2 * cc, p1 * cc, k3 * cc**6]
    else:  # distortion about the sensor centre, the principal point elsewhere: fit
        xy = _lens.image_grid_normalised(K, (W, H))
        metric = _brown_mm(np.stack([cc * xy[:, 0] + xh, -cc * xy[:, 1] + yh], axis=1), k1, k2, k3, p1, p2)
        target = np.stack([(metric[:, 0] - xh) / cc, -(metric[:, 1] - yh) / cc], axis=1)
        dist = _lens.fit_opencv_dist(xy, target)
        err = np.linalg.norm((_lens.opencv_distort(xy, dist) - target) @ K[:2, :2].T, axis=1).max()
        _lens.check_error(err, max_error_px, "its distortion about the sensor centre (xh, yh != 0)", path)
        if notes is not None:
            notes.append(
                f"{path}: OpenPTV's distortion (about the sensor centre, {np.hypot(xh, yh):.4g} mm from the "
                f"principal point) fitted by OpenCV's about the principal point: up to {err:.3g} px over the image"
            )
    dm = rotation_from_angles(*ori["angles"])
    R = FLIP @ dm.T
    t = -R @ ori["x0"] / 1000.0
    port = _port(ori, par, R, path)
    return flatport.RefractiveCamera(K, dist, port), R, t


def _port(ori, par, R, path):
    n1, n2, n3, d = par["n1"], par["n2"], par["n3"], par["d"]
    G = ori["glass"]
    c = float(np.linalg.norm(G))
    if c == 0.0:
        if n1 == n2 == n3:  # no refraction: any plane in front of the camera
            return air_port()
        raise bad(
            path,
            "glass vector",
            "a non-zero glass vector (the wall's normal times its distance from the origin)",
            "0 0 0",
        )
    g = G / c
    x0 = ori["x0"]
    to_water_side = float(g @ x0) - c  # camera to the glass's water side, along -g [mm]
    slab = d > 0 and n2 != n1
    distance = to_water_side - (d if slab else 0.0)
    if not distance > 0:
        raise bad(
            path,
            "glass vector",
            "the camera on the air side of the glass (g . x0 > |G| + d)",
            f"camera {distance:.6g} mm from it",
        )
    layers = ((d / 1000.0, n2 / n1),) if slab else ()
    return flatport.FlatPort(R @ (-g), distance / 1000.0, n3 / n1, layers=layers)


def read_openptv(
    folder: PathLike, *, max_error_px: float = _lens.DEFAULT_MAX_ERROR_PX, notes: list[str] | None = None
) -> Rig:
    """The `Rig` of an OpenPTV project folder (its parameters/ptv.par and the cameras' cal/*.ori, in natural
    order, each with the .addpar of the same name). See the module docstring for the mapping."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder (an OpenPTV project folder: parameters/ptv.par, cal/*.ori)")
    par_path = _find_ptv_par(folder)
    par = read_ptv_par(par_path)
    cal = folder / "cal" if (folder / "cal").is_dir() else folder
    oris = sorted(cal.glob("*.ori"), key=_natural_key)
    if len(oris) != par["num_cams"]:
        raise ValueError(
            f"{par_path}: num_cams is {par['num_cams']} but {cal} holds {len(oris)} .ori file(s) "
            f"({', '.join(p.name for p in oris) or 'none'})"
        )
    cams, Rs, ts = [], [], []
    for p in oris:
        add = read_addpar(p.with_name(p.name[: -len(".ori")] + ".addpar"))
        cam, R, t = _camera(read_ori(p), add, par, p, max_error_px, notes)
        cams.append(cam)
        Rs.append(R)
        ts.append(t)
    return Rig(cams, Rs, ts, (par["imx"], par["imy"]))


def _common_medium(rig):
    """(ratio, layers) shared by every camera, which OpenPTV's one ptv.par needs; ValueError otherwise."""
    ratio0, layers0 = float(rig.cameras[0].port.ratio), layers_of(rig.cameras[0].port)
    for c, cam in enumerate(rig.cameras):
        ratio, layers = float(cam.port.ratio), layers_of(cam.port)
        if len(layers) > 1:
            raise ValueError(
                f"camera {c}'s port has {len(layers)} slabs; OpenPTV's ptv.par holds one glass layer (n2, d): "
                "the slabs beyond the first would be lost"
            )
        same = np.isclose(ratio, ratio0, rtol=1e-12) and len(layers) == len(layers0)
        same = same and all(
            np.allclose(a, b, rtol=1e-12, atol=0) for a, b in zip(layers, layers0, strict=True)
        )
        if not same:
            raise ValueError(
                f"camera {c}'s port (ratio {ratio:g}, slabs {layers}) differs from camera 0's (ratio {ratio0:g}, "
                f"slabs {layers0}); OpenPTV's ptv.par holds one set of indices and one glass thickness for all"
            )
    return ratio0, layers0


def _openptv_lens(cam, image_size, p, max_error_px, notes, c):
    K = np.asarray(cam.K, np.float64)
    W, H = image_size
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    she = float(np.arctan2(s, fy))
    cc = p * float(np.hypot(s, fy))
    scx = fx * p / cc
    yh = (H / 2 - cy) * p / np.cos(she)
    xh = ((cx - W / 2) * p + np.sin(she) * yh) / scx
    dist = np.asarray(cam.dist, np.float64)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0)
    if dist.size == 0 or not np.any(dist):
        brown = zero
    elif xh == 0.0 and yh == 0.0 and (dist.size <= 5 or not np.any(dist[5:])):
        d = np.concatenate([dist, np.zeros(5)])[:5]
        brown = (d[0] / cc**2, d[1] / cc**4, d[4] / cc**6, d[3] / cc, -d[2] / cc)
    else:  # OpenPTV distorts about the sensor centre: fit its Brown model to this camera's pixels
        xy = _lens.image_grid_normalised(K, image_size)
        xy_d = _lens.opencv_distort(xy, dist)
        src = np.stack([cc * xy[:, 0] + xh, -cc * xy[:, 1] + yh], axis=1)
        target = np.stack([cc * xy_d[:, 0] + xh, -cc * xy_d[:, 1] + yh], axis=1)
        brown = tuple(float(v) for v in _lens.fit_brown_mm(src, target))
        e = _brown_mm(src, *brown) - target
        err = float(np.hypot((scx * e[:, 0] - np.sin(she) * e[:, 1]) / p, np.cos(she) * e[:, 1] / p).max())
        what = f"camera {c}'s distortion (about its principal point, {np.hypot(xh, yh):.4g} mm off the sensor centre)"
        _lens.check_error(err, max_error_px, what, "OpenPTV")
        if notes is not None:
            notes.append(
                f"{what}: OpenPTV's Brown model about the sensor centre fitted, up to {err:.3g} px over the image"
            )
    return dict(xh=xh, yh=yh, cc=cc), (*brown, scx, she)


WATER_MARGIN_M = 0.1  # where a moved origin goes: at least this far beyond the water side of every glass [m]


def openptv_origin(rig: Rig) -> Float[np.ndarray, "3"]:
    """The origin [m] (3,), in the rig's reference frame, of the frame `openptv_files` writes the rig in:
    X_openptv = 1000 (X - origin) [mm]. Zero where the rig's own origin lies in the water (on the water side of
    every camera's glass, as OpenPTV's glass vector needs); else the rig's origin moved along the cameras' mean
    wall normal u, as little as puts it WATER_MARGIN_M beyond every glass. ValueError where the walls face apart
    (a normal more than 60 degrees from u: cameras on different sides of a tank; move the frame yourself)."""
    thickness = layers_of(rig.cameras[0].port)[0][0] if layers_of(rig.cameras[0].port) else 0.0
    planes = [port_in_reference(rig, c) for c in range(rig.n_cameras)]
    water_sides = np.array([D + thickness for _, D in planes])  # {m . X = water side}, m into the water
    if np.all(water_sides < 0):
        return np.zeros(3)
    normals = np.array([m for m, _ in planes])
    total = normals.sum(axis=0)
    u = total / max(float(np.linalg.norm(total)), np.finfo(np.float64).tiny)
    cos = normals @ u
    if not np.all(cos > 0.5):
        c = int(np.argmax(water_sides >= 0))
        raise ValueError(
            f"camera {c}: the reference frame's origin is {water_sides[c] * 1000:.6g} mm on the camera side of "
            "its glass, and the cameras' walls face apart (normals more than 60 deg from their mean); OpenPTV's "
            "glass vector (normal times distance from the origin) needs the origin in the water: move the rig's "
            "reference frame there"
        )
    return float(np.max((water_sides + WATER_MARGIN_M) / cos)) * u


def _origin_in_the_water(rig, notes):
    """`rig` in the frame of `openptv_origin` (a translation), the move stated in `notes`."""
    shift = openptv_origin(rig)
    if not shift.any():
        return rig
    if notes is not None:
        u = shift / np.linalg.norm(shift)
        notes.append(
            f"OpenPTV needs its origin in the water: the written frame is the rig's moved by "
            f"{np.linalg.norm(shift) * 1000:.6g} mm along {np.round(u, 9).tolist()} (the wall normal), to at least "
            f"{WATER_MARGIN_M * 1000:g} mm beyond every glass: X_openptv = 1000 (X - {np.round(shift, 9).tolist()})"
        )
    ts = [t + R @ shift for R, t in zip(rig.rotations, rig.translations, strict=True)]
    return Rig(rig.cameras, rig.rotations, ts, rig.image_size)


def openptv_files(
    rig, folder, *, pixel_size_mm=DEFAULT_PIXEL_SIZE_MM, max_error_px=_lens.DEFAULT_MAX_ERROR_PX, notes=None
):
    """{path: text} of the OpenPTV project that holds `rig`: folder/parameters/ptv.par and folder/cal/camN.tif.ori
    and .addpar (N = 1, 2, ...). pixel_size_mm: the sensor's pixel size (OpenPTV works in mm on the sensor;
    flatport's pixels do not say it). OpenPTV's glass vector is the wall's normal times its distance from the
    origin, so the origin must lie on the water side of every camera's glass: where the rig's does not, the
    written frame is the rig's moved along the cameras' mean wall normal to at least 100 mm beyond every glass
    (a translation, stated in `notes`; the pixels are unchanged); walls that face apart: ValueError."""
    if rig.image_size is None:
        raise ValueError(
            "the rig has no image_size; OpenPTV's ptv.par needs imx and imy (set Rig(..., image_size=(W, H)))"
        )
    if not (np.isfinite(pixel_size_mm) and pixel_size_mm > 0):
        raise ValueError(f"pixel_size_mm must be > 0 [mm], got {pixel_size_mm!r}")
    ratio, layers = _common_medium(rig)
    thick_mm, n2 = (layers[0][0] * 1000.0, layers[0][1]) if layers else (0.0, 1.0)
    rig = _origin_in_the_water(rig, notes)
    folder = Path(folder)
    files = {}
    for c, cam in enumerate(rig.cameras):
        lens, add = _openptv_lens(cam, rig.image_size, pixel_size_mm, max_error_px, notes, c)
        m, D = port_in_reference(rig, c)  # first interface {m . X = D}, m into the water [m]
        water_side = D + (layers[0][0] if layers else 0.0)
        g = -m  # from the water towards the camera
        dist_origin = -water_side  # the water side is {g . X = -water_side}; > 0 (_origin_in_the_water)
        dm = rig.rotations[c].T @ FLIP  # OpenPTV's X - X0 = dm X_camera
        x0 = -rig.rotations[c].T @ rig.translations[c] * 1000.0
        omega, phi, kappa = angles_from_rotation(dm)
        dm = rotation_from_angles(omega, phi, kappa)  # what OpenPTV recomputes from the angles
        G = g * dist_origin * 1000.0
        rows = "\n".join("    " + " ".join(num(v) for v in row) for row in dm)
        files[folder / "cal" / f"cam{c + 1}.tif.ori"] = (
            f"{num(x0[0])} {num(x0[1])} {num(x0[2])}\n    {num(omega)} {num(phi)} {num(kappa)}\n\n{rows}\n\n"
            f"    {num(lens['xh'])} {num(lens['yh'])}\n    {num(lens['cc'])}\n\n    {num(G[0])} {num(G[1])} {num(G[2])}\n"
        )
        files[folder / "cal" / f"cam{c + 1}.tif.addpar"] = " ".join(num(v) for v in add) + "\n"
    W, H = rig.image_size
    names = "".join(f"img/cam{c + 1}.\ncal/cam{c + 1}.tif\n" for c in range(rig.n_cameras))
    files[folder / "parameters" / "ptv.par"] = (
        f"{rig.n_cameras}\n{names}1\n0\n1\n{W}\n{H}\n{num(pixel_size_mm)}\n{num(pixel_size_mm)}\n0\n"
        f"1.0\n{num(n2)}\n{num(ratio)}\n{num(thick_mm)}\n"
    )
    return files


def write_openptv(rig: Rig, folder: PathLike, **options: object) -> None:
    """Write `openptv_files(rig, folder, **options)` (each file atomically)."""
    from ._common import save_files

    save_files(openptv_files(rig, folder, **options))


def read_openptv_target(path: PathLike) -> tuple[Int[np.ndarray, " N"], Float[np.ndarray, "N 3"]]:
    """An OpenPTV calibration-target file (lines "id X Y Z" [mm]) as (ids (N,) int, points (N, 3) [m])."""
    tok = Tokens(path, "an OpenPTV calibration target file (id X Y Z per line)")
    ids, pts = [], []
    while tok.line_of_next() is not None:
        line = tok.line_of_next()
        ids.append(tok.integer(f"the point id of line {line}"))
        pts.append([tok.number(f"{a} [mm] of point {ids[-1]}") for a in "XYZ"])
    if not ids:
        raise bad(path, "line 1", "lines 'id X Y Z' [mm]", "an empty file")
    if len(set(ids)) != len(ids):
        raise bad(path, "ids", "unique point ids")
    return np.asarray(ids, np.int64), np.asarray(pts, np.float64) / 1000.0


def openptv_target_text(points, ids=None):
    """The text of an OpenPTV calibration-target file of points (N, 3) [m] (ids default 1..N)."""
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points must be finite (N, 3) [m], got shape {pts.shape}")
    ids = np.arange(1, len(pts) + 1) if ids is None else np.asarray(ids)
    if ids.shape != (len(pts),) or len(set(ids.tolist())) != len(ids):
        raise ValueError(f"ids must be {len(pts)} unique integers, one per point")
    return "".join(
        f"{int(i)} {num(p[0] * 1000)} {num(p[1] * 1000)} {num(p[2] * 1000)}\n"
        for i, p in zip(ids, pts, strict=True)
    )


def write_openptv_target(
    path: PathLike, points: Real[ArrayLike, "N 3"], ids: Int[ArrayLike, " N"] | None = None
) -> None:
    """Write `openptv_target_text(points, ids)` to path (atomically)."""
    from ._common import save_files

    save_files({Path(path): openptv_target_text(points, ids)})
