"""flatport.advise (issue 24): the table of simplifications on cases whose answer is known.

- The camera centre on the interface (d -> 0, no glass): every ray passes through the centre, the refraction is
  a radial distortion, and the best pinhole with OpenCV distortion fits it to the limit of its polynomial, at
  every depth alike.
- A 5 cm port at 1-3 m: the pinhole in water errs by tens of pixels (docs/benchmarks.md, section pinhole_cost,
  computed here by the same function), and advise calls for the refractive model.
- Bad input: a ValueError naming the argument.
"""

import numpy as np
import pytest

import flatport
from benchmarks import refrax_bench
from flatport.data_synth.views import TYPICAL_K
from tests import tolerances as tol

IMAGE = (1280, 960)
BENCH_DIST = refrax_bench.DIST
TIME_POINTS = 1000  # timing is the benchmark's business; the tests check the errors


@pytest.fixture(scope="module")
def radial():
    cam = flatport.RefractiveCamera(TYPICAL_K, np.zeros(5), flatport.FlatPort([0.0, 0.0, 1.0], 1e-6, 1.333))
    return flatport.advise(cam, (1.0, 3.0), image_size=IMAGE, time_points=TIME_POINTS)


@pytest.fixture(scope="module")
def port5cm():
    cam = flatport.RefractiveCamera(TYPICAL_K, BENCH_DIST, flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333))
    return flatport.advise(cam, (1.0, 3.0), image_size=IMAGE, time_points=TIME_POINTS)


def test_radial_case_the_best_pinhole_fits_at_every_depth(radial):
    best = radial.row("pinhole_dist")
    assert best.meets and best.max_px <= radial.tol_px
    # a central camera: the same error at every depth (the port's 1 um offset leaves ~1e-3 of it)
    spread = np.ptp(best.by_depth_max_px) / np.max(best.by_depth_max_px)
    assert spread < tol.ADVISE_CENTRAL_SPREAD
    # the paraxial shortcut is not the best pinhole: its error is the refraction's nonlinearity
    assert radial.row("pinhole_water").max_px > 100 * best.max_px
    assert "pinhole + distortion stays within" in radial.summary()


def test_5cm_port_needs_the_refractive_model(port5cm):
    water = port5cm.row("pinhole_water")
    assert water.median_px > 5.0 and not water.meets
    assert not port5cm.row("pinhole_dist").meets
    assert port5cm.recommended in ("exact",) or port5cm.recommended.startswith("steps_")
    assert port5cm.row("exact").max_px < tol.ADVISE_EXACT_PX


def test_bad_input_names_the_argument():
    cam = flatport.RefractiveCamera(TYPICAL_K, np.zeros(5), flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333))
    with pytest.raises(ValueError, match="depth_range"):
        flatport.advise(cam, (3.0, 1.0), image_size=IMAGE)
    with pytest.raises(ValueError, match="depth_range"):
        flatport.advise(cam, (0.01, 1.0), image_size=IMAGE)
    with pytest.raises(ValueError, match="image_size"):
        flatport.advise(cam, (1.0, 2.0))
    with pytest.raises(ValueError, match="tol_mm"):
        flatport.advise(cam, (1.0, 2.0), image_size=IMAGE, tol_mm=1.0)
    with pytest.raises(ValueError, match="sigma_px"):
        flatport.advise(cam, (1.0, 2.0), image_size=IMAGE, sigma_px=-1.0)
    with pytest.raises(TypeError, match="rig_or_camera"):
        flatport.advise("rig.json", (1.0, 2.0), image_size=IMAGE)
