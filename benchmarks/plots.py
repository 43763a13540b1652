"""Pictures for the report (issue 5, item 5). Each function writes one PNG to out_dir and returns its path.

error-vs-runtime (from `pareto_bench.run_pareto_bench`'s rows), the diacaustic with the Fig. 5 root-count map,
the pinhole approximations' pixel-error maps, and calibration uncertainty against the Cramér–Rao bound.
"""

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import flatport  # noqa: E402
from flatport.data_synth.stability import RULE_DIST, RULE_SIZE, K, pinhole_in_water_K, tilted_port  # noqa: E402

# (section, error column, axis label) of the Pareto tables
_PARETO_AXES = (
    ("refrax_2d", "worst_rel_err_all_families", "worst relative error"),
    ("project", "max_px_err", "max pixel error"),
    ("backproject", "max_mm_err_at_true_depth", "max 3D error at true depth [mm]"),
    ("triangulate", "rms_mm_err_0.2px", "RMS 3D error, 0.2 px noise [mm]"),
)


def _label(row):
    keys = ("method", "model", "iterations", "gauss_newton_steps", "dtype")
    return " ".join(str(row[k]) for k in keys if k in row and row[k] not in ("", None))


def _save(fig, out_dir, name):
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_error_vs_runtime(pareto, out_dir):
    """Log-log error against ns/point, one panel per operation; Pareto-optimal rows filled and joined."""
    panels = [p for p in _PARETO_AXES if p[0] in pareto and pareto[p[0]] and p[1] in pareto[p[0]][0]]
    fig, axes = plt.subplots(1, max(len(panels), 1), figsize=(5.2 * max(len(panels), 1), 4.4), squeeze=False)
    for ax, (key, col, ylabel) in zip(axes[0], panels, strict=False):
        rows = pareto[key]
        floor = 1e-17 if key == "refrax_2d" else 1e-13
        for r in rows:
            y = max(r[col], floor)
            on = r.get("pareto") == "yes"
            ax.loglog(r["ns_per_point"], y, "o", mfc="C0" if on else "none", mec="C0")
            ax.annotate(
                _label(r), (r["ns_per_point"], y), fontsize=6.5, xytext=(3, 3), textcoords="offset points"
            )
        front = sorted((r for r in rows if r.get("pareto") == "yes"), key=lambda r: r["ns_per_point"])
        ax.loglog([r["ns_per_point"] for r in front], [max(r[col], floor) for r in front], "C0-", lw=0.8)
        ax.set_xlabel("ns per point (warm, median)")
        ax.set_ylabel(ylabel)
        ax.set_title(key)
        ax.grid(True, which="both", lw=0.3)
    fig.suptitle("Error against run time (filled: Pareto-optimal)")
    return _save(fig, out_dir, "error_vs_runtime.png")


def plot_diacaustic(out_dir, e=1.0, ratios=(1.333, 0.75), n=241):
    """Fig. 5 of the seed: number of real roots of the quartic (5) over the plane of S, the diacaustic
    (from the refrax parametrisation) on top, and the `inside_diacaustic` boundary, for r > 1 and r < 1."""
    fig, axes = plt.subplots(1, len(ratios), figsize=(6 * len(ratios), 5.2), squeeze=False)
    span = 4.0 * e
    xs = np.linspace(-span, span, n)
    X, Y = np.meshgrid(xs, xs)
    for ax, r in zip(axes[0], ratios, strict=True):
        count = flatport.quartic_real_root_count(e, r, X, Y)
        im = ax.imshow(
            count, origin="lower", extent=(-span, span, -span, span), cmap="viridis", vmin=0, vmax=4
        )
        inside = np.asarray(flatport.inside_diacaustic(e, r, X, Y), float)
        ax.contour(X, Y, inside, levels=[0.5], colors="w", linewidths=0.8, linestyles="--")
        ys = np.linspace(-span, span, 2001)
        d = flatport.diacaustic_from_refrax(e, r, ys)
        pts = np.asarray(d.points)
        for b in range(2):
            ax.plot(pts[:, b, 0], pts[:, b, 1], "r-", lw=1.2)
        ax.plot([e], [0], "w*", ms=9)
        ax.axvline(0.0, color="k", lw=1.0)
        ax.set_xlim(-span, span)
        ax.set_ylim(-span, span)
        ax.set_aspect("equal")
        ax.set_title(f"r = {r}: real roots of (5)\nred: diacaustic, dashed: inside_diacaustic", fontsize=10)
        ax.set_xlabel("s_x / e")
        ax.set_ylabel("s_y / e")
        fig.colorbar(im, ax=ax, ticks=range(5), shrink=0.8)
    return _save(fig, out_dir, "diacaustic_root_count.png")


