"""calib.scene_tracks on a rendered moving-rig video (issue 20): stereo matches per frame, flow links between
frames, the exact geometry's rigid-motion test; every track's left observations must see one world point.

Marked slow (rendering, SIFT and match_features' compilation take minutes on 2 cores): `pytest -m slow
tests/test_scene_tracks.py`.
"""

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport import data_synth as ds

from .tolerances import SCENE_TRACK_BAD_SHARE, SCENE_TRACK_P99_M

pytestmark = pytest.mark.slow


def test_scene_tracks_follow_one_world_point_each():
    small = ds.scaled_rig(ds.stereo_rig(), 0.3)
    rig = calib.StereoRig(small.left, small.right, small.R, small.t, small.image_size)
    scene = ds.textured_plane(center_depth=1.8, slant_deg=35.0, seed=3)
    poses = np.array(
        [[0, 0, 0, 0, 0, 0], [0, 0.01, 0, -0.04, 0, -0.02], [0, 0.02, 0, -0.08, 0, -0.04]], float
    )
    pairs = ds.render_moving_rig(rig, scene, poses, ds.Optics(noise_std=1.0))
    obs = calib.scene_tracks(rig, [p.left for p in pairs], [p.right for p in pairs], max_features=1500)
    world = {}
    for v, pose in enumerate(poses):
        m = (obs.frame == v) & (obs.camera == 0)
        X, hit = ds.scene_points(rig, ds.scene_in_frame(scene, pose), obs.pixels[m], "left")
        assert np.asarray(hit).all()
        R = flatport.rotations_from_rvecs(pose[:3])[0]
        for track, w in zip(obs.track[m], (np.asarray(X) - pose[3:]) @ R, strict=True):
            world.setdefault(int(track), []).append(w)
    spread = np.array([np.linalg.norm(np.ptp(np.array(w), axis=0)) for w in world.values() if len(w) > 1])
    assert len(spread) >= 100  # tracks over two or three frames
    assert np.percentile(spread, 99) < SCENE_TRACK_P99_M
    assert (spread > 0.01).mean() <= SCENE_TRACK_BAD_SHARE
    # the observations are what refine_from_scene takes
    assert set(np.unique(obs.camera)) == {0, 1} and np.bincount(obs.track)[np.unique(obs.track)].min() >= 3
