"""Stability on stiff and extreme cases (issue 5, item 4): the checks of flatport.data_synth.stability at full
size, and near-degenerate calibration."""

import numpy as np

from flatport.data_synth.stability import (
    check_camera,
    check_refractor,
    check_refrax,
    check_triangulate,
    result_row,
)


def check_calibration(quick=False):
    """Degenerate and near-degenerate calibration scenes: the documented ValueError, or errors vs truth."""
    from flatport import calib, data_synth
    from flatport.data_synth.calib_scenes import scene_bound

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
                result_row(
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
            rows.append(result_row("calibrate_housing", name, n_views, None, "", 0, 0, 1, repr(err)[:120]))
            continue
        p, q = res.port, sc.port
        err_d = abs(float(p.distance - q.distance)) / float(q.distance)
        held_ok = expect == "ValueError or d/r held" and bool({"distance", "ratio"} & set(res.held))
        bad = (expect.startswith("ValueError") and not held_ok) or not np.isfinite(err_d)
        row = result_row(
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
