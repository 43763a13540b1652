"""The dense last pass alone, from exact centres: where its remaining depth bias comes from.

`run_dense_last_pass(out_dir=None, quick=False) -> dict` (the `dense_last_pass` section of python -m benchmarks).

On the typical rig (stereo_rig(0.2), 1280 x 960), textured planes at 2 m (fronto-parallel, and 45 deg slanted
towards azimuths 0, 90 and 180 deg), rendered with the dense bench's optics (supersample 2, blur 0.5 px, noise
1 grey level), held-out seeds 1000 + k (not the dense bench's registered ones). Every left pixel's search is
centred on its true inverse depth, with the last pass's hypotheses (+-1.5 px in quarter pixels), and scored
six ways:
- flatport (cubic): the last pass as `dense_stereo` runs it (cubic B-spline samples of the right image, one
  sample set for all hypotheses);
- bilinear: the same with bilinear samples (DenseOptions(interpolation="bilinear"), the default until
  2026-12-22);
- bilinear, moving sample set: and each hypothesis keeping the samples it finds inside the right image (the
  pass before 2026-12-22; the intermediate levels still search this way);
- cubic / bilinear, clean renders: the last pass on renders without optics and rounding
  (`data_synth.render_at` at the pixel centres: the same supersample^2 footprint);
- exact right samples, clean renders: the same left image, but each hypothesis's right sample is rendered at
  its position (`render_at`) instead of interpolated from the right image, on flatport's sample set. Against
  the clean rows it isolates the interpolation of the right image.
Rows 240-720 (the middle half, every column), minus 6 px at the edges of that band; pixels whose best
hypothesis is interior with ZNCC above 0.7. Per seed the mean error along the curve [px] (+ = nearer) and the
mean relative depth error [ppm]; then their mean over seeds and its standard error from the spread across
seeds, and the mean over the pixels matched within 6 px of the right image's left or right border (beside).
"""

import jax.numpy as jnp
import numpy as np

from flatport.data_synth import render_at, render_stereo_pair, stereo_rig, textured_plane
from flatport.reconstruct import _dense_cost, _dense_levels
from flatport.reconstruct._dense import _grey

OPTICS = dict(supersample=2, blur_px=0.5, noise_std=1.0)
PLANES = (("fronto-parallel", 0.0, 0.0), ("45 deg, azimuth 0", 45.0, 0.0), ("45 deg, azimuth 90", 45.0, 90.0))
PLANES += (("45 deg, azimuth 180", 45.0, 180.0),)
ROWS = slice(240, 720)
OFFSETS = np.arange(-6, 7) / 4.0
WINDOW = 9
EDGE = 6


def _exact_costs(rig, scene, view, o, d, w, use, left):
    """Costs (K, h, w) of hypotheses w (K, h, w) with the right samples rendered at their positions."""
    K, h, wd = w.shape
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    u, v = _dense_cost.hypothesis_uv(view.other, view.R, view.t, o, d, w.reshape(K, -1), 1.0)
    u, v = u.reshape(K, h, wd), v.reshape(K, h, wd)
    inside = _dense_levels.one_sample_set(u, v, rig.image_size[::-1], use)
    samples = np.zeros((K, h, wd), np.float32)
    for k in range(K):
        pix = np.c_[u[k][inside], v[k][inside]].astype(np.float64)
        samples[k][inside] = render_at(rig, scene, pix, "right") / 255.0 - 0.5
    valid = jnp.asarray(np.broadcast_to(inside, (K, h, wd)))
    return np.asarray(_dense_cost.zncc_of_samples(jnp.asarray(samples), valid, left, WINDOW))


