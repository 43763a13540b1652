"""`refine_from_scene`: calibration of a stereo rig's ports from the scene itself, a refractive bundle
adjustment over the rig's own video, with no board.

Unknowns: the ports' groups (normal, distance, thickness<i> per camera; the water's ratio, one for both), the
rig's relative pose (held, or its rotation and baseline direction free; its length too on request), every
frame's rig pose (frame 0 held: the gauge) and the scene points (eliminated in each step: `_scene_schur`).
Scale comes from the held baseline, or with the baseline free from a known length the user gives (two tracks'
distance, a Gaussian term in the same least squares: `_scene_problem.length_rows`). Residuals are the exact reprojection through the ports with exact
Jacobians (`_scene_problem`). Outliers: Huber-weighted rounds, then a chi^2 rejection, then a plain least
squares over the inliers (from which sigma, covariance and verdicts come). A group the sequence does not
determine (an infinite or too large marginal std, `_model_select.UNDETERMINED`) is held at its start value
and the fit repeated; its verdict says so.

The profile rule (SceneOptions.profile, default on), as in the board calibration: each free scalar group
(distance, thickness<i>, the ratio) that the information matrix calls determined is refitted with it held at
estimate -/+ PROFILE_SIGMAS (2) sigma, every other unknown free and warm-started from the fit; delta chi^2 =
(SSR(held) - SSR(fit)) / sigma_px^2 on each side (a quadratic profile gives 4). The group is "determined" only
where both sides rise by at least PROFILE_RISE (2: the quadratic's 4 within a factor 2). A side that does not
rise makes it "not_determined" (the reason names the side; held and refitted like the others). A distance whose
lower point would fall below its floor is profiled one-sided (`_profile.profile_upper_limit` from the floor):
"determined" where the floor's delta is >= PROFILE_RISE too, else "at_bound" with its 95 % upper limit where
the profile rises above the estimate, else not determined. A group the information already calls not
determined is profiled at the fit where it was free (before it is held), with sigma a quarter of its
`UNDETERMINED` limit (so both points stay inside the parameter's range), for the record: a profile holding the
other undetermined groups at their values would measure their combination, not this group (the two ports' d:
their difference is determined where their common shift is not). The refits use the loose LM tolerances
(`LMTolerances.loose_*`; on the test sequence they gave the same deltas as the tight ones to the digits
printed). The points [(value, delta chi^2)] are each verdict's `profile` (in `to_dict`).
"""

import dataclasses
import time
from collections.abc import Mapping, Sequence

import numpy as np

import flatport

from ._model_select import UNDETERMINED
from ._params import (
    DISTANCE_FLOOR,
    PortParams,
    column_indices,
    distance_chart_slope,
    distance_from_chart,
    thickness_chart_slope,
)
from ._profile import ONE_SIDED_95_CHI2, profile_upper_limit
from ._report import FitReport
from ._residuals import lens_valid_s
from ._rig import Rig, StereoRig
from ._scene_obs import SceneObservations, check_observations, kabsch, pack
from ._scene_problem import (
    SceneArgs,
    SceneData,
    SceneParams,
    reduced_information,
    residuals,
    rig_rt_numpy,
    row_indices,
    solve,
)
from ._serial import camera_to_dict, jsonable
from ._solve import LMTolerances
from ._uncertainty import covariance
from ._verdicts import Verdict, plausibility_warnings

NAMES = ("left", "right")
DEFAULT_FREE = ("normal", "distance", "ratio")
# chi^2 with 2 dof at 99.9 %: an observation whose squared residual exceeds this many sigma^2 is an outlier
CHI2_2DOF_999 = 13.815510557964274
HUBER_K = 2.0  # Huber's threshold in sigmas for the robust rounds
MAX_ROUNDS = 3
OUTLIER_WARN_SHARE = 0.10
PRIOR_BUCKET = 8
# The order in which groups the sequence does not determine are held (one kind per refit): a slab's thickness
# and d trade against each other first; the ratio and the normals are refitted with them held.
HOLD_ORDER = ("thickness", "distance", "ratio", "normal")
# The profile (module docstring): points at estimate -/+ PROFILE_SIGMAS sigma; a side is "rising" where delta
# chi^2 >= PROFILE_RISE (a quadratic profile gives PROFILE_SIGMAS^2 = 4); a held group's sigma for its profile
# is HELD_PROFILE_FRACTION of its `UNDETERMINED` limit; the one-sided limit searched up to estimate +
# FLOOR_PROFILE_MAX_SIGMAS sigma.
PROFILE_SIGMAS = 2.0
PROFILE_RISE = 2.0
HELD_PROFILE_FRACTION = 0.25
FLOOR_PROFILE_MAX_SIGMAS = 50.0


@dataclasses.dataclass(frozen=True)
class SceneVerdict(Verdict):
    """A `Verdict` with its profile: ((value, delta chi^2), ...) in the group's natural units, () where
    none was computed (the normal, a group held by the caller, SceneOptions.profile off)."""

    profile: tuple = ()


@dataclasses.dataclass(frozen=True)
class SceneOptions:
    """Settings of `refine_from_scene`. robust: Huber rounds and the chi^2 rejection (False: plain least
    squares over every observation); max_rounds: of the robust loop; hold_undetermined: hold a group the
    sequence does not determine at its start value and refit; lm_tolerances: `LMTolerances` (rtol, atol
    used); progress: optional callable(str) told about each round; profile: the verdicts' profile rule
    (module docstring; False: the information matrix only, 2-4 refits fewer per free scalar group)."""

    robust: bool = True
    max_rounds: int = MAX_ROUNDS
    hold_undetermined: bool = True
    lm_tolerances: object = None
    progress: object = None
    profile: bool = True


