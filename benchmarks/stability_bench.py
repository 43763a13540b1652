"""Stability on stiff and extreme cases (issue 5, item 4): every public entry point on r -> 1, r < 1, grazing and
near-critical rays, points on or next to the port, very far points, tiny d, and near-degenerate calibration.

Each check returns rows: entry point, family, points, max error against a reference (its unit in `error`),
NaN rows where a result exists (`nan_unexpected`), rows correctly NaN + mask False where none exists
(`nan_expected`), mask/NaN disagreements and exceptions (`failures`). References: the 50-digit mpmath refrax
for refrax_2d; the round trip (Snell residual) for project/backproject; the truth for triangulate; the inverse
for the refractor; the truth (and the documented ValueError) for calibration.
"""

import numpy as np

import flatport
from flatport.data_synth.refrax_reference import reference_refrax, relative_error
from flatport.data_synth.stress import stress_families

K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
K_WIDE = np.array([[300.0, 0.0, 639.5], [0.0, 300.0, 479.5], [0.0, 0.0, 1.0]])  # 130 deg across
EPS = 2.0**-52


def _row(entry, family, n, err, unit, expected_nan=0, unexpected_nan=0, failures=0, note=""):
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
            _row(
                "refrax_2d", name, n, np.max(e, initial=0.0), "kappa*eps", np.sum(bad & ~ok), np.sum(bad & ok)
            )
        )
    return rows


def _port(ratio=1.333, d=0.05, tilt_deg=1.0):
    a = np.radians(tilt_deg)
    return flatport.FlatPort([np.sin(a), 0.0, np.cos(a)], d, ratio)


def camera_families():
    """name -> (camera, description): ports and lenses at the edges of the model."""
    return {
        "typical": flatport.RefractiveCamera(K, np.zeros(5), _port()),
        "r_exactly_one": flatport.RefractiveCamera(K, np.zeros(5), _port(1.0)),
        "r_1_plus_1e-12": flatport.RefractiveCamera(K, np.zeros(5), _port(1.0 + 1e-12)),
        "r_1_minus_1e-9": flatport.RefractiveCamera(K, np.zeros(5), _port(1.0 - 1e-9)),
        "r_below_one_0.75": flatport.RefractiveCamera(K, np.zeros(5), _port(0.75)),
        "tiny_d_1e-9": flatport.RefractiveCamera(K, np.zeros(5), _port(d=1e-9)),
        "wide_lens_grazing": flatport.RefractiveCamera(K_WIDE, np.zeros(5), _port(tilt_deg=20.0)),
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
    base = cam.port.far_distance * nrm + xy[:, :1] * a + xy[:, 1:] * b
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
                    _row("project+backproject", f"{cname}/{fname}", len(pts), None, "", 0, 0, 1, repr(err))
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
            row = _row(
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
            _row(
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
                rows.append(_row(f"triangulate/{method}", name, n, None, "", 0, 0, 1, repr(err)))
                continue
            X, ok = np.asarray(res.points), np.asarray(res.valid)
            rel = np.linalg.norm(X - sp.points_left, axis=1) / np.linalg.norm(sp.points_left, axis=1)
            nan = ~np.all(np.isfinite(X), axis=1)
            rows.append(
                _row(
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
            _row(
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
            _row("triangulate/refined", "non-finite_and_out_of_range_pixels", 3, None, "", 0, 0, 1, repr(err))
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
                        _row(f"refractor/{label}", f"{cname}/{fname}", n, None, "", 0, 0, 1, repr(err))
                    )
                    continue
                nan = ~np.all(np.isfinite(A), axis=1)
                flagged = ~ok2 & (est > reconstruct.MAX_INVERSE_REL_ERROR)
                rel = np.linalg.norm(X - pts[ok], axis=1) / np.linalg.norm(pts[ok], axis=1)
                # backward error: how far the refractor image of the returned point is from the apparent
                # point it came from (small for a backward-stable inverse, however ill-conditioned).
                A2 = np.asarray(reconstruct.refractor(X[ok2], port, b))
                back = np.linalg.norm(A2 - A[ok][ok2], axis=1) / np.linalg.norm(A[ok][ok2], axis=1)
                row = _row(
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


def check_calibration(quick=False):
    """Degenerate and near-degenerate calibration scenes: the documented ValueError, or errors vs truth."""
    from flatport import calib, data_synth

    from .calib_bench import scene_bound

    cases = [
        ("all_views_parallel_to_port", dict(n_views=8, fronto_parallel=True), "ValueError or d/r held"),
        ("one_view", dict(n_views=1), "ValueError expected"),
        (
            "board_filling_image",
            dict(n_views=6 if quick else 10, distance=(0.35, 0.45), whole_board_in_view=False),
            "should succeed",
        ),
    ]
    rows = []
    for name, kw, expect in cases:
        n_views = kw.pop("n_views")
        try:
            sc = data_synth.typical_scene(1, n_views, **kw)
            if name == "all_views_parallel_to_port":
                # exactly parallel boards: the scene generator tilts up to 10 deg; make them all face the port
                sc = _parallel(sc)
            res = calib.calibrate_housing(sc.object_points, sc.image_points, sc.K, sc.dist, select=True)
        except ValueError as err:
            ok = expect.startswith("ValueError")
            rows.append(
                _row(
                    "calibrate_housing",
                    name,
                    n_views,
                    None,
                    "",
                    0,
                    0,
                    0 if ok else 1,
                    f"ValueError: {str(err)[:90]}",
                )
            )
            continue
        except Exception as err:  # noqa: BLE001
            rows.append(_row("calibrate_housing", name, n_views, None, "", 0, 0, 1, repr(err)[:120]))
            continue
        p, q = res.port, sc.port
        err_d = abs(float(p.distance - q.distance)) / float(q.distance)
        held_ok = expect == "ValueError or d/r held" and bool({"distance", "ratio"} & set(res.held))
        bad = (expect.startswith("ValueError") and not held_ok) or not np.isfinite(err_d)
        row = _row(
            "calibrate_housing",
            name,
            n_views,
            err_d,
            "relative d error",
            0,
            0,
            int(bad),
            f"rms {res.rms:.3g} px, held {sorted(res.held)}",
        )
        if "distance" not in res.held:
            # is the error what these views allow? the bound at the truth, with the groups the fit estimated
            free = tuple(g for g in ("normal", "distance", "ratio") if g not in res.held)
            crb = scene_bound(sc, free=free)
            row["d_error_over_bound"] = abs(float(p.distance - q.distance)) / float(crb.std["distance"])
        rows.append(row)
    return rows


def _parallel(sc):
    """The same scene with every board rotated to face the camera along the port normal (no tilt)."""
    import dataclasses

    obj = sc.object_points[0]
    cam = sc.camera
    centre = obj.mean(axis=0)
    poses, imgs = [], []
    for _, t in sc.poses:
        tv = np.asarray(t, float) + 0.0 * centre
        pts = obj + tv
        poses.append((np.zeros(3), tv))
        imgs.append(np.asarray(cam.project(pts)) + np.random.default_rng(0).normal(0, 0.2, (len(obj), 2)))
    return dataclasses.replace(sc, poses=poses, image_points=imgs, true_image_points=imgs)


def run_stability_bench(out_dir=None, quick=False):
    """All checks; rows (see the module docstring)."""
    n = 200 if quick else 1000
    rows = check_refrax(n)
    rows += check_camera(2000 if quick else 20000)
    rows += check_triangulate(200 if quick else 2000)
    rows += check_refractor(500 if quick else 5000)
    rows += check_calibration(quick)
    return rows
