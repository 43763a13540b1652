"""Scenes with ports that a start near the optical axis gets wrong: tilted, thick glass, near or far.

`hard_port(seed)` draws the port: tilt uniform in [0, 15] deg toward a uniform azimuth, glass 5-20 mm
(ratio 1.49 to the air inside), water ratio 1.333, d log-uniform in [5, 100] mm; every `TOUCHING_EVERY`-th
seed (seed % TOUCHING_EVERY == 0) instead puts the window almost on the lens (d = 1 mm). `hard_port_scene`
views the typical 9 x 6 board through it with the typical camera (`views.typical_scene`).
"""

import dataclasses

import numpy as np

import flatport

from .views import TYPICAL_DIST, TYPICAL_K, WATER_RATIO, Scene, tilted_normal, typical_scene

__all__ = ["GLASS_RATIO", "HardPort", "hard_port", "hard_port_scene"]

GLASS_RATIO = 1.49  # acrylic / air
TILT_DEG = (0.0, 15.0)
GLASS_M = (0.005, 0.020)
DISTANCE_M = (0.005, 0.100)
TOUCHING_EVERY = 6
TOUCHING_DISTANCE_M = 0.001


@dataclasses.dataclass(frozen=True)
class HardPort:
    """A drawn port: its tilt [deg], azimuth [deg], d [m], glass thickness [m] and the `FlatPort`."""

    tilt_deg: float
    azimuth_deg: float
    distance: float
    glass: float
    port: flatport.FlatPort


def hard_port(seed: int) -> HardPort:
    """The port of `hard_port_scene(seed)` (see the module docstring)."""
    rng = np.random.default_rng([int(seed), 7411])
    tilt = float(rng.uniform(*TILT_DEG))
    azimuth = float(rng.uniform(0.0, 360.0))
    glass = float(rng.uniform(*GLASS_M))
    d = float(np.exp(rng.uniform(*np.log(DISTANCE_M))))
    if int(seed) % TOUCHING_EVERY == 0:
        d = TOUCHING_DISTANCE_M
    port = flatport.FlatPort(tilted_normal(tilt, azimuth), d, WATER_RATIO, layers=((glass, GLASS_RATIO),))
    return HardPort(tilt, azimuth, d, glass, port)


def hard_port_scene(seed: int, n_views: int = 20, noise_px: float = 0.2) -> tuple[HardPort, Scene]:
    """(`HardPort`, `views.Scene`): n_views views of the typical board through `hard_port(seed)`."""
    hp = hard_port(seed)
    camera = flatport.RefractiveCamera(TYPICAL_K, TYPICAL_DIST, hp.port)
    return hp, typical_scene(int(seed), n_views, noise_px=noise_px, camera=camera)