def _seed_errors(rig, scene, k):
    pair = render_stereo_pair(rig, scene, seed=2000 + k, **OPTICS)
    view = _dense_levels.View(rig.left, rig.right, jnp.asarray(rig.R), jnp.asarray(rig.t))
    W, H = rig.image_size
    left_full, right = (jnp.asarray(_grey(a, "image")) for a in (pair.left, pair.right))
    left = left_full[ROWS]
    vv, uu = np.mgrid[ROWS, 0:W].astype(np.float64)
    o, d, ok = _dense_cost.backproject(rig.left, np.c_[uu.ravel(), vv.ravel()])
    h = vv.shape[0]
    o = np.where(ok[:, None], o, 0.0).reshape(h, W, 3)
    d = np.where(ok[:, None], d, [0.0, 0.0, 1.0]).reshape(h, W, 3)
    w_true = 1.0 / pair.depth_left[ROWS]
    use = np.isfinite(w_true) & ok.reshape(h, W)
    step = _dense_levels._step_per_px(view, (o, d), w_true, 1.0)
    frame = np.zeros_like(use)
    frame[EDGE:-EDGE, EDGE:-EDGE] = True
    u_right = _dense_cost.right_pixels(rig.right, np.asarray(rig.R), np.asarray(rig.t), o, d, w_true)[..., 0]
    beside = (u_right < EDGE) | (u_right > W - 1 - EDGE)
    hyp = w_true[None] + OFFSETS[:, None, None] * step[None]
    dk = OFFSETS[1] - OFFSETS[0]

    def score(C):
        kk, frac, _, interior, cost = _dense_cost.winner(C)
        inv = w_true + (OFFSETS[kk] + dk * frac) * step
        good = use & frame & interior & (cost < 0.3)
        px, ppm = (inv - w_true) / step, 1e6 * (w_true / inv - 1.0)
        near = px[good & beside]  # none where no match falls beside the border (nan)
        return (
            float(np.mean(px[good])),
            float(np.mean(ppm[good])),
            float(np.mean(near)) if near.size else np.nan,
        )

    def costs(left_img, right_img, lend, cubic):
        if cubic:
            right_img = _dense_cost.spline_coefficients(right_img)
        return _dense_levels._costs(view, (o, d), hyp, left_img, right_img, 1.0, WINDOW, lend, cubic)

    out = {
        "flatport (cubic)": score(costs(left, right, use, True)),
        "bilinear": score(costs(left, right, use, False)),
        "bilinear, moving sample set": score(costs(left, right, None, False)),
    }
    clean_left = _clean(rig, scene, "left", vv, uu)
    clean_right = _clean(rig, scene, "right", *np.mgrid[0:H, 0:W].astype(np.float64))
    out["cubic, clean renders"] = score(costs(clean_left, clean_right, use, True))
    out["bilinear, clean renders"] = score(costs(clean_left, clean_right, use, False))
    out["exact right samples, clean renders"] = score(
        _exact_costs(rig, scene, view, o, d, hyp, use, clean_left)
    )
    return out


def _clean(rig, scene, camera, vv, uu):
    """The level image (values about [-0.5, 0.5], float32 JAX) of `camera` rendered without optics at the
    pixel centres (vv, uu) (2-D grids)."""
    grey = render_at(rig, scene, np.c_[uu.ravel(), vv.ravel()], camera).reshape(vv.shape)
    return jnp.asarray((grey / 255.0 - 0.5).astype(np.float32))


def run_dense_last_pass(out_dir=None, quick=False) -> dict:
    del out_dir
    rig = stereo_rig(baseline=0.2)
    n_seeds = 1 if quick else 4
    rows = []
    for plane, slant, azimuth in PLANES[:2] if quick else PLANES:
        per = {}
        for k in range(n_seeds):
            scene = textured_plane(2.0, slant, azimuth, seed=1000 + k)
            for method, vals in _seed_errors(rig, scene, k).items():
                per.setdefault(method, []).append(vals)
        for method, vals in per.items():
            a = np.asarray(vals)
            se = a.std(axis=0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.full(3, np.nan)
            rows.append(
                dict(
                    plane=plane,
                    method=method,
                    seeds=len(a),
                    bias_px=float(a[:, 0].mean()),
                    se_px=float(se[0]),
                    bias_ppm=float(a[:, 1].mean()),
                    se_ppm=float(se[1]),
                    bias_over_se=float(a[:, 1].mean() / se[1]) if len(a) > 1 and se[1] > 0 else None,
                    beside_border_px=float(a[:, 2].mean()),
                )
            )
    return {"dense_last_pass": rows}
