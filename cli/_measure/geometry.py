"""The measurement geometry of `flatport measure`, all through reconstruct's public calls: the exact refractive
epipolar curve (`reconstruct.epipolar_curve`), the snap along it (ZNCC, sub-pixel), the refined triangulation
with its covariance (`reconstruct.triangulate`), and lengths with sigma (`reconstruct.segment_lengths`).

Frames and units: points in the LEFT camera frame (OpenCV axes: x right, y down, z forward), metres; pixels
(u, v) with the centre of the top-left pixel at (0, 0). Range and direction are measured from the rig's centre
(the midpoint of the two camera centres) and against the left camera's optical axis, as the field reads them:
direction is the angle between the line of sight to the point (or a length's midpoint) and that axis.
RMS of a point: the root mean square of the distances from the two water rays through its pixels of the point
midway between them, i.e. half their gap (`Triangulation.gap`, the length of their common normal: what a
mis-click or a wrong match inflates, and zero for a perfect match); of a length: over the four rays of its two
points. A diagnostic of the clicks, as VidSync's point-to-line distance is, not the measurement's error (that
is sigma).
"""

import collections
import math

import numpy as np

CURVE_ROWS = 512  # rows x depths per row: 4096 samples in one call (epipolar_curve pads rows to 4096 anyway)
CURVE_DEPTHS = 8
SNAP_HALF = 7  # ZNCC patch (2 * 7 + 1)^2 px
SNAP_STEP_PX = 0.5  # spacing of the candidates along the curve
CURVES_KEPT = 8


def _bilinear(img, x, y):
    """img (H, W) float sampled at x, y (any shape), edge-clamped."""
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.001)
    y = np.clip(y, 0.0, h - 1.001)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    a = img[y0, x0]
    b = img[y0, x0 + 1]
    c = img[y0 + 1, x0]
    d = img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _zero_mean_unit(p):
    p = p - p.mean(axis=-1, keepdims=True)
    n = np.linalg.norm(p, axis=-1, keepdims=True)
    return p / np.where(n > 1e-9, n, np.inf)


