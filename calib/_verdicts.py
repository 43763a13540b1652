"""What the views say about each port parameter, and warnings for physically implausible estimates.

Verdict kinds:
  * determined: the value and its standard deviation;
  * at_bound: the estimate sits on its bound (d or a thickness at 0), or the bound lies inside the 95 %
    region; the value, the bound and the one-sided 95 % upper limit from the profile likelihood
    (`_profile`), e.g. "d < 6.0 mm";
  * not_determined: the views do not constrain it (a null direction of the information, or a std far above
    its value); it is held, at the value given;
  * held: held by the caller (`fix`, a given ratio), or by the model selection because the restricted model
    explains the views as well (BIC); also at the value given.
"""

import dataclasses

import numpy as np

from ._serial import jsonable

KINDS = ("determined", "at_bound", "not_determined", "held")
# Plausibility: water's ratio to air lies in [1.30, 1.36] (fresh to sea water, 0-30 C, visible light; with
# n_air = 1.0003); a layer more than this factor away from its nominal thickness is suspect.
WATER_RATIO_RANGE = (1.30, 1.36)
THICKNESS_FACTOR = 2.0


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One parameter group's verdict (see the module docstring). value: float, or a list (normal: unit
    vector; intrinsics: [fx, fy, cx, cy]); std: float (normal: angular [deg]) or None; bound, limit: floats for
    at_bound (limit inf: the profile never excluded larger values); reason: why, in words; source: "views", or
    "prior" when the value comes from the caller's prior rather than from the views (its posterior sigma
    within 10 % of the prior's, `_priors.FROM_PRIOR_RTOL`)."""

    parameter: str
    kind: str
    value: object
    std: float | None = None
    bound: float | None = None
    limit: float | None = None
    reason: str = ""
    source: str = "views"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")

    def text(self):
        """One line: e.g. 'd = 20.3 ± 4.1 mm', 'd < 6.0 mm (95 %, at the bound 0)', 'r = 1.333 (held)'."""
        sym, unit, scale = _symbol(self.parameter)
        if self.kind == "determined":
            text = f"{sym} = {_fmt_value(self.parameter, self.value)} ± {_fmt_std(self.parameter, self.std)}"
            return text + (" (from its prior: the views add little)" if self.source == "prior" else "")
        if self.kind == "at_bound":
            lim = (
                "no upper limit" if not np.isfinite(self.limit) else f"{sym} < {self.limit * scale:.3g}{unit}"
            )
            return (
                f"{lim} (95 %, one-sided; estimate {_fmt_value(self.parameter, self.value)}, bound "
                f"{self.bound * scale:.3g}{unit})"
            )
        return (
            f"{sym} = {_fmt_value(self.parameter, self.value)} ({self.kind.replace('_', ' ')}: {self.reason})"
        )

    def to_dict(self):
        """JSON-ready {parameter, verdict (the kind), value, std, bound, limit, reason, text} (inf and NaN as
        None, numpy values as Python numbers)."""
        d = {("verdict" if k == "kind" else k): v for k, v in dataclasses.asdict(self).items()}
        return jsonable(dict(d, text=self.text()))


def _symbol(parameter):
    if parameter == "distance":
        return "d", " mm", 1e3
    if parameter.startswith("thickness"):
        return f"layer {parameter[len('thickness') :]} thickness", " mm", 1e3
    if parameter == "ratio":
        return "r", "", 1.0
    if parameter == "normal":
        return "normal", "", 1.0
    return parameter, "", 1.0


def normal_tilt_azimuth_deg(normal):
    """(tilt from the optical axis, azimuth from +x toward +y) of a unit normal [deg]."""
    n = np.asarray(normal, np.float64)
    return float(np.degrees(np.arccos(np.clip(n[2], -1, 1)))), float(np.degrees(np.arctan2(n[1], n[0])))


def _fmt_value(parameter, value):
    if parameter == "normal":
        tilt, az = normal_tilt_azimuth_deg(value)
        return f"tilt {tilt:.3f} deg toward {az:.1f} deg"
    if parameter == "intrinsics":
        return "fx {:.2f}, fy {:.2f}, cx {:.2f}, cy {:.2f} px".format(*value)
    sym, unit, scale = _symbol(parameter)
    return f"{value * scale:.4g}{unit}"


def _fmt_std(parameter, std):
    if parameter == "normal":
        return f"{std:.3g} deg"
    if parameter == "intrinsics":
        return f"{std:.3g} (relative)"
    _, unit, scale = _symbol(parameter)
    return f"{std * scale:.2g}{unit}"


def plausibility_warnings(values, nominal_thicknesses, nominal_ratio, estimated):
    """Warnings (list of str) for estimates no real housing has.

    Args:
        values: dict of natural values ("ratio", "thickness<i>", ...); nominal_thicknesses: (L,) the
            caller's layer thicknesses [m]; nominal_ratio: the ratio's nominal value; estimated: the groups the
            fit estimated (free or at a bound), only those are checked.
    """
    out = []
    lo, hi = WATER_RATIO_RANGE
    r = values.get("ratio")
    if "ratio" in estimated and r is not None and lo <= nominal_ratio <= hi and not lo <= r <= hi:
        out.append(
            f"r = {r:.4f} is outside [{lo}, {hi}], the range of water against air: check the in-air intrinsics "
            "(a focal length error shifts r), the layers, or give --ratio"
        )
    for i, t0 in enumerate(nominal_thicknesses):
        key = f"thickness{i}"
        t = values.get(key)
        if (
            key in estimated
            and t is not None
            and t0 > 0
            and not t0 / THICKNESS_FACTOR <= t <= t0 * THICKNESS_FACTOR
        ):
            out.append(
                f"layer {i} is {t * 1e3:.3g} mm thick, more than {THICKNESS_FACTOR:g}x away from its nominal "
                f"{t0 * 1e3:.3g} mm: the views probably do not separate it from d; hold it (fix thickness{i}) "
                "at the manufacturer's value"
            )
    return out


def verdict_table(verdicts, warnings=()):
    """Plain-text table of the verdicts (one row per parameter) and the warnings below it. verdicts:
    {group: Verdict}, or a rig's {port: {group: Verdict}} (rows "<port> <group>", e.g. "cam1 distance")."""
    rows = [("parameter", "verdict", "what the views say")]
    for key, v in verdicts.items():
        labelled = [(f"{key} {u.parameter}", u) for u in v.values()] if isinstance(v, dict) else [(key, v)]
        rows += [(name, u.kind.replace("_", " "), u.text()) for name, u in labelled]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    lines.insert(1, "-" * (w0 + w1 + 4 + max(len(r[2]) for r in rows)))
    lines += [f"warning: {w}" for w in warnings]
    return "\n".join(lines)
