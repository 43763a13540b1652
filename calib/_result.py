"""The result record of a housing calibration, with its JSON-ready dictionary."""

import dataclasses

import numpy as np

from ._report import FitReport
from ._serial import jsonable, port_to_dict


@dataclasses.dataclass
class HousingResult(FitReport):
    """Outcome of `calibrate_housing`.

    camera: the calibrated `RefractiveCamera` (port, K (refined if asked), dist); rvecs, tvecs: (V, 3)
    board-to-camera poses (OpenCV); rms: reprojection RMS [px] over all corners (inliers only if robust);
    per_view_rms: (V,) [px]; sigma_px: pixel noise estimated from the residuals; std: {name: std} of the free
    port parameters in natural units (distance, thickness [m]; ratio; normal_a/b the chart n ~ (a, b, 1)),
    normal_std_deg: angular std of the normal; corr_names, corr: their correlation matrix; held:
    {group: (value, reason)} of parameters held at nominal; determined: free groups; model_tests: the
    nested-model comparison; success/result/num_steps: the final solve (steps summed over all stages);
    inliers: list of (M_i,) bool masks (all True unless robust); timings [s] per stage; lens: the report of
    `refine_distortion` (which coefficients the views determine, and the couplings that limit them) or None;
    start: the multi-start's record (which start won, each start's cost and final d); verdicts: {group:
    Verdict} (determined / at_bound / not_determined / held, see `_verdicts`); warnings: implausible estimates.
    """

    camera: object
    rvecs: np.ndarray
    tvecs: np.ndarray
    rms: float
    per_view_rms: np.ndarray
    sigma_px: float
    std: dict
    normal_std_deg: float
    corr_names: tuple
    corr: np.ndarray
    held: dict
    determined: tuple
    model_tests: list
    success: bool
    result: str
    result_code: int
    num_steps: int
    inliers: list
    timings: dict
    uncertainty: object = dataclasses.field(repr=False, default=None)
    lens: dict | None = None  # `refine_distortion`'s report, when it ran
    start: dict = dataclasses.field(repr=False, default=None)  # the multi-start (`_rig_global.start_record`)
    verdicts: dict = dataclasses.field(default_factory=dict)  # group -> `_verdicts.Verdict`
    warnings: list = dataclasses.field(default_factory=list)  # physically implausible estimates

    @property
    def port(self):
        return self.camera.port

    @property
    def K(self):
        return np.asarray(self.camera.K)

    def to_dict(self) -> dict:
        return jsonable(
            dict(
                port=port_to_dict(self.port),
                K=self.K,
                dist=np.asarray(self.camera.dist),
                rvecs=self.rvecs,
                tvecs=self.tvecs,
                rms_px=self.rms,
                per_view_rms_px=self.per_view_rms,
                **self._uncertainty_dict(),
                held={k: dict(value=v[0], reason=v[1]) for k, v in self.held.items()},
                determined=list(self.determined),
                model_tests=self.model_tests,
                solver=self._solver_dict(),
                n_outliers=int(sum(int((~m).sum()) for m in self.inliers)),
                timings_s=self.timings,
                start=self.start,
                verdicts={k: v.to_dict() for k, v in self.verdicts.items()},
                warnings=list(self.warnings),
                **({} if self.lens is None else dict(lens=self.lens)),
            )
        )
