"""The reference point the calibration tests and benchmarks measure against: the lowest-cost tight fit over
many starts (the truth among them), for synthetic views whose truth is known. Not part of the calibration:
`calibrate_housing` finds its start without the truth.

A scene here is anything with object_points, image_points, K, dist, port, rvecs and tvecs (data_synth's)."""

import numpy as np

from ._calib_problem import views_and_problem
from ._init import initial_poses
from ._params import PortParams, natural_values
from ._start import tilted_ring


def _problem(scene, layers):
    return views_and_problem(scene.object_points, scene.image_points, scene.K, scene.dist, layers)


def _port_of(params):
    nat = natural_values(params)
    return nat["normal"], nat["distance"], nat["ratio"]


def truth_start(prob, scene):
    """The full vector at the truth (port and poses)."""
    poses = np.concatenate([np.array(scene.rvecs), np.array(scene.tvecs)], axis=1)
    return prob.params([PortParams.from_port(scene.port)], poses)


ML_TILTS_DEG = (5.0, 15.0)
ML_DISTANCES = (0.005, 0.02, 0.08)


def ml_point(scene, layers, free, ratio0, tilts_deg=ML_TILTS_DEG, distances=ML_DISTANCES):
    """The lowest-cost tight fit over many starts: the truth, and the optical axis plus rings of four normals
    at each tilt in tilts_deg, each at every distance [m], from the pinhole poses (distances=(): the truth
    only). Returns dict(normal, distance, ratio, cost, starts)."""
    prob, thick0 = _problem(scene, layers)
    mask = prob.mask(free)
    ys = [truth_start(prob, scene)]
    if distances:
        poses0, _, _ = initial_poses(prob.objs, prob.imgs[0], prob.K[0], prob.dist[0], ratio0)
        normals = [np.array([0.0, 0.0, 1.0])] + [n for t in tilts_deg for n in tilted_ring(t)]
        ys += [
            prob.params([PortParams.from_values(n, d, ratio0, thick0)], poses0)
            for n in normals
            for d in distances
        ]
    best = None
    for y in ys:
        fit = prob.fit(y, mask)
        if np.isfinite(fit.ssr) and (best is None or fit.ssr < best.ssr):
            best = fit
    n, d, r = _port_of(best.params)
    return dict(normal=n, distance=d, ratio=r, cost=best.ssr, starts=len(ys))