def pinhole_error_maps(depth=2.0, grid=(129, 97)):
    """(u, v, {model: pixel error (H, W)}) of the two pinhole approximations, for points at `depth` [m]
    seen at each pixel by the typical camera (1280x960, f 1000 px, 5 cm port tilted 1 deg, k1 = -0.05)."""

    cam = flatport.RefractiveCamera(K, RULE_DIST, tilted_port())
    models = {
        "pinhole (port ignored)": flatport.RefractiveCamera(K, RULE_DIST, tilted_port(1.0)),
        "pinhole in water (f x r)": flatport.RefractiveCamera(
            pinhole_in_water_K(), RULE_DIST, tilted_port(1.0)
        ),
    }
    u, v = np.meshgrid(np.linspace(0, RULE_SIZE[0] - 1, grid[0]), np.linspace(0, RULE_SIZE[1] - 1, grid[1]))
    pix = np.c_[u.ravel(), v.ravel()]
    o, d, _ = (np.asarray(a) for a in cam.backproject_with_mask(pix))
    pts = o + ((depth - o[:, 2]) / d[:, 2])[:, None] * d
    maps = {}
    for name, m in models.items():
        err = np.linalg.norm(np.asarray(m.project(pts)) - pix, axis=1)
        maps[name] = err.reshape(u.shape)
    return u, v, maps


def plot_residual_maps(out_dir, depth=2.0):
    """Heat maps of the pixel error of the pinhole approximations across the image."""
    u, v, maps = pinhole_error_maps(depth)
    fig, axes = plt.subplots(1, len(maps), figsize=(6.2 * len(maps), 4.2), squeeze=False)
    for ax, (name, err) in zip(axes[0], maps.items(), strict=True):
        im = ax.imshow(err, extent=(u.min(), u.max(), v.max(), v.min()), cmap="magma")
        cs = ax.contour(u, v, err, levels=6, colors="w", linewidths=0.5)
        ax.clabel(cs, fontsize=6, fmt="%.3g")
        ax.set_title(f"{name}: pixel error, points at {depth} m")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        fig.colorbar(im, ax=ax, label="px", shrink=0.85)
    return _save(fig, out_dir, "pinhole_residual_maps.png")


def calibration_spread(seeds=range(8), n_views=12, noise_px=0.2):
    """Per seed: estimated minus true (d [mm], r, normal angle [deg]) and the CRB std at the truth."""
    from flatport import calib, data_synth

    errs, crb = [], None
    for seed in seeds:
        sc = data_synth.typical_scene(seed, n_views, noise_px=noise_px)
        cam = sc.camera
        res = calib.calibrate_housing(sc.object_points, sc.image_points, cam.K, cam.dist, select=False)
        p, q = res.port, sc.port
        ang = np.degrees(np.arccos(np.clip(float(np.asarray(p.normal) @ np.asarray(q.normal)), -1, 1)))
        errs.append((float(p.distance - q.distance) * 1e3, float(p.ratio - q.ratio), ang))
        if crb is None:
            rv, tv = np.asarray(sc.rvecs), np.asarray(sc.tvecs)
            unc = calib.cramer_rao_bound(sc.object_points, cam.K, cam.dist, q, rv, tv, noise_px)
            crb = (unc.std["distance"] * 1e3, unc.std["ratio"], unc.normal_deg[""])
    return np.asarray(errs), np.asarray(crb)


def plot_calibration_uncertainty(out_dir, seeds=range(8), n_views=12):
    """Estimated-minus-true d, r and normal over seeds against +-1 and +-2 CRB std (shaded)."""
    errs, crb = calibration_spread(seeds, n_views)
    names = ("distance d [mm]", "ratio r", "normal angle [deg]")
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for k, ax in enumerate(axes):
        x = np.arange(len(errs))
        lo = 0.0 if k == 2 else -2 * crb[k]
        ax.axhspan(lo, 2 * crb[k], color="C0", alpha=0.12, label="2 sigma (CRB)")
        ax.axhspan(0.0 if k == 2 else -crb[k], crb[k], color="C0", alpha=0.25, label="1 sigma (CRB)")
        ax.plot(x, errs[:, k], "ko", ms=4, label="estimate - truth" if k < 2 else "angle to truth")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel("seed")
        ax.set_title(names[k])
        rms = float(np.sqrt(np.mean(errs[:, k] ** 2)))
        ax.text(0.02, 0.95, f"RMS {rms:.3g} / CRB {crb[k]:.3g}", transform=ax.transAxes, fontsize=8, va="top")
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Calibration error over {len(errs)} seeds ({n_views} views, 0.2 px) vs Cramér–Rao bound")
    return _save(fig, out_dir, "calibration_uncertainty.png")


def run_plots(out_dir, quick=False):
    """The stand-alone pictures (the error-vs-runtime chart comes with the Pareto section): name -> PNG path."""
    out = {
        "diacaustic_root_count": plot_diacaustic(out_dir, n=121 if quick else 241),
        "pinhole_residual_maps": plot_residual_maps(out_dir),
    }
    try:
        out["calibration_uncertainty"] = plot_calibration_uncertainty(
            out_dir, seeds=range(2 if quick else 8), n_views=10 if quick else 12
        )
    except ImportError:
        pass
    return out