class Measurer:
    """Geometry of one rig. depth_range (near, far) [m, left-frame z] bounds the epipolar curve and the snap."""

    def __init__(self, rig, depth_range, sigma_px, image_size):
        from flatport import reconstruct  # JAX loads here, not when the command starts

        self._rc = reconstruct
        self.rig = rig
        near, far = (float(z) for z in depth_range)
        if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
            raise ValueError(f"--depth-range must be 0 < NEAR < FAR metres, got {depth_range!r}")
        self.depth_range = (near, far)
        self.sigma_px = float(sigma_px)
        self.image_size = tuple(int(v) for v in image_size)
        R, t = np.asarray(rig.R, np.float64), np.asarray(rig.t, np.float64)
        self._R, self._t = R, t
        self.centre = 0.5 * (-R.T @ t)  # midpoint of the camera centres, left frame
        w = np.linspace(1.0 / far, 1.0 / near, CURVE_ROWS * CURVE_DEPTHS)
        self._inv_depths = w  # the curve's samples, uniform in inverse depth (even in pixels, roughly)
        self._curves = collections.OrderedDict()

    # ------------------------------------------------------------------ epipolar curve and snap

    def _check_uv(self, uv, name):
        try:
            a = np.asarray(uv, np.float64).reshape(2)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be [u, v] pixels, got {uv!r}") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite pixels, got {uv!r}")
        w, h = self.image_size
        if not (-0.5 <= a[0] <= w - 0.5 and -0.5 <= a[1] <= h - 0.5):
            raise ValueError(f"{name} {a.tolist()} is outside the {w}x{h} image")
        return a

    def _curve_at(self, uv_left, inv_depths):
        z = (1.0 / np.asarray(inv_depths, np.float64)).reshape(-1, CURVE_DEPTHS)
        uv = np.broadcast_to(uv_left, (z.shape[0], 2))
        return np.asarray(self._rc.epipolar_curve(self.rig, uv, z)).reshape(-1, 2)

    def curve(self, uv_left):
        """The right-image curve of a left pixel over the depth range: (M, 2) pixels inside the image (far to
        near), and their inverse depths (M,) [1/m]. The last few are kept: the snap after a click reuses its
        curve. Read-only arrays."""
        uv = self._check_uv(uv_left, "uv_left")
        key = tuple(uv.tolist())
        if key in self._curves:
            self._curves.move_to_end(key)
            return self._curves[key]
        c = self._curve_at(uv, self._inv_depths)
        w, h = self.image_size
        inside = np.all(np.isfinite(c), axis=1)
        inside &= (c[:, 0] >= -0.5) & (c[:, 0] <= w - 0.5) & (c[:, 1] >= -0.5) & (c[:, 1] <= h - 0.5)
        out = c[inside], self._inv_depths[inside]
        for a in out:
            a.flags.writeable = False
        self._curves[key] = out
        while len(self._curves) > CURVES_KEPT:
            self._curves.popitem(last=False)
        return out

    def snap(self, uv_left, grey_left, grey_right):
        """The right pixel on the curve whose patch best matches the left pixel's (ZNCC), refined to a fraction
        of a pixel (a parabola through the scores about the best candidate, in inverse depth, and the curve at
        that inverse depth). Returns (uv_right (2,), score in [-1, 1]); ValueError if the curve misses the right image."""
        uv = self._check_uv(uv_left, "uv_left")
        c, w = self.curve(uv)
        hw = SNAP_HALF
        H, W = grey_right.shape
        keep = (c[:, 0] >= hw) & (c[:, 0] <= W - 1 - hw) & (c[:, 1] >= hw) & (c[:, 1] <= H - 1 - hw)
        c, w = c[keep], w[keep]
        if len(c) < 3:
            raise ValueError(
                "the epipolar curve of this pixel does not cross the right image over the depth range"
            )
        # candidates evenly spaced along the curve (arc length), their inverse depths interpolated
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        n = max(3, int(s[-1] / SNAP_STEP_PX) + 1)
        sk = np.linspace(0.0, s[-1], n)
        cu, cv, wk = (np.interp(sk, s, a) for a in (c[:, 0], c[:, 1], w))
        dy, dx = np.mgrid[-hw : hw + 1, -hw : hw + 1].astype(np.float64)
        dx, dy = dx.ravel(), dy.ravel()
        ref = _zero_mean_unit(_bilinear(grey_left, uv[0] + dx, uv[1] + dy)[None])[0]
        patches = _bilinear(grey_right, cu[:, None] + dx[None], cv[:, None] + dy[None])
        score = _zero_mean_unit(patches) @ ref
        k = int(np.argmax(score))
        wk_best = wk[k]
        if 0 < k < n - 1:
            a, b, d = score[k - 1], score[k], score[k + 1]
            den = a - 2 * b + d
            if den < 0:
                off = float(np.clip(0.5 * (a - d) / den, -0.5, 0.5))
                wk_best = wk[k] + off * (wk[k + 1] - wk[k - 1]) / 2
        # the curve at the refined inverse depth, between its two exact samples about it: they lie a fraction of
        # a pixel apart on a curve that bends by far less, so the chord is the curve to ~1e-8 px (the tests
        # bound the drawn curve's chords, a tenth as dense, at 1e-6 px)
        uv_r = np.array([np.interp(wk_best, w, c[:, 0]), np.interp(wk_best, w, c[:, 1])])
        return uv_r, float(score[k])

    # ------------------------------------------------------------------ points and lengths

    def point(self, uv_left, uv_right):
        """The triangulated point of a pixel pair: a dict of JSON-able values (NaN -> None)."""
        uv_l = self._check_uv(uv_left, "uv_left")
        uv_r = self._check_uv(uv_right, "uv_right")
        res = self._rc.triangulate(self.rig, uv_l[None], uv_r[None], method="refined", sigma_px=self.sigma_px)
        P = np.asarray(res.points)[0]
        cov = np.asarray(res.covariance)[0]
        valid = bool(np.asarray(res.valid)[0]) and np.all(np.isfinite(P)) and np.all(np.isfinite(cov))
        if not valid:
            return {"valid": False, "xyz": None, "cov": None}
        evals, evecs = np.linalg.eigh(0.5 * (cov + cov.T))
        gap = float(np.asarray(res.gap)[0])
        rel = P - self.centre
        return {
            "valid": True,
            "xyz": P.tolist(),
            "cov": cov.tolist(),
            "sigma_axes": np.sqrt(np.clip(evals, 0, None))[::-1].tolist(),  # largest first [m]
            "sigma_dirs": evecs[:, ::-1].T.tolist(),
            "sigma_xyz": np.sqrt(np.clip(np.diag(cov), 0, None)).tolist(),
            "err_left_px": float(np.asarray(res.err_left)[0]),
            "err_right_px": float(np.asarray(res.err_right)[0]),
            "rms": 0.5 * gap,  # the RMS distance of the rays' midpoint from the two rays
            "gap": gap,
            "range": float(np.linalg.norm(rel)),
            "direction_deg": _angle_from_axis(rel),
        }

    def length(self, a, b):
        """A length from two point results (dicts of `point`): length, sigma (precision), RMS, range,
        direction; None values where either point is invalid."""
        if not (a.get("valid") and b.get("valid")):
            return {"valid": False}
        Pa, Pb = np.asarray(a["xyz"])[None], np.asarray(b["xyz"])[None]
        L, sd, ok = self._rc.segment_lengths(Pa, Pb, np.asarray(a["cov"])[None], np.asarray(b["cov"])[None])
        if not bool(ok[0]):
            return {"valid": False}
        mid = 0.5 * (Pa[0] + Pb[0])
        rel = mid - self.centre
        d = Pa[0] - Pb[0]
        rms = math.sqrt(0.5 * (a["rms"] ** 2 + b["rms"] ** 2))  # over the four ray distances
        return {
            "valid": True,
            "length": float(L[0]),
            "sigma": float(sd[0]),
            "rms": rms,
            "range": float(np.linalg.norm(rel)),
            "direction_deg": _angle_from_axis(rel),
            # the body axis: across the view in the horizontal plane (HorzDir, 0 = parallel to the image's x)
            # and out of the horizontal x-z plane (VertDir)
            "horz_dir_deg": math.degrees(math.atan2(abs(d[2]), abs(d[0]))),
            "vert_dir_deg": math.degrees(math.atan2(abs(d[1]), math.hypot(d[0], d[2]))),
            "mid": mid.tolist(),
        }