@dataclasses.dataclass
class SceneResult(FitReport):
    """Outcome of `refine_from_scene`.

    rig: the refined `StereoRig` (save it with `.save`; `to_dict()["rig"]` is the document); start_rig: the
    rig it started from; cameras: name -> refined camera; rms [px] over the inlier observations,
    rms_per_camera; sigma_px: the pixel noise estimated from them; std: name -> marginal std (natural units:
    "<camera>_distance" [m], "<camera>_thickness<i>" [m], "ratio", "<camera>_normal_a/b", "rig_rvec0..2"
    [rad], "rig_dir_a/b" [m, the right camera's sideways shift], "baseline" [m]), marginal over the poses and
    points; normal_std_deg: camera -> angular std of its port normal; corr_names, corr: correlations;
    verdicts: "left"/"right" -> {group: `SceneVerdict`}, "water" -> {"ratio": SceneVerdict} (a `Verdict` with
    its profile points, module docstring); warnings; free: the
    groups estimated; poses (V, 6): ref_from_world per frame; points (P, 3) in the world (left camera at
    frame 0), row p the track track_ids[p]; inliers (N,) bool and residuals_px (N, 2) in the caller's row
    order (NaN where the projection fails), observation_camera (N,) their cameras; success, result, result_code, num_steps, rounds; timings [s]."""

    rig: StereoRig
    start_rig: StereoRig
    cameras: dict
    rms: float
    rms_per_camera: dict
    sigma_px: float
    std: dict
    normal_std_deg: dict
    corr_names: tuple
    corr: np.ndarray
    verdicts: dict
    warnings: list
    free: tuple
    poses: np.ndarray
    points: np.ndarray
    track_ids: np.ndarray
    inliers: np.ndarray
    residuals_px: np.ndarray
    success: bool
    result: str
    result_code: int
    num_steps: int
    rounds: int
    timings: dict
    uncertainty: object = dataclasses.field(repr=False, default=None)
    observation_camera: np.ndarray = dataclasses.field(repr=False, default=None)  # (N,) each row's camera

    def to_dict(self) -> dict:
        return jsonable(
            dict(
                rig=self.rig.to_dict(),
                start_rig=self.start_rig.to_dict(),
                cameras={n: camera_to_dict(c) for n, c in self.cameras.items()},
                rms_px=self.rms,
                rms_per_camera_px=self.rms_per_camera,
                **self._uncertainty_dict(),
                free=list(self.free),
                verdicts={p: {g: v.to_dict() for g, v in vs.items()} for p, vs in self.verdicts.items()},
                warnings=list(self.warnings),
                n_frames=len(self.poses),
                n_tracks=len(self.points),
                n_observations=len(self.inliers),
                n_outliers=int((~self.inliers).sum()),
                poses=self.poses,
                solver=dict(self._solver_dict(), rounds=self.rounds),
                timings_s=self.timings,
            )
        )


# ------------------------------------------------------------------------------------------ inputs


def _stereo(rig):
    if isinstance(rig, StereoRig):
        return rig
    if isinstance(rig, Rig) and rig.n_cameras == 2:
        return rig.pair(0, 1)
    if hasattr(rig, "stereo_rig") and hasattr(rig, "names") and len(rig.names) == 2:  # a RigResult
        return rig.stereo_rig(*rig.names)
    raise ValueError(
        "rig must be a calib.StereoRig (or a 2-camera calib.Rig / RigResult), e.g. StereoRig.load(path)"
    )


def _parse_free(free, n_layers):
    """{camera: set of port groups}, whether the ratio, the rig and the baseline are free."""
    if free is ...:
        free = DEFAULT_FREE
    if isinstance(free, str):
        free = (free,)
    per = {0: set(), 1: set()}
    flags = dict(ratio=False, rig=False, baseline=False)
    for item in free:
        if not isinstance(item, str):
            raise ValueError(f"free: give group names (strings), got {item!r}")
        cam, _, group = item.rpartition(":")
        if group in flags and not cam:
            flags[group] = True
            continue
        if cam and cam not in NAMES:
            raise ValueError(f"free: {item!r} names camera {cam!r}; use left:<group> or right:<group>")
        cams = (NAMES.index(cam),) if cam else (0, 1)
        for c in cams:
            names = ["normal", "distance"] + [f"thickness{i}" for i in range(n_layers[c])]
            if group == "thickness":
                per[c].update(names[2:])
            elif group in names:
                per[c].add(group)
            else:
                raise ValueError(
                    f"free: unknown group {item!r}; use normal, distance, thickness<i> (the port has "
                    f"{n_layers[c]} layers), ratio, rig, baseline, or <camera>:<group>"
                )
    return per, flags


def _prior_list(priors, rig):
    """[(camera, group, mean, sd)] from {camera name: {group: (mean, sd)}} or a `RigResult` (each port's value
    and std from the board calibration, the ratio as the water's)."""
    if priors is None:
        return []
    out = []
    if hasattr(priors, "std") and hasattr(priors, "cameras") and hasattr(priors, "names"):
        res = priors
        for c, name in enumerate(res.names[:2]):
            port = res.cameras[name].port
            pre = "" if getattr(res, "shared_port", False) else f"{name}_"
            for key, value in [("distance", float(port.distance)), ("ratio", float(port.ratio))] + [
                (f"thickness{i}", float(t)) for i, t in enumerate(np.asarray(port.thicknesses))
            ]:
                sd = res.std.get(pre + key)
                if sd is not None and np.isfinite(sd) and sd > 0 and not (key == "ratio" and c > 0):
                    out.append((c, key, value, float(sd)))
        return out
    if not isinstance(priors, dict):
        raise ValueError("priors must be a RigResult or a dict {camera: {group: (mean, sd)}}")
    for cam, groups in priors.items():
        if cam not in NAMES:
            raise ValueError(f"priors names camera {cam!r}; use 'left' or 'right'")
        for group, value in dict(groups).items():
            try:
                mean, sd = (float(x) for x in value)
            except (TypeError, ValueError):
                raise ValueError(
                    f"priors[{cam!r}][{group!r}] must be a (mean, sd) pair, got {value!r}"
                ) from None
            if not (np.isfinite(mean) and np.isfinite(sd) and sd > 0 and mean > 0):
                raise ValueError(f"priors[{cam!r}][{group!r}] = ({mean}, {sd}): need mean > 0 and sd > 0")
            if group not in ("distance", "ratio") and not (
                group.startswith("thickness") and group[9:].isdigit()
            ):
                raise ValueError(
                    f"priors[{cam!r}]: unknown group {group!r}; use distance, ratio, thickness<i>"
                )
            out.append((NAMES.index(cam), group, mean, sd))
    return out


