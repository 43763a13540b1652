"""What the calibration results (`HousingResult`, `RigResult`, `StereoResult`) share: the verdict table, the
correlation of two parameters, and the JSON blocks of the fit's uncertainty and of its solver."""

from ._verdicts import verdict_table


class FitReport:
    """Mixin of the results above; needs the fields verdicts, warnings, corr_names, corr (and for the JSON
    blocks sigma_px, std, normal_std_deg, success, result, result_code, num_steps)."""

    def verdict_table(self):
        """Plain-text table: one row per parameter group (in a rig per port or camera and group, e.g.
        "left distance") with its verdict, then the warnings."""
        return verdict_table(self.verdicts, self.warnings)

    def correlation(self, a, b):
        """The correlation of parameters a and b (names as in corr_names)."""
        return float(self.corr[self.corr_names.index(a), self.corr_names.index(b)])

    def _uncertainty_dict(self):
        return dict(
            sigma_px=self.sigma_px,
            std=self.std,
            normal_std_deg=self.normal_std_deg,
            correlation=dict(names=list(self.corr_names), matrix=self.corr),
        )

    def _solver_dict(self):
        return dict(success=self.success, result=self.result, code=self.result_code, steps=self.num_steps)