def _angle_from_axis(v):
    return math.degrees(math.atan2(math.hypot(v[0], v[1]), v[2]))


# ------------------------------------------------------------------ the field's measurement rules

DEFAULT_RULES = {
    "max_range_m": 8.0,
    "max_rms_m": 0.020,
    "max_precision_ratio": 0.10,
    "max_direction_deg": 45.0,
    "use_direction": False,
    "max_precision_m": 0.010,
    "use_precision": False,
}


def check_rules(rules):
    """The rules dict with defaults filled in; ValueError naming a bad entry."""
    out = dict(DEFAULT_RULES)
    for k, v in (rules or {}).items():
        if k not in DEFAULT_RULES:
            raise ValueError(f"rules: unknown rule {k!r}; known: {', '.join(DEFAULT_RULES)}")
        if isinstance(DEFAULT_RULES[k], bool):
            if not isinstance(v, bool):
                raise ValueError(f"rules.{k} must be true or false, got {v!r}")
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"rules.{k} must be a positive number, got {v!r}")
            v = float(v)
        out[k] = v
    return out


def apply_rules(result, rules):
    """Per-rule verdicts {rule: True (passes) / False / None (off or not computable)} and `passes`."""
    if not result.get("valid"):
        return {"range": None, "rms": None, "precision_ratio": None, "direction": None, "precision": None,
                "passes": False}  # fmt: skip
    v = {
        "range": result["range"] <= rules["max_range_m"],
        "rms": result["rms"] <= rules["max_rms_m"],
        "precision_ratio": result["sigma"] / result["length"] <= rules["max_precision_ratio"],
        "direction": result["direction_deg"] <= rules["max_direction_deg"]
        if rules["use_direction"]
        else None,
        "precision": result["sigma"] <= rules["max_precision_m"] if rules["use_precision"] else None,
    }
    v["passes"] = all(x is not False for x in v.values())
    return v
