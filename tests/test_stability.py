"""Stability on stiff and extreme cases (issue 5, item 4), reduced size: the families of
data_synth/stability.py (full size: `python -m benchmarks --only stability`). No NaN where a result exists, NaN + False mask where none does, errors within:

| quantity                                        | tolerance     | why                                          |
|-------------------------------------------------|---------------|----------------------------------------------|
| refrax_2d vs 50-digit reference                 | REFRAX_KAPPA_EPS (4) kappa*eps | measured <= 1.8 on every family |
| project->backproject, point-to-ray / range      | 4 x floor     | floor: how far a 2-ulp pixel change moves    |
|                                                 |               | the ray; measured <= 1.7 x on every family   |
|                                                 |               | (typical: 1e-15; grazing near the critical   |
|                                                 |               | angle, where back-projection amplifies pixel |
|                                                 |               | rounding: up to 2e-10); and absolutely 1e-9, |
|                                                 |               | 1e-4 for tiny d = 1e-9 m (measured 1.4e-8)   |
| backproject->project, pixel grid                | 1e-9 px       | measured <= 7e-13 px                         |
| triangulate noiseless, relative 3D error        | 1e-10         | measured <= 1.2e-12 at 1 km                  |
| refractor round trip, relative, over the        | 4             | the estimate (refractor_inverse_error) is    |
| inverse's own error estimate                    |               | what eps in the apparent point costs; the    |
|                                                 |               | forward adds a few ulps; bench: <= 3.3       |
| refractor round trip where the inverse returns  | 1e-9          | refractor(inverse(A)) vs A; measured 4e-11   |
| another depth (mixed baseline past ~74 deg):    |               |                                              |
| backward error                                  |               |                                              |
"""

import numpy as np
import pytest

from flatport.data_synth import stability as sb
from tests.tolerances import REFRAX_KAPPA_EPS

# Families where project and backproject are known to disagree (none now: r < 1 points on the port beyond the
# critical angle have no projection, and rays grazing by rounding leave at c = 0).
KNOWN_CAMERA = set()
KNOWN_REFRACTOR = (
    # documented: beyond ~74 deg in air a mixed baseline gives up to three depths; the inverse returns the
    # shallowest, so the round trip is not the identity there (20 deg port tilt, 130 deg lens)
    ("refractor/baseline_x", "wide_lens_grazing/"),
)


def test_refrax_2d_every_family():
    rows = sb.check_refrax(n=120, seed=3)
    assert len(rows) == 8
    for r in rows:
        assert r["failures"] == 0 and r["nan_unexpected"] == 0, r
        assert r["max_error"] <= REFRAX_KAPPA_EPS, r


@pytest.fixture(scope="module")
def camera_rows():
    return sb.check_camera(n=600, seed=1)


def test_camera_masks_agree_with_nan(camera_rows):
    for r in camera_rows:
        assert r["failures"] == 0, r  # a NaN row is exactly a False mask; no invalid point accepted


def test_camera_round_trip_errors(camera_rows):
    for r in camera_rows:
        if r["entry_point"] == "backproject+project":
            assert r["max_error"] <= 1e-9, r
        else:
            assert r["max_error_over_pixel_rounding"] <= 4.0, r
            # and absolutely: a 1e-9 m port next to metre-range points keeps ~1e-12 of the digits
            assert r["max_error"] <= (1e-4 if r["family"].startswith("tiny_d_1e-9/") else 1e-9), r


def test_camera_no_unexpected_nan(camera_rows):
    bad = [r for r in camera_rows if r["nan_unexpected"] and r["family"] not in KNOWN_CAMERA]
    assert not bad
    known = [r for r in camera_rows if r["family"] in KNOWN_CAMERA]
    if known and all(r["nan_unexpected"] == 0 for r in known):
        pytest.fail("known r < 1 on-port inconsistency is fixed: remove it from KNOWN_CAMERA")


def test_triangulate_truth_and_failures():
    rows = sb.check_triangulate(n=60, seed=2)
    for r in rows:
        assert r["failures"] == 0 and r["nan_unexpected"] == 0, r
        if r["max_error"] is not None:
            assert r["max_error"] <= 1e-10, r
    assert rows[-1]["nan_expected"] >= 2  # non-finite and out-of-range pixels give NaN rows, no exception


@pytest.mark.slow  # minutes of a loaded 2-core run: .ci/run runs it (make test's 10-minute budget)
def test_refractor_round_trip():
    rows = sb.check_refractor(n=150, seed=4)
    for r in rows:
        assert r["failures"] == 0, r
        if any(r["entry_point"] == e and r["family"].startswith(f) for e, f in KNOWN_REFRACTOR):
            # another depth with the same apparent point: it must still map forward to it
            assert r["max_backward_error"] <= 1e-9, r
            continue
        assert r["nan_unexpected"] == 0, r
        assert r["max_error_over_estimate"] <= 4.0, r
    # grazing rays behind a 1e-9 m port: the apparent point carries no depth (dt/dh ~ 1e-23), and says so
    tiny = next(
        r
        for r in rows
        if r["entry_point"] == "refractor/plane" and r["family"] == "tiny_d_1e-9/grazing_sideways"
    )
    assert tiny["flagged_undetermined"] > 0


def test_calibration_without_views_or_corners_is_a_documented_value_error():
    # one view is enough where its information fixes the model (issue 11; tests/test_robust_calib.py); none,
    # or a view of fewer corners than a pose needs, is refused naming what is missing
    from flatport import calib, data_synth

    sc = data_synth.typical_scene(1, 1)
    with pytest.raises(ValueError, match="no views given"):
        calib.calibrate_housing([], [], sc.K, sc.dist)
    with pytest.raises(ValueError, match="view 0: 1 corners, at least 6"):
        calib.calibrate_housing([sc.object_points[0][:1]], [sc.image_points[0][:1]], sc.K, sc.dist)


# ------------------------------------------------------------------ the step-count rule (flatport/_tolerance)


def test_choose_iterations_meets_tolerance_and_is_cheapest():

    rows = sb.rule_check(n=4000, seed=11, log=lambda _m: None)  # a seed not used for the table
    assert all(r["meets"] == "yes" for r in rows), [r for r in rows if r["meets"] != "yes"]
    # conservative by at most one step (the safety margin), and exactly the cheapest in most cases
    assert all(r["chosen_iterations"] - r["cheapest_meeting_tol"] <= 1 for r in rows)
    assert sum(r["chosen_iterations"] == r["cheapest_meeting_tol"] for r in rows) >= 0.8 * len(rows)


def test_iterations_for_camera_meets_pixel_tolerance():
    import flatport
    from flatport import _tolerance

    K, DIST, _port = sb.K, sb.RULE_DIST, sb.tilted_port
    pts, _ = sb.scene_points(3000, seed=5)
    ref = np.asarray(flatport.RefractiveCamera(K, DIST, _port(), iterations=8).project(pts))
    for tol in (0.5, 1e-3, 1e-8):
        k = _tolerance.iterations_for_camera(flatport.RefractiveCamera(K, DIST, _port()), tol, (1280, 960))
        uv = np.asarray(flatport.RefractiveCamera(K, DIST, _port(), iterations=k).project(pts))
        assert np.nanmax(np.linalg.norm(uv - ref, axis=1)) <= tol
    with pytest.raises(ValueError, match="tol_rel"):
        _tolerance.choose_iterations(0.0)
