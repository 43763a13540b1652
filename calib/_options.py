"""`CalibOptions`: the settings of a calibration call, their defaults defined here once for
`calibrate_housing`, `calibrate_rig` and `calibrate_stereo` (each takes the record as `options`, its fields
as keywords on top, and reads the fields it has: `READ_BY`).

The values are checked where each call reads them (`_problem.check_ratios`, `check_positive`, the `fix`
parsers, the layer checks), with the messages those calls have always given.
"""

import dataclasses

from flatport import checks

NOMINAL_RATIO = 1.333  # sea or fresh water behind air


@dataclasses.dataclass(frozen=True)
class CalibOptions:
    """How a flat-port calibration is run: one record, its defaults defined here once. `calibrate_housing`,
    `calibrate_rig` and `calibrate_stereo` take it as `options` (None: these defaults) and its fields as
    keywords on top (`calibrate_housing(obj, img, K, dist, ratio=1.333)` is
    `calibrate_housing(obj, img, K, dist, CalibOptions(ratio=1.333))`). Each call reads the fields marked for
    it: [h] calibrate_housing, [r] calibrate_rig, [s] calibrate_stereo (for both cameras); another field as a
    keyword, or set away from its default in the record, is a TypeError there.

    ratio [h r s]: n_water / n_air if known (then held); None estimates it, starting from `nominal_ratio`.
    layers [h r]: ((thickness [m], ratio), ...) slabs between the first interface and the water, in order;
        the thicknesses are estimated starting from these values, the ratios held. calibrate_rig: the slabs of
        every port, or a dict camera name -> slabs for per-camera ports (calibrate_stereo takes
        layers_left / layers_right instead).
    fix [h r s]: groups held at their start values: "normal" (along the optical axis), "distance", "ratio",
        "thickness" or "thickness<i>", "intrinsics" (calibrate_housing); calibrate_rig: these for every port,
        or "<camera>:<group>" for one camera's port.
    robust [h r s]: down-weight and reject gross outliers (Huber IRLS + chi^2 rejection), over every camera.
    select [h r]: run the model selection (hold what the views do not determine); False keeps every free group.
    nominal_ratio [h r]: the ratio's start and nominal value when `ratio` is None.
    progress [h r s]: optional callable(str) told about each stage.
    refine_intrinsics [h r]: also estimate fx, fy, cx, cy (distortion held): True (all four), or a tuple of
        some of "fx", "fy", "cx", "cy"; calibrate_rig: every camera's, or a dict camera name -> either for
        each camera's own (the others held). Intrinsics belong to cameras, never to ports: behind a port
        group or a shared port too, each camera's are its own, named by the camera ("<camera>_k_fx" in std,
        verdicts[camera]["intrinsics"], "<camera>:intrinsics" in fix).
    nominal_distance [h r]: the port's distance as a datasheet gives it, a prior on d (`_priors`): a number
        x [m] is the Gaussian prior (x, NOMINAL_SD_REL * x), NOMINAL_SD_REL = 0.10; a pair is (mean, sd) [m];
        calibrate_rig: one for every port, or a dict port name -> either (calibrate_housing's port: "camera").
        Where the views leave d open it ends within its prior, its verdict saying "from its prior"; a d the
        views determine moves by sigma_views^2 / (sigma_views^2 + sd^2) of its distance from the mean (on the
        typical scene, sigma_views 9 % of d, that is 0.42: `_priors.NOMINAL_SD_REL`). Together with a
        `priors=` distance of the same port: a ValueError naming both.
    lm_tolerances [h r]: `LMTolerances` of the solver's stopping test (None: the measured defaults).
    """

    ratio: float | None = None
    layers: tuple | dict = ()
    fix: tuple = ()
    robust: bool = False
    select: bool = True
    nominal_ratio: float = NOMINAL_RATIO
    progress: object = None
    refine_intrinsics: bool | tuple | dict = False
    nominal_distance: float | tuple | dict | None = None
    lm_tolerances: object = None


_FIELDS = tuple(f.name for f in dataclasses.fields(CalibOptions))
# The fields each call reads (the record's docstring marks them).
READ_BY = {
    "calibrate_housing": _FIELDS,
    "calibrate_rig": _FIELDS,
    "calibrate_stereo": ("ratio", "fix", "robust", "progress"),
}


def _is_default(value, default):
    # `is` first: the defaults are None, bools, () and a float; a caller's array is never taken for one
    return value is default or (type(value) is type(default) and value == default)


def calib_options(options, overrides, where):
    """The `CalibOptions` of a call of `where` (a key of READ_BY): `options` (None: the defaults) with the
    keyword `overrides` put in (`checks.options`). TypeError for another type of `options`, for a keyword
    that is not a field `where` reads (naming it and the fields it reads), and for a record with such a field
    set away from its default (naming the field and the calls that read it)."""
    fields = READ_BY[where]
    unknown = [k for k in overrides if k not in fields]
    if unknown:
        raise TypeError(
            f"{where}() got an unexpected keyword argument {unknown[0]!r}; its options (CalibOptions) are: "
            + ", ".join(fields)
        )
    opt = checks.options(options, overrides, CalibOptions, where)
    default = CalibOptions()
    for name in _FIELDS:
        if name not in fields and not _is_default(getattr(opt, name), getattr(default, name)):
            readers = ", ".join(w for w, fs in READ_BY.items() if name in fs)
            raise TypeError(
                f"{where}() does not read CalibOptions.{name} (a setting of {readers}); leave it at its "
                f"default {getattr(default, name)!r}"
            )
    return opt
