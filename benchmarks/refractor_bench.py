"""What the refractor-limit transform is for (issue 4, item 4): naive pinhole triangulation vs the truth.

Two eyes (pinholes, same orientation) at E1 = 0 and E2 = B b, behind one flat port plane (for E2 the plane is
n . X = d - B n . b in its own frame; every scene here has n . b = 0). For each baseline B from 0.3 m to 1 mm:
  naive      midpoint of the straight pinhole rays through the two pixels (refraction ignored);
  corrected  refractor_inverse(naive, port, baseline=b): the naive point read as an apparent point;
  exact      refractive triangulation (reconstruct.triangulate, midpoint of the water-side rays).
The naive point tends to refractor(S, port, b) as B -> 0 (error O(B)), so "corrected" tends to S.
Pixels are noise-free, and again with sigma = 0.2 px Gaussian noise (f = 1000 px).

Scenes: the seed's Fig. 16 (a pool bottom seen from a spring board, 4 m above the water, 2 m deep), the
diver's mask (eyes 2.5 cm behind a 4 mm glass, the bottom 1.5 m below), an underwater camera rig (5 cm port,
1 cm acrylic, points 0.5-8 m).
"""

import json
from pathlib import Path

import jax
import numpy as np

import flatport
from flatport.reconstruct import refractor, refractor_2d, refractor_inverse

BASELINES_M = (0.3, 0.1, 0.03, 0.01, 0.003, 0.001)
K = np.array([[1000.0, 0.0, 960.0], [0.0, 1000.0, 540.0], [0.0, 0.0, 1.0]])
NOISE_PX = 0.2
R_WATER = 1.333

_refractor = jax.jit(refractor)
_inverse = jax.jit(refractor_inverse)


def _pitched(pitch_deg):
    """(down, forward, side) world axes in the camera frame of a camera pitched down by pitch_deg."""
    p = np.radians(pitch_deg)
    return (
        np.array([0.0, np.cos(p), np.sin(p)]),
        np.array([0.0, -np.sin(p), np.cos(p)]),
        np.eye(3)[0],
    )


def _scenes(n_points, rng):
    scenes = {}
    # Fig. 16: eye 4 m above the water, camera pitched 50 deg down, bottom 2 m deep, 1-12 m ahead.
    down, fwd, side = _pitched(50.0)
    a, c = rng.uniform(1.0, 12.0, n_points), rng.uniform(-3.0, 3.0, n_points)
    pts = 6.0 * down + a[:, None] * fwd + c[:, None] * side
    port = flatport.FlatPort(down, 4.0, R_WATER)
    scenes["springboard_fig16"] = (
        port,
        pts,
        {"across (eyes side by side)": side, "along (meridional)": fwd},
    )
    # Diver's mask: glass normal along the view axis, looking 60 deg down, the bottom 1.5 m below the eyes.
    down, fwd, side = _pitched(60.0)
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.025, R_WATER, layers=((0.004, 1.52),))
    pts = _in_view(1.5 * down, fwd, side, port, rng, n_points, half_angle_deg=45.0)
    scenes["diver_mask"] = (port, pts, {"across (eyes side by side)": side})
    # Underwater rig: ports coplanar, baseline along x, points 0.5-8 m within +-35 deg.
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.05, R_WATER, layers=((0.01, 1.49),))
    z = rng.uniform(0.5, 8.0, n_points)
    tx, ty = (np.tan(np.radians(35.0)) * rng.uniform(-1, 1, n_points) for _ in range(2))
    pts = np.stack([tx * z, ty * z, z], axis=-1)
    scenes["camera_rig"] = (port, pts, {"x (rig baseline)": np.eye(3)[0]})
    return scenes


def _in_view(below, fwd, side, port, rng, n, half_angle_deg):
    """n points on the plane `below` + span(fwd, side) seen within half_angle_deg of the optical axis."""
    out = []
    while sum(len(o) for o in out) < n:
        a, c = rng.uniform(0.0, 6.0, 4 * n), rng.uniform(-4.0, 4.0, 4 * n)
        p = below + a[:, None] * fwd + c[:, None] * side
        ang = np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=-1)))
        out.append(p[(ang < half_angle_deg) & (p @ np.asarray(port.normal) > float(port.far_distance))])
    return np.concatenate(out)[:n]


