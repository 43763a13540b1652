"""The one result record of a calibration over C cameras (a housing is C = 1): what `HousingResult` and
`RigResult` (and `StereoResult` through it) report of the final fit, computed once from the problem, the fit,
its residuals and its uncertainty. Each result adds its own view of the cameras, ports and groups.

Residual norms are per camera, frame and corner (C, V, M) [px], 0 where a camera did not see a corner; the
inlier mask (C, V, M) is the corners the final fit used (every seen corner unless robust).
"""

from typing import NamedTuple

import numpy as np


class FitRecord(NamedTuple):
    """The final fit's report: rms [px] over every inlier corner, rms_per_camera (C,) [px], per_view_rms
    (V, C) [px] (NaN where a camera saw nothing of a frame), sigma_px, the real frames' board poses rvecs,
    tvecs (V, 3) (board to the reference camera), the `Uncertainty` (std, corr_names, corr), the solver's
    outcome, timings, verdicts and warnings."""

    rms: float
    rms_per_camera: np.ndarray
    per_view_rms: np.ndarray
    sigma_px: float
    rvecs: np.ndarray
    tvecs: np.ndarray
    uncertainty: object
    success: bool
    result: str
    result_code: int
    num_steps: int
    timings: dict
    verdicts: dict
    warnings: list

    def shared_fields(self):
        """The fields `HousingResult` and `RigResult` share, by their names there."""
        unc = self.uncertainty
        return dict(
            rms=self.rms,
            sigma_px=self.sigma_px,
            std=dict(unc.std),
            corr_names=unc.names,
            corr=unc.corr,
            rvecs=self.rvecs,
            tvecs=self.tvecs,
            success=self.success,
            result=self.result,
            result_code=self.result_code,
            num_steps=self.num_steps,
            timings=self.timings,
            uncertainty=unc,
            verdicts=dict(self.verdicts),
            warnings=list(self.warnings),
        )


def fit_record(prob, fit, raw, inliers, sigma, unc, timings, verdicts, warnings):
    """`FitRecord` of the final fit of `prob`; raw, inliers: (C, V, M) residual norms [px] and inlier mask."""
    with np.errstate(invalid="ignore"):
        per_view = np.sqrt(np.sum(raw**2 * inliers, axis=2) / inliers.sum(axis=2)).T
    rvecs, tvecs = prob.poses(fit.params)
    return FitRecord(
        rms=float(np.sqrt(np.sum(raw[inliers] ** 2) / inliers.sum())),
        rms_per_camera=np.array([np.sqrt(np.mean(raw[c][inliers[c]] ** 2)) for c in range(len(raw))]),
        per_view_rms=per_view,
        sigma_px=float(sigma),
        rvecs=rvecs,
        tvecs=tvecs,
        uncertainty=unc,
        success=fit.success,
        result=fit.result_name,
        result_code=fit.code,
        num_steps=fit.steps,
        timings=timings,
        verdicts=verdicts,
        warnings=warnings,
    )