# ------------------------------------------------------------------------------------------ the start


def _rays(rig, camera, pixels):
    """Rays (origins, unit directions, valid) of pixels of one camera, in the left camera's frame."""
    o, d, ok = (np.asarray(a) for a in rig.cameras[camera].backproject_with_mask(pixels))
    if camera == 1:
        R, t = rig.R, rig.t
        o, d = (o - t) @ R, d @ R
    d = d / np.linalg.norm(np.where(ok[:, None], d, 1.0), axis=1, keepdims=True)
    return o, d, ok & np.all(np.isfinite(o), axis=1) & np.all(np.isfinite(d), axis=1)


def _midpoints(o, d, seg, n):
    """(n, 3) points closest to the rays of each segment in the least-squares sense, and (n,) whether the
    rays determine them (two or more, not parallel)."""
    M = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    A = np.zeros((n, 3, 3))
    b = np.zeros((n, 3))
    np.add.at(A, seg, M)
    np.add.at(b, seg, np.einsum("nij,nj->ni", M, o))
    ok = np.linalg.cond(A) < 1e8
    X = np.zeros((n, 3))
    X[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    return X, ok


def _start(rig, frame, camera, point, pixels, V, P):
    """Start poses (V, 6) and points (P, 3): each frame's tracks triangulated in it (both cameras' rays),
    frames chained by absolute orientation on shared tracks, then every track from all its rays."""
    o = np.zeros((len(frame), 3))
    d = np.zeros((len(frame), 3))
    ok = np.zeros(len(frame), bool)
    for c in (0, 1):
        i = camera == c
        o[i], d[i], ok[i] = _rays(rig, c, pixels[i])
    key = frame * P + point
    local, has = _midpoints(o[ok], d[ok], key[ok], V * P)
    local, has = local.reshape(V, P, 3), has.reshape(V, P)
    has &= local[..., 2] > 0
    world = np.full((P, 3), np.nan)
    world[has[0]] = local[0, has[0]]
    poses = np.zeros((V, 6))
    for v in range(1, V):
        common = has[v] & np.isfinite(world[:, 0])
        if common.sum() < 3:
            raise ValueError(
                f"observations: frame {v} shares {int(common.sum())} tracks seen by both cameras with the "
                "frames before it; at least 3 are needed to place it (track features across frames)"
            )
        src, dst = world[common], local[v, common]
        R, t = kabsch(src, dst)
        for _ in range(2):  # trim gross mismatches (outliers, bad matches)
            e = np.linalg.norm(src @ R.T + t - dst, axis=1)
            keep = e <= 3.0 * np.median(e) + 1e-12
            if keep.sum() >= 3:
                R, t = kabsch(src[keep], dst[keep])
        poses[v, :3] = flatport.rvecs_from_rotations(R)[0]
        poses[v, 3:] = t
        new = has[v] & ~np.isfinite(world[:, 0])
        world[new] = (local[v, new] - t) @ R
    Rs = flatport.rotations_from_rvecs(poses[:, :3])
    ow = np.einsum("nji,nj->ni", Rs[frame], o - poses[frame, 3:])
    dw = np.einsum("nji,nj->ni", Rs[frame], d)
    X, good = _midpoints(ow[ok], dw[ok], point[ok], P)
    X = np.where(good[:, None], X, np.nan_to_num(world))
    return poses, X


# ------------------------------------------------------------------------------------------ the call


def refine_from_scene(
    rig: StereoRig,
    observations: SceneObservations,
    options: SceneOptions | None = None,
    *,
    free: Sequence[str] = ...,
    priors: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
    known_length: tuple[int, int, float, float] | None = None,
) -> SceneResult:
    """Refine a stereo rig's ports (and optionally its relative pose) from tracks of a static scene.

    Args:
        rig: the start: a `calib.StereoRig` (x_right = R x_left + t), e.g. the board calibration or the
            housing's nominal specs (d and glass from the datasheet, normal along the axis, r = 1.333).
        observations: `calib.SceneObservations` (frame, camera 0/1, track id, pixel) of a synchronised
            sequence; every track seen at least twice, every frame sharing >= 3 stereo tracks with the frames
            before it.
        options: `SceneOptions` (None: the defaults).
        free: the groups estimated (default ("normal", "distance", "ratio")): "normal", "distance",
            "thickness<i>" (or "thickness") for both ports, "left:<group>" / "right:<group>" for one,
            "ratio" the water's (one for both cameras), "rig" the relative rotation and the baseline's
            direction, "baseline" its length (then the scale comes from `known_length`, which it needs). The
            rest is held at the start. Frame 0's pose is held (the gauge); the other poses and the points are
            always free.
        priors: Gaussian terms from the board calibration: a `RigResult` (its ports' values and std) or
            {"left"/"right": {"distance"/"ratio"/"thickness<i>": (mean, sd)}} (the ratio is the water's).
        known_length: (track a, track b, L [m], sd [m]): the distance between two tracked points (their
            track ids in `observations`), a Gaussian term in the same least squares that fixes the scale.

    Raises:
        ValueError: bad observations, groups, priors or known_length (naming them); "baseline" free without
            a known_length (the scale is then undetermined).

    Returns:
        `SceneResult`: the refined rig, sigma, correlations, verdicts and warnings.
    """
    t0 = time.perf_counter()
    opt = SceneOptions() if options is None else options
    if not isinstance(opt, SceneOptions):
        raise TypeError(f"options must be a calib.SceneOptions, got {type(opt).__name__}")
    say = opt.progress or (lambda s: None)
    start_rig = _stereo(rig)
    frame, camera, point, pixels, ids = check_observations(observations)
    n_layers = [len(c.port.thicknesses) for c in start_rig.cameras]
    per, flags = _parse_free(free, n_layers)
    prior_list = _prior_list(priors, start_rig)
    known = _known_length(known_length, ids, flags["baseline"])
    packed = pack(frame, camera, point, pixels, len(ids))
    V, P = packed.V, packed.P

    poses0, points0 = _start(start_rig, frame, camera, point, pixels, V, P)
    t_start = time.perf_counter()
    ports = tuple(PortParams.from_port(c.port) for c in start_rig.cameras)
    rig0 = np.zeros(6)
    rig0[:3] = flatport.rvecs_from_rotations(start_rig.R)[0]
    poses = np.zeros((packed.V_pad, 6))
    poses[:V] = poses0
    points = np.zeros((packed.P_pad, 3))
    points[:P] = points0
    points[P:] = points0[0]
    params = SceneParams(ports, rig0, poses, points, None if known is None else points0[list(known[:2])])
    t_hat = start_rig.t / np.linalg.norm(start_rig.t)
    e1 = np.cross(t_hat, [0.0, 0.0, 1.0] if abs(t_hat[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    rig_basis = np.stack([t_hat, e1, np.cross(t_hat, e1)])
    cams = start_rig.cameras
    tol = LMTolerances() if opt.lm_tolerances is None else LMTolerances(*opt.lm_tolerances)

    def data(weights, sigma):
        rows = _prior_rows(params, prior_list, sigma)
        return SceneData(
            K=tuple(np.asarray(c.K, np.float64) for c in cams),
            dist=tuple(np.asarray(c.dist, np.float64) for c in cams),
            s_valid=tuple(lens_valid_s(np.asarray(c.dist)) for c in cams),
            layer_ratios=tuple(np.asarray(c.port.layer_ratios, np.float64) for c in cams),
            frame=packed.frame,
            point=packed.point,
            pixels=packed.pixels,
            weights=tuple(weights),
            rig_basis=rig_basis,
            baseline=np.float64(start_rig.baseline),
            **rows,
            **_length_fields(known, sigma),
        )

    def mask(groups, ratio, rig=True):
        m_ports = []
        for c in (0, 1):
            g = groups[c]
            lt = np.array([f"thickness{i}" in g for i in range(n_layers[c])], bool)
            m_ports.append(
                PortParams(
                    np.full(2, "normal" in g), np.array("distance" in g), np.array(ratio and c == 0), lt
                )
            )
        rig_m = np.array([flags["rig"]] * 5 + [flags["baseline"]]) & rig
        pose_m = np.zeros((packed.V_pad, 6), bool)
        pose_m[1:V] = True
        pt_m = np.zeros((packed.P_pad, 3), bool)
        pt_m[:P] = True
        return SceneParams(
            tuple(m_ports), rig_m, pose_m, pt_m, None if known is None else np.ones((2, 3), bool)
        )

    def profile(key, fit, args, sigma, step, free_now):
        """The profile of group key = (camera, group) at fit: {kind, reason, points [(value, delta chi^2)]}."""
        nonlocal total_steps
        c, g = key
        est = _value(fit.params, key)
        g_left = {k: set(v) - ({g} if k == c else set()) for k, v in groups.items()}
        m = mask(g_left, ratio_free and g != "ratio")
        ssr0 = float(fit.residuals @ fit.residuals)

        def delta(v):
            nonlocal total_steps
            f = solve(_args(_with_value(fit.params, key, v), m, args.data), (tol.loose_rtol, tol.loose_atol))
            total_steps += f.steps
            return (float(f.residuals @ f.residuals) - ssr0) / sigma**2

        lo, hi = est - PROFILE_SIGMAS * step, est + PROFILE_SIGMAS * step
        if g == "distance" and lo <= DISTANCE_FLOOR:
            top = est + FLOOR_PROFILE_MAX_SIGMAS * step
            lim = profile_upper_limit(delta, est, DISTANCE_FLOOR, step, top)
            pts = tuple(sorted(lim.points))
            if free_now and np.isfinite(lim.limit) and lim.delta_at_bound >= PROFILE_RISE:
                return dict(kind="determined", reason="", points=pts)  # the floor excluded: both sides rise
            if not free_now or np.isfinite(lim.limit):
                return dict(kind="at_bound", reason="", points=pts, limit=lim.limit)
            return dict(
                kind="not_determined",
                points=pts,
                reason=f"its profile from the floor is flat above the estimate (delta chi^2 < "
                f"{ONE_SIDED_95_CHI2:g} up to {top:.3g})",
            )
        pts = ((lo, delta(lo)), (hi, delta(hi)))
        flat = [side for side, (_, dl) in zip(("below", "above"), pts, strict=True) if not dl >= PROFILE_RISE]
        if not flat:
            return dict(kind="determined", reason="", points=pts)
        return dict(
            kind="not_determined",
            points=pts,
            reason=f"its profile is flat {' and '.join(flat)} the estimate (delta chi^2 "
            + ", ".join(f"{dl:.3g} at {v:.4g}" for v, dl in pts)
            + f"; a determined group rises by >= {PROFILE_RISE:g} at {PROFILE_SIGMAS:g} sigma)",
        )

    real = [w > 0 for w in packed.weights]
    rounds = 0
    total_steps = 0
    groups = {c: set(g) for c, g in per.items()}
    ratio_free = flags["ratio"]
    not_determined = {}
    evidence = {}  # the profiles of groups held because their profile was flat
    current = params
    # Huber IRLS: each round's weights from the residuals at the current estimate (sigma robustly from
    # them), so a gross outlier never pulls a track's point far and no track is lost before the end
    unit = data([w.astype(float) for w in real], 1.0)
    sigma = 1.0
    # settle the poses and points on the start rig first (its ports held): freed together from the start's
    # rough poses, d absorbed their errors and ran to its bound in some sequences (a wrong basin)
    no_ports = {0: set(), 1: set()}
    norms = _norms(current, unit)
    s0 = _robust_sigma(norms, real)
    w_start = [_huber(n, s0) * m for n, m in zip(norms, real, strict=True)]
    fit = solve(_args(current, mask(no_ports, False, rig=False), data(w_start, 1.0)), (tol.rtol, tol.atol))
    total_steps += fit.steps
    current = fit.params
    say(f"start: poses and points settled on the start rig ({fit.steps} LM steps)")
    for rounds in range(1, (opt.max_rounds if opt.robust else 0) + 1):  # noqa: B007
        norms = _norms(current, unit)
        sigma = _robust_sigma(norms, real)
        weights = [_huber(n, sigma) * m for n, m in zip(norms, real, strict=True)]
        # round 1 from the start's water: the ratio freed with the ports at once traded against d, which
        # then ran to its bound in some sequences (d -> 0 with r 1.318 against 1.342, 10 % more cost)
        r_free = ratio_free and rounds > 1
        fit = solve(_args(current, mask(groups, r_free), data(weights, sigma)), (tol.rtol, tol.atol))
        total_steps += fit.steps
        current = fit.params
        say(f"round {rounds}: {fit.steps} LM steps (Huber, sigma {sigma:.3f} px)")
    # chi^2 rejection at the robust estimate, then a plain least squares over the inliers
    norms = _norms(current, unit)
    if opt.robust:
        sigma = _robust_sigma(norms, real)
        inlier = [
            m & np.isfinite(n) & (n**2 <= CHI2_2DOF_999 * sigma**2) for n, m in zip(norms, real, strict=True)
        ]
        inlier = _drop_thin_tracks(inlier, packed)
    else:
        inlier = real
    # the final plain fit over the inliers (weights 0/1) gives sigma, covariance and verdicts
    weights = [m.astype(float) for m in inlier]
    for _ in range(len(HOLD_ORDER) + 1):
        d = data(weights, sigma)
        args = _args(current, mask(groups, ratio_free), d)
        fit = solve(args, (tol.rtol, tol.atol))
        total_steps += fit.steps
        current = fit.params
        unc, n_free = _uncertainty(fit, args, sigma=None, prior_count=len(prior_list))
        sigma = unc[1]
        und = _undetermined(unc[0], current, groups, ratio_free, n_layers)
        profiles = {}
        if opt.profile:  # held next: only the groups the information calls not determined, at this fit
            for k in _scalar_groups(groups, ratio_free):
                if k in und:
                    step = _profile_sigma(unc[0], current, k, held=True)
                    evidence[k] = dict(profile(k, fit, args, sigma, step, False), kind="not_determined")
                elif not und or not opt.hold_undetermined:
                    profiles[k] = profile(k, fit, args, sigma, _profile_sigma(unc[0], current, k), True)
            if not und:
                und = [k for k, p in profiles.items() if p["kind"] == "not_determined"]
                evidence.update({k: profiles[k] for k in und if opt.hold_undetermined})
        if not und or not opt.hold_undetermined:
            break
        # hold the least determined kind first (a null direction of d also makes the normal's std inf)
        first = min(HOLD_ORDER.index(g.rstrip("0123456789")) for _, g in und)
        und = [(c, g) for c, g in und if HOLD_ORDER.index(g.rstrip("0123456789")) == first]
        for c, g in und:
            std = (
                unc[0].normal_deg.get(NAMES[c], np.inf)
                if g == "normal"
                else unc[0].std.get(_std_name(c, g), np.inf)
            )
            if g == "distance" and distance_chart_slope(current.ports[c].distance) == 0:
                std = "the estimate ran to the bound d = 0"
            if (c, g) in profiles:
                std = profiles[(c, g)]["reason"]
            not_determined[(c, g)] = std
            if g == "ratio":
                ratio_free = False
            else:
                groups[c].discard(g)
        # a group profiled as not determined but not held this round (another kind went first) is refitted
        evidence = {k: v for k, v in evidence.items() if k in not_determined}
        current = _reset_groups(current, params, not_determined)
        say(f"held (not determined): {', '.join(_label(c, g) for c, g in und)}; refitting")
    uncertainty, sigma = unc
    profiles.update(evidence)
    t_fit = time.perf_counter()
    return _result(
        start_rig, current, fit, args, uncertainty, sigma, groups, ratio_free, flags, not_determined, n_layers,
        packed, inlier, ids, camera, rounds, total_steps, profiles,
        dict(start=t_start - t0, fit=t_fit - t_start, total=time.perf_counter() - t0),
    )  # fmt: skip


def _args(start, free, d):
    frame, point = row_indices(d)
    return SceneArgs(start, free, d, frame, point)


def _reset_groups(current, start, not_determined):
    """current with every group in not_determined back at its start value (`start`)."""
    ports = []
    for c in (0, 1):
        p, s = current.ports[c], start.ports[c]
        normal, dist, lr, lt = p.normal_ab, p.distance, p.log_ratio, np.array(p.thickness, copy=True)
        if (c, "normal") in not_determined:
            normal = s.normal_ab
        if (c, "distance") in not_determined:
            dist = s.distance
        if c == 0 and (0, "ratio") in not_determined:
            lr = s.log_ratio
        for i in range(len(lt)):
            if (c, f"thickness{i}") in not_determined:
                lt[i] = s.thickness[i]
        ports.append(PortParams(normal, dist, lr, lt))
    return SceneParams(tuple(ports), current.rig, current.poses, current.points, current.anchors)


def _scalar_groups(groups, ratio_free):
    """[(camera, group)] of the free scalar groups (distance, thickness<i>; the ratio as camera 0's)."""
    out = [(c, g) for c in (0, 1) for g in sorted(groups[c]) if g != "normal"]
    return out + [(0, "ratio")] * bool(ratio_free)


def _value(params, key):
    """The natural value of scalar group key = (camera, group): d [m], a thickness [m] or the ratio."""
    c, g = key
    p = params.ports[c]
    if g == "distance":
        return distance_from_chart(float(p.distance))
    if g == "ratio":
        return float(np.exp(p.log_ratio))
    return float(p.thicknesses_numpy()[int(g[9:])])


def _with_value(params, key, v):
    """params with scalar group key at natural value v."""
    c, g = key
    ports = list(params.ports)
    p = ports[c]
    if g == "distance":
        p = PortParams(p.normal_ab, np.float64(v), p.log_ratio, p.thickness)
    elif g == "ratio":
        p = PortParams(p.normal_ab, p.distance, np.float64(np.log(v)), p.thickness)
    else:
        lt = np.array(p.thickness, np.float64, copy=True)
        lt[int(g[9:])] = v  # stored in metres (on its floor), like d
        p = PortParams(p.normal_ab, p.distance, p.log_ratio, lt)
    ports[c] = p
    return SceneParams(tuple(ports), params.rig, params.poses, params.points, params.anchors)


def _profile_sigma(unc, params, key, held=False):
    """The step of group key's profile: its marginal std; for a held group (or an infinite std)
    HELD_PROFILE_FRACTION of its `UNDETERMINED` limit."""
    c, g = key
    kind = g.rstrip("0123456789")
    limit = UNDETERMINED[kind] * (1.0 if kind == "ratio" else _value(params, key))
    std = unc.std.get(_std_name(c, g), np.inf)
    if held or not np.isfinite(std):
        return HELD_PROFILE_FRACTION * limit
    return float(std)


def _known_length(known_length, ids, baseline_free):
    """(point a, point b, L [m], sd [m]) of `refine_from_scene`'s known_length, its tracks as point indices
    (None without one). ValueError naming the fault; "baseline" free without one: the scale is undetermined
    (a flat-port rig scaled as a whole, its ports' distances and the scene with it, gives the same pixels)."""
    if known_length is None:
        if baseline_free:
            raise ValueError(
                "free: 'baseline' leaves the scale undetermined (the whole rig, its ports and the scene scaled "
                "together give the same pixels); give known_length=(track_a, track_b, length_m, sd_m), the "
                "distance between two tracked points, or hold the baseline"
            )
        return None
    try:
        a, b, length, sd = known_length
        length, sd = float(length), float(sd)
    except (TypeError, ValueError):
        raise ValueError(
            f"known_length must be (track_a, track_b, length_m, sd_m), got {known_length!r}"
        ) from None
    points = []
    for name, t in (("track_a", a), ("track_b", b)):
        hit = np.flatnonzero(ids == t) if isinstance(t, (int, np.integer)) else []
        if len(hit) != 1:
            raise ValueError(f"known_length: {name} = {t!r} is not a track id of the observations")
        points.append(int(hit[0]))
    if points[0] == points[1]:
        raise ValueError(f"known_length: track_a and track_b are both {a!r}; give two different tracks")
    if not (np.isfinite(length) and length > 0 and np.isfinite(sd) and sd > 0):
        raise ValueError(f"known_length: length {length} m and sd {sd} m must be finite and > 0")
    return points[0], points[1], length, sd


def _length_fields(known, sigma):
    """The `SceneData` fields of a known length (none without one): its rows scaled by sigma_px / sd."""
    if known is None:
        return {}
    a, b, length, sd = known
    return dict(
        anchor_point=np.array([a, b], np.int32),
        length=np.float64(length),
        length_scale=np.float64(sigma / sd),
    )


def _prior_rows(params, prior_list, sigma):
    cols = column_indices(params)
    col, kind, mean, scale = [], [], [], []
    for c, g, m, sd in prior_list:
        port = cols.ports[0 if g == "ratio" else c]
        if g == "distance":
            col.append(int(port.distance))
            kind.append(1)
        elif g == "ratio":
            col.append(int(port.log_ratio))
            kind.append(2)
        else:
            col.append(int(np.ravel(port.thickness)[int(g[9:])]))
            kind.append(3)
        mean.append(m)
        scale.append(sigma / sd)
    pad = PRIOR_BUCKET * max(1, -(-len(col) // PRIOR_BUCKET)) - len(col)
    return dict(
        prior_col=np.asarray(col + [0] * pad, np.int32),
        prior_kind=np.asarray(kind + [0] * pad, np.int32),
        prior_mean=np.asarray(mean + [0.0] * pad),
        prior_scale=np.asarray(scale + [0.0] * pad),
    )


def _norms(params, d):
    """Per camera (N_c,) unweighted residual norms [px] (NaN where the projection fails)."""
    unit = d._replace(weights=tuple(np.ones_like(w) for w in d.weights))
    r = residuals(params, unit)
    out, k = [], 0
    for w in d.weights:
        n = len(w)
        rc = r[k : k + 2 * n].reshape(n, 2)
        k += 2 * n
        nr = np.linalg.norm(rc, axis=1)
        out.append(np.where(np.all(np.abs(rc) == 1e3, axis=1), np.nan, nr))
    return out


def _robust_sigma(norms, inlier):
    """sigma from the median squared norm of the inliers: for 2-d Gaussian noise |r|^2 / sigma^2 ~ chi^2(2),
    whose median is 2 ln 2."""
    sq = np.concatenate([n[m] ** 2 for n, m in zip(norms, inlier, strict=True)])
    sq = sq[np.isfinite(sq)]
    return float(np.sqrt(np.median(sq) / (2 * np.log(2)))) if sq.size else 1.0


def _huber(norms, sigma):
    k = HUBER_K * sigma
    n = np.nan_to_num(norms, nan=np.inf)
    return np.where(n <= k, 1.0, k / np.maximum(n, 1e-300))


def _drop_thin_tracks(inlier, packed):
    """Inlier masks without tracks left with fewer than two inlier rays (their point is not determined)."""
    count = np.zeros(packed.P_pad, int)
    for m, p in zip(inlier, packed.point, strict=True):
        np.add.at(count, p[m], 1)
    return [m & (count[p] >= 2) for m, p in zip(inlier, packed.point, strict=True)]


def _std_name(c, g):
    return "ratio" if g == "ratio" else f"{NAMES[c]}_{g}"


def _label(c, g):
    return "water ratio" if g == "ratio" else f"{NAMES[c]} {g}"


def _uncertainty(fit, args, sigma, prior_count):
    """(`Uncertainty`, sigma [px]) of the fit: the information marginal over the points (`reduced_information`),
    sigma from the inlier residuals over their degrees of freedom."""
    S, free_a = reduced_information(fit, args)
    data = args.data
    n_obs = int(2 * sum((w > 0).sum() for w in data.weights))
    # points without inlier rays are free but unobserved: not counted
    obs_points = set()
    for w, p in zip(data.weights, data.point, strict=True):
        obs_points.update(np.asarray(p)[np.asarray(w) > 0].tolist())
    n_pts = len(obs_points - set(np.asarray(data.anchor_point).tolist()))  # anchored: counted in free_a
    n_free = int(free_a.sum()) + 3 * n_pts
    r = fit.residuals
    n_pix = 2 * sum(len(w) for w in data.weights)
    ssr = float(r[:n_pix] @ r[:n_pix])
    if sigma is None:
        sigma = float(np.sqrt(ssr / max(n_obs - n_free, 1)))
    idx = np.flatnonzero(free_a)
    Sf = S[np.ix_(idx, idx)]
    w, Q = np.linalg.eigh((Sf + Sf.T) / 2)
    J_eq = (Q * np.sqrt(np.clip(w, 0, None))).T
    pos = {int(k): i for i, k in enumerate(idx)}
    cols = column_indices(fit.params)
    entries, normals = [], []
    for c in (0, 1):
        port = fit.params.ports[c]
        pc = cols.ports[c]
        name = NAMES[c]
        ab = np.asarray(port.normal_ab)
        entries += [
            (f"{name}_normal_a", int(pc.normal_ab[0]), 1.0),
            (f"{name}_normal_b", int(pc.normal_ab[1]), 1.0),
        ]
        normals.append((name, int(pc.normal_ab[0]), int(pc.normal_ab[1]), ab))
        entries.append((f"{name}_distance", int(pc.distance), distance_chart_slope(port.distance)))
        for i, t in enumerate(np.asarray(port.thickness)):
            entries.append((f"{name}_thickness{i}", int(np.ravel(pc.thickness)[i]), thickness_chart_slope(t)))
    entries.append(("ratio", int(cols.ports[0].log_ratio), float(np.exp(fit.params.ports[0].log_ratio))))
    b = float(data.baseline) * float(np.exp(fit.params.rig[5]))
    rc = np.asarray(cols.rig)
    entries += [(f"rig_rvec{k}", int(rc[k]), 1.0) for k in range(3)]
    entries += [("rig_dir_a", int(rc[3]), b), ("rig_dir_b", int(rc[4]), b), ("baseline", int(rc[5]), b)]
    entries = [(n, pos[col], g) for n, col, g in entries if col in pos]
    normals = [(p, pos[a], pos[b_], ab) for p, a, b_, ab in normals if a in pos and b_ in pos]
    unc = covariance(J_eq, np.ones(len(idx), bool), sigma, entries, normals)
    del prior_count
    return (unc, sigma), n_free


def _undetermined(unc, params, groups, ratio_free, n_layers):
    """[(camera, group)] of free groups the sequence does not determine (std inf or above UNDETERMINED)."""
    out = []
    for c in (0, 1):
        port = params.ports[c]
        for g in sorted(groups[c]):
            if g == "normal":
                deg = unc.normal_deg.get(NAMES[c], np.inf)
                bad = not np.isfinite(deg) or deg > UNDETERMINED["normal_deg"]
            elif g == "distance":  # on its floor (d ran to 0) counts as not determined too
                d = distance_from_chart(float(port.distance))
                bad = (
                    distance_chart_slope(port.distance) == 0
                    or unc.std[_std_name(c, g)] > UNDETERMINED["distance"] * d
                )
            else:
                t = float(port.thicknesses_numpy()[int(g[9:])])
                bad = unc.std[_std_name(c, g)] > UNDETERMINED["thickness"] * t
            if bad:
                out.append((c, g))
    if ratio_free and unc.std["ratio"] > UNDETERMINED["ratio"]:
        out.append((0, "ratio"))
    return out


def _result(start_rig, params, fit, args, unc, sigma, groups, ratio_free, flags, not_determined, n_layers,
            packed, inlier, ids, camera_rows, rounds, steps, profiles, timings):  # fmt: skip
    n_rows = len(camera_rows)
    d = args.data
    r_water = float(np.exp(params.ports[0].log_ratio))
    cams = {}
    for c, cam in enumerate(start_rig.cameras):  # the water's ratio (camera 0's entry) for both
        p = params.ports[c]
        p = PortParams(p.normal_ab, p.distance, np.log(r_water), p.thickness)
        cams[NAMES[c]] = flatport.RefractiveCamera(
            cam.K, cam.dist, p.to_port_numpy(np.asarray(d.layer_ratios[c]))
        )
    R, t = rig_rt_numpy(params.rig, d)
    rig = StereoRig(cams["left"], cams["right"], R, t, start_rig.image_size)

    # residuals in the caller's order
    norms_rows = np.full((n_rows, 2), np.nan)
    inl = np.zeros(n_rows, bool)
    unit = d._replace(weights=tuple(np.ones_like(w) for w in d.weights))
    r = residuals(params, unit)
    k = 0
    rms_cam = {}
    for c in (0, 1):
        n = len(d.weights[c])
        rc = r[k : k + 2 * n].reshape(n, 2)
        k += 2 * n
        rows = packed.rows[c]
        real = rows >= 0
        bad = np.all(np.abs(rc) == 1e3, axis=1)
        rc = np.where(bad[:, None], np.nan, rc)
        norms_rows[rows[real]] = rc[real]
        inl[rows[real]] = inlier[c][real]
        m = inlier[c] & real
        rms_cam[NAMES[c]] = float(np.sqrt(np.mean(np.sum(rc[m] ** 2, axis=1)))) if m.any() else float("nan")
    m_all = inl & np.all(np.isfinite(norms_rows), axis=1)
    rms = float(np.sqrt(np.mean(np.sum(norms_rows[m_all] ** 2, axis=1)))) if m_all.any() else float("nan")

    verdicts, warnings = {}, []
    for c in (0, 1):
        name, port = NAMES[c], cams[NAMES[c]].port
        vs = {}
        values = dict(normal=np.asarray(port.normal).tolist(), distance=float(port.distance))
        values.update({f"thickness{i}": float(x) for i, x in enumerate(np.asarray(port.thicknesses))})
        for g in ["normal", "distance"] + [f"thickness{i}" for i in range(n_layers[c])]:
            std = unc.normal_deg.get(name) if g == "normal" else unc.std.get(f"{name}_{g}")
            vs[g] = _verdict(
                g, values[g], std, g in groups[c], not_determined.get((c, g)), profiles.get((c, g))
            )
        verdicts[name] = vs
    verdicts["water"] = {
        "ratio": _verdict(
            "ratio",
            r_water,
            unc.std.get("ratio"),
            ratio_free,
            not_determined.get((0, "ratio")),
            profiles.get((0, "ratio")),
        )
    }
    estimated = {"ratio"} if ratio_free else set()
    warnings += plausibility_warnings(dict(ratio=r_water), [], float(start_rig.left.port.ratio), estimated)
    for (c, g), std in not_determined.items():
        warnings.append(
            f"{_label(c, g)}: the sequence does not determine it ({_why(std)}); held at its start value "
            "(more range spread, rotation or a prior from the board calibration would)"
        )
    share = 1.0 - inl.sum() / max(n_rows, 1)
    if share > OUTLIER_WARN_SHARE:
        warnings.append(f"{share:.0%} of the observations were rejected as outliers: check the tracks")
    if not fit.success:
        warnings.append(f"the last solve did not converge: {fit.message}")
    free = tuple(sorted(f"{NAMES[c]}:{g}" for c in (0, 1) for g in groups[c]))
    free += ("ratio",) * ratio_free + ("rig",) * flags["rig"] + ("baseline",) * flags["baseline"]
    V, P = packed.V, packed.P
    return SceneResult(
        rig=rig, start_rig=start_rig, cameras=cams, rms=rms, rms_per_camera=rms_cam, sigma_px=float(sigma),
        std=dict(unc.std), normal_std_deg=dict(unc.normal_deg), corr_names=unc.names, corr=unc.corr,
        verdicts=verdicts, warnings=warnings, free=free, poses=np.asarray(params.poses)[:V],
        points=_points(params, d)[:P], track_ids=ids, inliers=inl, residuals_px=norms_rows,
        success=fit.success, result="successful" if fit.success else f"optimistix: {fit.message}",
        result_code=0 if fit.success else 1, num_steps=steps, rounds=rounds, timings=timings, uncertainty=unc,
        observation_camera=camera_rows,
    )  # fmt: skip


def _points(params, data):
    """(P_pad, 3) the scene points, a known length's two tracks at their anchors."""
    out = np.array(params.points, np.float64, copy=True)
    out[np.asarray(data.anchor_point)] = np.asarray(params.anchors, np.float64)
    return out


def _why(std):
    """Why a group is not determined, in words (std: its marginal std, or a reason)."""
    if isinstance(std, str):
        return std
    if not np.isfinite(std):
        return "a null direction of the information"
    return f"its std {std:.3g} is above the limit of a useful estimate"


def _verdict(group, value, std, free, undetermined_std, profile=None):
    """`SceneVerdict` of one group (profile: its `refine_from_scene` profile dict or None)."""
    pts = tuple(profile["points"]) if profile else ()
    if undetermined_std is not None:
        why = _why(undetermined_std)
        if profile and not isinstance(undetermined_std, str) and pts:
            why += "; its profile at the free fit: delta chi^2 " + ", ".join(
                f"{dl:.3g} at {v:.4g}" for v, dl in pts
            )
        return SceneVerdict(
            group, "not_determined", value, reason=f"{why}; held at the start value", profile=pts
        )
    if not free:
        return SceneVerdict(group, "held", value, reason="held by the caller (not in free)")
    if profile and profile["kind"] == "not_determined":  # hold_undetermined off: the estimate kept
        reason = profile["reason"] + "; not held (hold_undetermined=False)"
        return SceneVerdict(group, "not_determined", value, std=float(std), reason=reason, profile=pts)
    if profile and profile["kind"] == "at_bound":
        return SceneVerdict(
            group, "at_bound", value, std=float(std), bound=0.0, limit=float(profile["limit"]),
            reason="its profile from the floor d = 0", profile=pts,
        )  # fmt: skip
    return SceneVerdict(group, "determined", value, std=float(std), profile=pts)