def _shifted(port, shift):
    return flatport.FlatPort(port.normal, port.distance - port.normal @ shift, port.ratio, layers=port.layers)


def _midpoint(o1, d1, o2, d2):
    """Common-normal midpoint (cross-product form: stable for the near-parallel rays of a 1 mm baseline)."""
    nn = np.cross(d1, d2)
    n2 = np.sum(nn * nn, -1)
    w = o2 - o1
    s = np.sum(np.cross(w, d2) * nn, -1) / n2
    t = np.sum(np.cross(w, d1) * nn, -1) / n2
    return 0.5 * (o1 + s[:, None] * d1 + o2 + t[:, None] * d2)


def _exact(left, right, shift, uv_l, uv_r):
    """Refractive triangulation, left frame: reconstruct.triangulate if there, else the water-ray midpoint."""
    try:
        from flatport.reconstruct import triangulate
    except ImportError:
        triangulate = None
    if triangulate is not None:
        res = triangulate(left, right, np.eye(3), -shift, uv_l, uv_r, method="midpoint", reprojection=False)
        return np.asarray(res.points)
    o1, d1 = (np.asarray(a) for a in left.backproject(uv_l))
    o2, d2 = (np.asarray(a) for a in right.backproject(uv_r))
    return _midpoint(o1, d1, o2 + shift, d2)


def _stats(err, ok):
    e = err[ok & np.isfinite(err)]
    if e.size == 0:
        return {"median_mm": None, "max_mm": None, "valid": 0}
    return {
        "median_mm": float(np.median(e) * 1e3),
        "max_mm": float(np.max(e) * 1e3),
        "valid": int(e.size),
    }


def _run_scene(port, pts, b, rng):
    left = flatport.RefractiveCamera(K, None, port)
    b = b / np.linalg.norm(b)
    apparent = np.asarray(_refractor(pts, port, b))
    plane = np.asarray(_refractor(pts, port, None))
    uv_l0 = np.asarray(left.project(pts))
    rows = []
    for B in BASELINES_M:
        shift = B * b
        right = flatport.RefractiveCamera(K, None, _shifted(port, shift))
        uv_r0 = np.asarray(right.project(pts - shift))
        row = {"baseline_m": B}
        for label, sigma in (("noise_free", 0.0), (f"noise_{NOISE_PX}px", NOISE_PX)):
            uv_l = uv_l0 + sigma * rng.normal(size=uv_l0.shape)
            uv_r = uv_r0 + sigma * rng.normal(size=uv_r0.shape)
            d1 = np.asarray(left.camera_rays(uv_l)[0])
            d2 = np.asarray(right.camera_rays(uv_r)[0])
            naive = _midpoint(np.zeros(3), d1, shift, d2)
            corrected = np.asarray(_inverse(naive, port, np.broadcast_to(b, naive.shape)))
            exact = _exact(left, right, shift, uv_l, uv_r)
            ok = np.all(np.isfinite(uv_l0), -1) & np.all(np.isfinite(uv_r0), -1)

            def err(x, ref=pts, ok=ok):
                return _stats(np.linalg.norm(x - ref, axis=-1), ok)

            row[label] = {
                "naive_vs_truth": err(naive),
                "naive_vs_refractor_image": err(naive, apparent),
                "corrected_vs_truth": err(corrected),
                "exact_vs_truth": err(exact),
            }
        rows.append(row)
    shift_mm = np.linalg.norm(apparent - pts, axis=-1)
    return {
        "refractor_displacement": _stats(shift_mm, np.ones(len(pts), bool)),
        "limit_vs_plane_refractor": _stats(
            np.linalg.norm(apparent - plane, axis=-1), np.ones(len(pts), bool)
        ),
        "by_baseline": rows,
    }


def _observed_order(rows, key="naive_vs_refractor_image"):
    """Slope of log(median error) vs log(baseline), noise-free: 1 means O(B)."""
    B = np.array([r["baseline_m"] for r in rows])
    e = np.array([r["noise_free"][key]["median_mm"] for r in rows])
    return float(np.polyfit(np.log(B), np.log(e), 1)[0])


