"""Stability checks on stiff and extreme cases, shared by the tests and `python -m benchmarks --only stability`:
every public entry point on r -> 1, r < 1, grazing and
near-critical rays, points on or next to the port, very far points, tiny d, and near-degenerate calibration.

Each check returns rows: entry point, family, points, max error against a reference (its unit in `error`),
NaN rows where a result exists (`nan_unexpected`), rows correctly NaN + mask False where none exists
(`nan_expected`), mask/NaN disagreements and exceptions (`failures`). References: the 50-digit mpmath refrax
for refrax_2d; the round trip (Snell residual) for project/backproject; the truth for triangulate; the inverse
for the refractor; the truth (and the documented ValueError) for calibration.
"""

import numpy as np

import flatport

from .refrax_reference import reference_refrax, relative_error
from .stress import stress_families
from .views import TYPICAL_K

K = TYPICAL_K  # the typical camera (flatport.data_synth.views), undistorted here
K_WIDE = np.array([[300.0, 0.0, 639.5], [0.0, 300.0, 479.5], [0.0, 0.0, 1.0]])  # 130 deg across
EPS = 2.0**-52
# The camera of the step-count checks: the typical K with mild barrel distortion, 1280 x 960.
RULE_DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
RULE_SIZE = (1280, 960)


def pinhole_in_water_K(ratio=1.333):
    """The "pinhole in water" shortcut's K: the typical K with both focal lengths times the ratio."""
    Kw = K.copy()
    Kw[0, 0] *= ratio
    Kw[1, 1] *= ratio
    return Kw


def result_row(entry, family, n, err, unit, expected_nan=0, unexpected_nan=0, failures=0, note=""):
    return {
        "entry_point": entry,
        "family": family,
        "points": int(n),
        "max_error": None if err is None or not np.isfinite(err) else float(err),
        "error": unit,
        "nan_expected": int(expected_nan),
        "nan_unexpected": int(unexpected_nan),
        "failures": int(failures),
        "note": note,
    }


def check_refrax(n=500, seed=0):
    """refrax_2d on every stress family against the mpmath reference, in units of kappa * eps."""
    rows = []
    for name, f in stress_families(n=n, seed=seed).items():
        ref = reference_refrax(f["e"], f["r"], f["sx"], f["sy"])
        y, u = (np.asarray(a) for a in flatport.refrax_2d_yu(f["e"], f["r"], f["sx"], f["sy"]))
        ok = ref["ok"]
        ey = relative_error(y, ref["y"]) / (np.maximum(ref["kappa_y"], 1.0) * EPS)
        eu = relative_error(u, ref["u"]) / (np.maximum(ref["kappa_u"], 1.0) * EPS)
        e = np.fmax(ey, eu)[ok]
        bad = ~np.isfinite(y) | ~np.isfinite(u)
        rows.append(
            result_row(
                "refrax_2d", name, n, np.max(e, initial=0.0), "kappa*eps", np.sum(bad & ~ok), np.sum(bad & ok)
            )
        )
    return rows


def tilted_port(ratio=1.333, d=0.05, tilt_deg=1.0):
    """The checks' port: d [m] from the camera centre, tilted tilt_deg about y."""
    a = np.radians(tilt_deg)
    return flatport.FlatPort([np.sin(a), 0.0, np.cos(a)], d, ratio)


def camera_families():
    """name -> (camera, description): ports and lenses at the edges of the model."""
    return {
        "typical": flatport.RefractiveCamera(K, np.zeros(5), tilted_port()),
        "r_exactly_one": flatport.RefractiveCamera(K, np.zeros(5), tilted_port(1.0)),
        "r_1_plus_1e-12": flatport.RefractiveCamera(K, np.zeros(5), tilted_port(1.0 + 1e-12)),
        "r_1_minus_1e-9": flatport.RefractiveCamera(K, np.zeros(5), tilted_port(1.0 - 1e-9)),
        "r_below_one_0.75": flatport.RefractiveCamera(K, np.zeros(5), tilted_port(0.75)),
        "tiny_d_1e-9": flatport.RefractiveCamera(K, np.zeros(5), tilted_port(d=1e-9)),
        "wide_lens_grazing": flatport.RefractiveCamera(K_WIDE, np.zeros(5), tilted_port(tilt_deg=20.0)),
    }


