"""Outputs of the calibration commands beyond the JSON: per-view overlays (detections and residual vectors),
the residual plot, and the lens summary of --refine-intrinsics."""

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


def plots(folder, per_view, title):
    """per_view_rms.png in `folder` (created)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plot_per_view(folder / "per_view_rms.png", per_view, title)


def plot_per_view(path, per_view, title):
    """The per-view RMS bar chart as a PNG file at `path` (any name: the format is given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3))
    pv = np.atleast_2d(np.asarray(per_view).T)
    for k, row in enumerate(pv):
        ax.bar(np.arange(len(row)) + 0.4 * k, row, width=0.4)
    ax.set_xlabel("view")
    ax.set_ylabel("RMS [px]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")


def lens_summary(res):
    """Lines for the user: which coefficients are free, and what limits the focal length and them."""
    rep = res.lens
    held = ", ".join(f"{k} ({why.split(': ', 1)[-1]})" for k, (_, why) in rep["held"].items())
    lines = [f"distortion freed: {', '.join(rep['kept']) or 'none'}; held: {held or 'none'}"]
    for name in ("fx", *rep["kept"]):
        e = rep["lens"].get(name)
        if e is None:
            continue
        value = res.K[0, 0] if name == "fx" else float(np.asarray(res.camera.dist)[_DIST_NAMES.index(name)])
        limits = ", ".join(f"{p} (corr {e['corr'][p]:+.2f})" for p in e["limited_by"])
        lines.append(
            f"{name} = {value:.6g} +- {e['std']:.3g} (+- {e['std_port_known']:.3g} if the port were known)"
            + (f"; limited by its coupling with {limits}" if limits else "")
        )
    return lines