def _figure(out_dir):
    """Fig. 16 redrawn: a flat pool bottom and its apparent images (side view, the meridional plane)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for ax, (title, e, depth, xmax, eyes) in zip(
        axes,
        [
            ("Spring board: eye 4 m above a 2 m deep pool", 4.0, 2.0, 12.0, 1.0),
            (
                "Diver's mask: eye 2.5 cm behind the glass, bottom 1.5 m below",
                0.025,
                1.475,
                4.0,
                0.065,
            ),
        ],
        strict=True,
    ):
        y = np.linspace(0.0, xmax, 200)
        sx = -np.full_like(y, depth)  # paper frame: refracting line x = 0, eye at (e, 0), water at x < 0
        xt, yt = (np.asarray(a) for a in refractor_2d(e, R_WATER, sx, y))
        # Sagittal limit (eyes side by side): on the vertical through S at depth h cos0 / (r cos_w).
        pts = np.stack([y, np.zeros_like(y), e + depth + 0 * y], axis=-1)
        port = flatport.FlatPort([0.0, 0.0, 1.0], e, R_WATER)
        sag = np.asarray(_refractor(pts, port, np.broadcast_to([0.0, 1.0, 0.0], pts.shape)))
        # Two eyes `eyes` apart in the meridional plane (exaggerated, Fig. 16 top): the rays meet exactly.
        shift = np.array([eyes, 0.0, 0.0])
        r1 = np.asarray(flatport.refrax(pts, port))
        r2 = np.asarray(flatport.refrax(pts - shift, port)) + shift
        two = _midpoint(np.zeros(3), r1, shift, r2 - shift)
        ax.axhline(0.0, color="tab:blue", lw=1, label="water surface / port")
        ax.plot(y, -depth + 0 * y, "k", lw=2, label="true bottom")
        ax.plot(yt, xt, "tab:red", label="plane refractor (Def. 4, b in the plane)")
        ax.plot(sag[:, 0], -(sag[:, 2] - e), "tab:green", ls="--", label="3D limit, b across (sagittal)")
        ax.plot(
            two[:, 0],
            -(two[:, 2] - e),
            "tab:orange",
            ls=":",
            label="two eyes apart in the plane (1 m / 6.5 cm)",
        )
        ax.plot([0.0, eyes], [e, e], "ko", ms=4)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("horizontal distance [m]")
        ax.set_ylabel("height above the surface [m]")
        ax.set_ylim(-depth * 1.15, e * 1.1)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path = Path(out_dir) / "refractor_fig16.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def run_refractor_bench(out_dir, quick=False):
    """Run the benchmark; writes refractor_bench.json and refractor_fig16.png into out_dir.

    Returns the result dict (also the JSON): per scene and baseline direction, per baseline, errors [mm].
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(16)
    n_points = 200 if quick else 2000
    result = {
        "baselines_m": list(BASELINES_M),
        "points_per_scene": n_points,
        "noise_px": NOISE_PX,
        "scenes": {},
    }
    for name, (port, pts, directions) in _scenes(n_points, rng).items():
        for label, b in directions.items():
            res = _run_scene(port, pts, b, rng)
            res["observed_order_naive_to_refractor"] = _observed_order(res["by_baseline"])
            res["observed_order_corrected_to_truth"] = _observed_order(
                res["by_baseline"], "corrected_vs_truth"
            )
            result["scenes"][f"{name} / {label}"] = res
    result["figure"] = _figure(out)
    with open(out / "refractor_bench.json", "w") as fh:
        json.dump(result, fh, indent=1)
    return result


if __name__ == "__main__":
    import sys

    r = run_refractor_bench(sys.argv[1] if len(sys.argv) > 1 else "bench_out", quick="--quick" in sys.argv)
    for scene, res in r["scenes"].items():
        print(scene, "| refractor shift median", res["refractor_displacement"]["median_mm"], "mm")
        for row in res["by_baseline"]:
            nf = row["noise_free"]
            print(
                f"  B={row['baseline_m']:<6} naive {nf['naive_vs_truth']['median_mm']:.4g} mm"
                f"  corrected {nf['corrected_vs_truth']['median_mm']:.4g}"
                f"  exact {nf['exact_vs_truth']['median_mm']:.3g}"
            )
