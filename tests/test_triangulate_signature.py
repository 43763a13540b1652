"""reconstruct.triangulate's signature names its parameters, and its two documented call forms (the six parts, or a
rig and the two pixel arrays) give the same result, the pixels by position or by name."""

import inspect

import numpy as np
import pytest

from flatport import reconstruct
from flatport.data_synth.rig import stereo_rig, stereo_scene_points


def test_the_signature_shows_the_parameters():
    params = list(inspect.signature(reconstruct.triangulate).parameters)
    assert params[:6] == ["left", "right", "R", "t", "uv_left", "uv_right"]
    assert "method" in params and not any(
        p.kind is inspect.Parameter.VAR_POSITIONAL
        for p in inspect.signature(reconstruct.triangulate).parameters.values()
    )


def test_both_call_forms_agree():
    rig = stereo_rig(baseline=0.2)
    sp = stereo_scene_points(rig, 64, seed=3)
    ul, ur = sp.pixels_left, sp.pixels_right
    six = reconstruct.triangulate(rig.left, rig.right, rig.R, rig.t, ul, ur)
    for res in (
        reconstruct.triangulate(rig, ul, ur),
        reconstruct.triangulate(rig, uv_left=ul, uv_right=ur),
        reconstruct.triangulate(rig.left, rig.right, rig.R, rig.t, uv_left=ul, uv_right=ur),
    ):
        np.testing.assert_array_equal(np.asarray(res.points), np.asarray(six.points))
    assert np.isfinite(np.asarray(six.points)[np.asarray(six.valid)]).all() and np.asarray(six.valid).any()


@pytest.mark.parametrize("n_more", [0, 1, 3])
def test_a_rig_with_the_wrong_number_of_pixel_arrays_is_refused(n_more):
    rig = stereo_rig(baseline=0.2)
    arrays = [np.zeros((3, 2))] * n_more
    with pytest.raises(ValueError, match="triangulate\\(rig, uv_left, uv_right\\)"):
        reconstruct.triangulate(rig, *arrays)


def test_missing_parts_are_refused():
    rig = stereo_rig(baseline=0.2)
    with pytest.raises(ValueError, match="six parts"):
        reconstruct.triangulate(rig.left, rig.right, rig.R, rig.t, np.zeros((3, 2)))
