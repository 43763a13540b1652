"""Does the Cramér–Rao bound describe the calibration's actual spread? Monte Carlo over noise draws.

Two small scenes: one housing (`typical_scene(seed, n_views=8)`: 8 views of the 9 x 6 board, 0.2 px, port
50 mm tilted 1 deg; the views drawn anew per seed) and two cameras above one water surface, one shared
interface (AquaCal's minimal scenario, `aquacal_minimal_scene(42, noise_seed=seed)`: the geometry fixed, the
noise drawn anew). Each draw is fitted with every port group free (normal, distance, ratio; select=False) and
its errors are divided by the bound at the truth for those groups: z = (estimate - truth) / sigma_CRB, per
parameter of the port (the normal as its chart a, b: n = (a, b, 1) / |(a, b, 1)|). Over the seeds the RMS of
z is 1 where the bound describes the spread (standard error ~0.13 at 30 seeds), its mean the bias in sigma.

tests/test_calib_bound.py asserts the 30-seed RMS within 1 +- 0.3 (`pytest -m slow`, run by .ci/run) and one
seed in the default suite; `run_calib_bound_bench` is the report's section `calibration_bound`.
"""

import functools

import numpy as np

from flatport import calib
from flatport.data_synth.calib_scenes import scene_bound
from flatport.data_synth.multicam import aquacal_minimal_scene
from flatport.data_synth.views import typical_scene

SPREAD_SEEDS = 30
FREE = ("normal", "distance", "ratio")
PARAMS = ("normal_a", "normal_b", "distance", "ratio")


def _chart(normal):
    n = np.asarray(normal, np.float64)
    return np.array([n[0] / n[2], n[1] / n[2]])


def _z(normal, distance, ratio, truth, crb):
    """error / sigma_CRB per port parameter (names as `PARAMS`)."""
    normal_true, distance_true, ratio_true = truth
    ab = _chart(normal) - _chart(normal_true)
    err = dict(normal_a=ab[0], normal_b=ab[1], distance=distance - distance_true, ratio=ratio - ratio_true)
    return {k: float(err[k] / crb.std[k]) for k in PARAMS}


def mono_scene(seed):
    """The small housing scene of draw `seed`."""
    return typical_scene(seed, n_views=8)


def mono_fit(seed):
    """(scene, `HousingResult`) of draw `seed`: every port group free."""
    scene = mono_scene(seed)
    res = calib.calibrate_housing(scene.object_points, scene.image_points, scene.K, scene.dist, select=False)
    return scene, res


def mono_draw(seed, fit=None):
    """z per port parameter of one housing calibration of `mono_scene(seed)` (`fit`: its `mono_fit`)."""
    scene, res = mono_fit(seed) if fit is None else fit
    crb = scene_bound(scene, free=FREE)
    port, truth = res.port, scene.port
    return _z(
        port.normal,
        float(port.distance),
        float(port.ratio),
        (truth.normal, float(truth.distance), float(truth.ratio)),
        crb,
    )


def rig_scene(noise_seed=None):
    """AquaCal's two cameras above one water surface; `noise_seed` draws other noise on the same geometry."""
    return aquacal_minimal_scene(42, noise_seed=noise_seed)


@functools.lru_cache(maxsize=1)
def _rig_bound():
    s = rig_scene()  # the bound depends on the geometry only, not on the noise draw
    return calib.rig_cramer_rao_bound(
        s.cameras, s.cam_from_ref, s.frames, s.ref_from_board, s.noise_px, shared_port=True, free=FREE
    )


def rig_draw(seed):
    """z per parameter of the shared interface (reference frame) of one rig calibration, noise draw `seed`."""
    s = rig_scene(seed)
    res = calib.calibrate_rig(s.in_air, s.frames, shared_port=True, select=False)
    plane = res.interface
    return _z(
        plane.normal,
        float(plane.distance),
        float(plane.ratio),
        (s.interface_normal, float(s.interface_distance), float(s.ratio)),
        _rig_bound(),
    )


def spread(draws):
    """{parameter: RMS of z over the draws}."""
    return {k: float(np.sqrt(np.mean([d[k] ** 2 for d in draws]))) for k in PARAMS}


def run_calib_bound_bench(out_dir=None, quick=False):
    """Rows: per scene, RMS and mean of z per parameter over the seeds (5 with quick, else SPREAD_SEEDS)."""
    seeds = range(5 if quick else SPREAD_SEEDS)
    rows = []
    for case, draw in (("housing, 8 views", mono_draw), ("two cameras, one water surface", rig_draw)):
        draws = [draw(seed) for seed in seeds]
        rms = spread(draws)
        for k in PARAMS:
            rows.append(
                dict(
                    case=case,
                    parameter=k,
                    seeds=len(draws),
                    rms_z=rms[k],
                    mean_z=float(np.mean([d[k] for d in draws])),
                    max_abs_z=float(np.max([abs(d[k]) for d in draws])),
                )
            )
    return rows
