"""Per-view overlay images of a calibration: the detections, and the residual vectors of the fit."""

from pathlib import Path

import numpy as np


def overlay_name(view_name):
    """view01.jpg -> view01_jpg.png (unique when a folder holds view01.jpg and view01.bmp)."""
    p = Path(view_name)
    return f"{p.stem}_{p.suffix.lstrip('.').lower()}.png" if p.suffix else f"{p.name}.png"


def reprojections(camera, rvecs, tvecs, object_points):
    """Pixels (M_i, 2) per view of the fitted camera and poses (NaN where no projection exists)."""
    import flatport

    out = []
    for r, t, obj in zip(rvecs, tvecs, object_points, strict=True):
        R = np.asarray(flatport.rotation_from_rvec(np.asarray(r, np.float64)))
        out.append(np.asarray(camera.project(np.asarray(obj) @ R.T + np.asarray(t))))
    return out


def write_overlays(folder, detections, files, used_names, reprojected, scale, write_image):
    """One PNG per view in `folder`: detections (green), residuals x `scale` (red) for the used views, the
    reason for the others. `write_image(path, rgb)` writes one file (atomically, by the caller's rules)."""
    from flatport import opencv_adapter

    folder = Path(folder)
    written = []
    for d in detections:
        gray = opencv_adapter.read_image_gray(files[d.name])
        if d.name in used_names:
            uv = reprojected[used_names.index(d.name)]
            ok = np.all(np.isfinite(uv), axis=1)
            rms = (
                float(np.sqrt(np.mean(np.sum((uv[ok] - d.image_points[ok]) ** 2, axis=1))))
                if ok.any()
                else np.nan
            )
            text = f"{d.name}: {d.n_corners} points, rms {rms:.2f} px, residuals x{scale:g}"
            img = opencv_adapter.draw_detections(gray, d.image_points[ok], uv[ok], scale, text)
        else:
            pts = d.image_points if d.found else None
            img = opencv_adapter.draw_detections(gray, pts, None, text=f"{d.name}: not used: {d.reason}")
        path = folder / overlay_name(d.name)
        write_image(path, img)
        written.append(path)
    return written