def point_families(n, seed=0):
    """name -> (points (n, 3) camera frame, expect_valid (n,) bool or None = all valid)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 5.0, n)
    lateral = rng.uniform(-0.5, 0.5, (n, 2)) * z[:, None]
    typical = np.c_[lateral, z]
    far = typical * 1e6 / np.linalg.norm(typical, axis=1, keepdims=True)
    # Points seen by near-grazing air rays: far out sideways, just beyond the port.
    ang = rng.uniform(0, 2 * np.pi, n)
    side = np.c_[np.cos(ang), np.sin(ang), np.zeros(n)] * 10.0 ** rng.uniform(0, 3, n)[:, None]
    grazing = side + np.array([0.0, 0.0, 0.06])
    return {
        "typical_0.3-5m": (typical, None),
        "very_far_1e6m": (far, None),
        "grazing_sideways": (grazing, None),
    }


def _port_points(cam, n, seed=0):
    """Points exactly on the port's far plane (valid: h = 0), 1e-12 m beyond (valid), 1e-9 m before (invalid)."""
    rng = np.random.default_rng(seed)
    nrm = np.asarray(cam.port.normal)
    a = np.cross(nrm, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(nrm, a)
    xy = rng.uniform(-0.05, 0.05, (n, 2))
    base = float(cam.port.far_distance) * nrm + xy[:, :1] * a + xy[:, 1:] * b
    pts = np.concatenate([base, base + 1e-12 * nrm, base - 1e-9 * nrm])
    expect = np.r_[np.ones(2 * n, bool), np.zeros(n, bool)]
    return pts, expect


def _ray_distance(o, d, X):
    """Distance of X from the ray (o, d) relative to |X| (its range from the camera; dimensionless)."""
    v = X - o
    s = np.sum(v * d, axis=1)
    perp = np.linalg.norm(v - s[:, None] * d, axis=1)
    return perp / np.maximum(np.linalg.norm(X, axis=1), 1e-300)


def _pixel_rounding_floor(cam, uv, pts):
    """Per point: how far (relative ray distance) the back-projected ray moves from the point when the pixel
    moves by 2 ulps in u or v. Near the critical angle back-projection amplifies pixel rounding without
    bound, and a round trip cannot be more exact than the pixel it passes through."""
    floor = np.zeros(len(uv))
    step = 2 * EPS * np.maximum(np.abs(uv).max(axis=1, initial=0.0), 1.0)
    for du in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        o, d, ok = (np.asarray(a) for a in cam.backproject_with_mask(uv + step[:, None] * np.array(du)))
        floor = np.fmax(floor, np.where(ok, _ray_distance(o, d, pts), np.nan))
    return floor


def check_camera(n=2000, seed=0):
    """project then backproject (round trip) on every camera x point family: the relative distance of the point
    from its back-projected ray (a Snell residual). Also backproject then project on a pixel grid: px."""
    rows = []
    for cname, cam in camera_families().items():
        fams = dict(point_families(n, seed))
        fams["on_or_next_to_port"] = _port_points(cam, max(n // 3, 1), seed)
        for fname, (pts, expect) in fams.items():
            try:
                uv, ok = (np.asarray(a) for a in cam.project_with_mask(pts))
                o, d, ok2 = (np.asarray(a) for a in cam.backproject_with_mask(uv))
            except Exception as err:  # noqa: BLE001 - an exception is the failure being counted
                rows.append(
                    result_row(
                        "project+backproject", f"{cname}/{fname}", len(pts), None, "", 0, 0, 1, repr(err)
                    )
                )
                continue
            nan = ~np.all(np.isfinite(uv), axis=1)
            disagree = int(np.sum(nan != ~ok))
            if expect is not None:
                disagree += int(np.sum(ok & ~expect))
            # points that project but cannot exist (outside the lens range etc.) are expected NaNs
            both = ok & ok2
            res = _ray_distance(o[both], d[both], pts[both]) if both.any() else np.zeros(0)
            floor = _pixel_rounding_floor(cam, uv[both], pts[both]) if both.any() else np.zeros(0)
            row = result_row(
                "project+backproject",
                f"{cname}/{fname}",
                len(pts),
                np.max(res, initial=0.0),
                "relative ray distance",
                np.sum(nan),
                np.sum(ok & ~ok2),
                disagree,
                f"{int(np.sum(ok))} valid",
            )
            # the error in units of what 2-ulp pixel rounding alone moves the ray (1e-300: an exact floor)
            row["max_error_over_pixel_rounding"] = float(np.max(res / np.fmax(floor, 1e-300), initial=0.0))
            rows.append(row)
        # backproject then project on a pixel grid covering the image
        u, v = np.meshgrid(np.linspace(0, 1279, 41), np.linspace(0, 959, 31))
        pix = np.c_[u.ravel(), v.ravel()]
        o, d, ok = (np.asarray(a) for a in cam.backproject_with_mask(pix))
        X = o + 2.0 * d
        uv2, ok3 = (np.asarray(a) for a in cam.project_with_mask(X[ok]))
        err = np.linalg.norm(uv2 - pix[ok], axis=1)
        rows.append(
            result_row(
                "backproject+project",
                f"{cname}/pixel_grid",
                len(pix),
                np.max(err, initial=0.0),
                "px",
                np.sum(~ok),
                np.sum(~ok3),
                int(np.sum(np.isnan(o).any(axis=1) != ~ok)),
            )
        )
    return rows


def check_triangulate(n=500, seed=0):
    """Triangulation of noiseless pixels against the truth, relative 3D error, near (0.2-0.5 m) to far (1 km)."""
    from flatport import data_synth, reconstruct

    rig = data_synth.stereo_rig()
    rows = []
    for name, depth in (
        ("near_0.2-0.5m", (0.2, 0.5)),
        ("typical_0.5-8m", (0.5, 8.0)),
        ("far_100-1000m", (100.0, 1000.0)),
    ):
        sp = data_synth.stereo_scene_points(rig, n, depth=depth, seed=seed, noise_px=0.0)
        for method in ("midpoint", "refined"):
            try:
                res = reconstruct.triangulate(rig, sp.true_pixels_left, sp.true_pixels_right, method=method)
            except Exception as err:  # noqa: BLE001
                rows.append(result_row(f"triangulate/{method}", name, n, None, "", 0, 0, 1, repr(err)))
                continue
            X, ok = np.asarray(res.points), np.asarray(res.valid)
            rel = np.linalg.norm(X - sp.points_left, axis=1) / np.linalg.norm(sp.points_left, axis=1)
            nan = ~np.all(np.isfinite(X), axis=1)
            rows.append(
                result_row(
                    f"triangulate/{method}",
                    name,
                    n,
                    np.nanmax(rel),
                    "relative 3D error",
                    0,
                    np.sum(nan),
                    int(np.sum(nan != ~ok)),
                )
            )
    # parallel rays and pixels outside the lens range: NaN + mask, no exception
    bad_l = np.array([[np.nan, 10.0], [1e7, 1e7], [639.5, 479.5]])
    bad_r = np.array([[10.0, 10.0], [1e7, 1e7], [639.5, 479.5]])
    try:
        res = reconstruct.triangulate(rig, bad_l, bad_r, method="refined")
        ok = np.asarray(res.valid)
        nan = ~np.all(np.isfinite(np.asarray(res.points)), axis=1)
        rows.append(
            result_row(
                "triangulate/refined",
                "non-finite_and_out_of_range_pixels",
                3,
                None,
                "",
                np.sum(nan),
                0,
                int(np.sum(nan != ~ok)) + int(ok[:2].any()),
                "rows 0-1 must be NaN",
            )
        )
    except Exception as err:  # noqa: BLE001
        rows.append(
            result_row(
                "triangulate/refined", "non-finite_and_out_of_range_pixels", 3, None, "", 0, 0, 1, repr(err)
            )
        )
    return rows


def check_refractor(n=2000, seed=0):
    """refractor_inverse(refractor(X)) = X, relative error, on every camera port x point family.

    Each row also gives the error over the inverse's own estimate (`reconstruct.refractor_inverse_error`: what
    rounding of the apparent point alone costs), the rows the inverse flags as undetermined (estimate above its
    max_rel_error: NaN by design, counted in nan_expected), and the backward error."""
    from flatport import reconstruct

    rows = []
    for cname, cam in camera_families().items():
        port = cam.port
        for fname, (pts, _) in point_families(n, seed).items():
            for label, b in (("plane", None), ("baseline_x", np.array([1.0, 0.0, 0.0]))):
                try:
                    A = np.asarray(reconstruct.refractor(pts, port, b))
                    ok = np.all(np.isfinite(A), axis=1)
                    X = np.asarray(reconstruct.refractor_inverse(A[ok], port, b))
                    est = np.asarray(reconstruct.refractor_inverse_error(A[ok], port, b))
                    ok2 = np.all(np.isfinite(X), axis=1)
                except Exception as err:  # noqa: BLE001
                    rows.append(
                        result_row(f"refractor/{label}", f"{cname}/{fname}", n, None, "", 0, 0, 1, repr(err))
                    )
                    continue
                nan = ~np.all(np.isfinite(A), axis=1)
                flagged = ~ok2 & (est > reconstruct.MAX_INVERSE_REL_ERROR)
                rel = np.linalg.norm(X - pts[ok], axis=1) / np.linalg.norm(pts[ok], axis=1)
                # backward error: how far the refractor image of the returned point is from the apparent
                # point it came from (small for a backward-stable inverse, however ill-conditioned).
                A2 = np.asarray(reconstruct.refractor(X[ok2], port, b))
                back = np.linalg.norm(A2 - A[ok][ok2], axis=1) / np.linalg.norm(A[ok][ok2], axis=1)
                row = result_row(
                    f"refractor/{label}",
                    f"{cname}/{fname}",
                    n,
                    np.nanmax(rel, initial=0.0),
                    "relative round trip",
                    np.sum(nan) + np.sum(flagged),
                    np.sum(~ok2 & ~flagged),
                    0,
                )
                row["max_error_over_estimate"] = float(
                    np.nanmax(rel[ok2] / np.fmax(est[ok2], EPS), initial=0.0)
                )
                row["flagged_undetermined"] = int(np.sum(flagged))
                row["max_backward_error"] = float(np.nanmax(back, initial=0.0))
                rows.append(row)
    return rows


# ------------------------------------------------------------------ the step-count rule (flatport/_tolerance)


def scene_points(n, seed=0, depth=(0.3, 5.0)):
    """(n, 3) points at depth z in `depth` [m] seen inside the image by the typical camera (camera frame)."""
    cam = flatport.RefractiveCamera(K, RULE_DIST, tilted_port())
    rng = np.random.default_rng(seed)
    pix = rng.uniform([0, 0], [RULE_SIZE[0] - 1, RULE_SIZE[1] - 1], (n, 2))
    o, d, ok = (np.asarray(a) for a in cam.backproject_with_mask(pix))
    z = rng.uniform(*depth, n)
    s = (z - o[:, 2]) / d[:, 2]
    return (o + s[:, None] * d)[ok], pix[ok]


def rule_check(n=100_000, seed=7, log=print):
    """choose_iterations against a fresh sample (seed not used for the table): per tolerance and angle class,
    the chosen step count, the measured worst error with it and with one step fewer, and whether it is the
    cheapest count meeting the tolerance."""
    fams = stress_families(n=n, seed=seed)
    cols = ("e", "r", "sx", "sy")
    errs, angles = {k: [] for k in range(1, 7)}, []  # step counts the public call accepts (1..)
    for f in fams.values():
        a = [f[c] for c in cols]
        y8, u8 = (np.asarray(x) for x in flatport.refrax_2d_yu(*a, iterations=8))
        with np.errstate(all="ignore"):
            ang = np.where(
                f["r"] >= 1,
                np.degrees(np.arctan2(np.abs(y8), f["e"])),
                np.degrees(np.arctan2(np.abs(u8), np.abs(f["sx"]))),
            )
        angles.append(ang)
        for k in errs:
            y, u = (np.asarray(x) for x in flatport.refrax_2d_yu(*a, iterations=k))
            with np.errstate(all="ignore"):
                e = np.fmax(np.abs(y - y8) / np.abs(y8), np.abs(u - u8) / np.abs(u8))
            errs[k].append(np.where((y8 == 0) | (u8 == 0), 0.0, np.nan_to_num(e, nan=0.0)))
    ang = np.concatenate(angles)
    errs = {k: np.concatenate(v) for k, v in errs.items()}
    rows = []
    for max_angle in (30.0, 45.0, 60.0, 80.0, 90.0):
        sel = ang <= max_angle
        worst = {k: float(np.max(v[sel], initial=0.0)) for k, v in errs.items()}
        for tol in (1e-1, 1e-2, 1e-3, 1e-6, 1e-9, 1e-12):
            k = flatport.choose_iterations(tol, max_angle)
            cheapest = min((j for j in worst if worst[j] <= max(tol, flatport.FLOAT64_FLOOR)), default=None)
            rows.append(
                {
                    "max_angle_deg": max_angle,
                    "tol_rel": tol,
                    "chosen_iterations": k,
                    "worst_err_chosen": worst[k],
                    "worst_err_one_fewer": worst[k - 1] if k > 1 else None,
                    "cheapest_meeting_tol": cheapest,
                    "meets": "yes" if worst[k] <= max(tol, flatport.FLOAT64_FLOOR) else "NO",
                }
            )
    n_cheapest = sum(r["chosen_iterations"] == r["cheapest_meeting_tol"] for r in rows)
    log(f"  rule: meets in {sum(r['meets'] == 'yes' for r in rows)}/{len(rows)}, cheapest in {n_cheapest}")
    return rows
