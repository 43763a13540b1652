"""Issue 11 item 4: a rig calibration's verdicts per port, as in mono (determined with sigma, at a bound with the
one-sided 95 % profile-likelihood limit, not determined or held at a value) and its plausibility warnings, in
`RigResult` / `StereoResult`, their JSON and `flatport calibrate-stereo`'s table.

Scenes (data_synth.multicam): AquaCal's minimal scene (2 cameras above one water surface) and three cameras
behind one aquarium wall whose glass starts off-nominal (8 mm, truth 10 mm); a stereo pair whose windows
almost touch the lenses (d = 1 mm, the hard-port draw 6); two cameras above a liquid with r = 1.25.
Tolerances (tests/tolerances.py): RIG_CRB_SIGMAS, an estimate's error against the truth in sigma of the
Cramér–Rao bound at the truth (`calib.rig_cramer_rao_bound`, `calib.stereo_cramer_rao_bound`).
"""

import json

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport.calib._identify import collinear_views
from flatport.cli import main as cli
from flatport.data_synth import checkerboard_points, multicam
from flatport.data_synth.hard_ports import GLASS_RATIO, hard_port
from flatport.data_synth.rig import stereo_rig, stereo_views
from tests.tolerances import RIG_CRB_SIGMAS


def _crb(scene, free):
    return calib.rig_cramer_rao_bound(
        scene.cameras, scene.cam_from_ref, scene.frames, scene.ref_from_board, scene.noise_px,
        shared_port=True, free=free,
    )  # fmt: skip


def _plane_within_the_bound(res, scene, crb, normal=True):
    """The estimated interface against the truth, within RIG_CRB_SIGMAS of the bound at the truth."""
    err_d = float(res.interface.distance) - float(scene.interface_distance)
    assert abs(err_d) < RIG_CRB_SIGMAS * crb.std["distance"], (err_d, crb.std["distance"])
    if normal:
        n, n_true = np.asarray(res.interface.normal), np.asarray(scene.interface_normal)
        angle = np.degrees(np.arccos(np.clip(n @ n_true, -1.0, 1.0)))
        assert angle < RIG_CRB_SIGMAS * crb.normal_deg[""], (angle, crb.normal_deg[""])


def test_aquacal_water_plane_determined_at_the_bound():
    scene = multicam.aquacal_minimal_scene(42)
    res = calib.calibrate_rig(scene.in_air, scene.frames, shared_port=True, ratio=1.333)
    assert set(res.verdicts) == {"shared"}
    v = res.verdicts["shared"]
    assert v["distance"].kind == "determined" and v["ratio"].kind == "held"
    assert v["ratio"].value == pytest.approx(1.333) and "fixed by the caller" in v["ratio"].reason
    crb = _crb(scene, res.determined["shared"])
    assert v["distance"].std == res.std["distance"]
    _plane_within_the_bound(res, scene, crb, normal="normal" in res.determined["shared"])
    assert "shared distance" in res.verdict_table() and res.warnings == []
    doc = json.loads(json.dumps(res.to_dict()))
    assert doc["verdicts"]["shared"]["distance"]["verdict"] == "determined" and doc["warnings"] == []


def test_aquarium_wall_glass_not_determined_and_held_at_its_start():
    """The wall's plane is determined at the bound; its 10 mm glass, started at 8 mm, is not separable from
    the wall's distance: not determined, held at 8 mm (and said so)."""
    scene = multicam.aquarium_wall_scene(3, seed=1)
    res = calib.calibrate_rig(scene.in_air, scene.frames, shared_port=True, layers=((0.008, 1.49),))
    v = res.verdicts["shared"]
    free = res.determined["shared"]
    assert set(free) == {"normal", "distance"}
    crb = _crb(scene, free)
    assert v["normal"].kind == "determined" and v["distance"].kind == "determined"
    _plane_within_the_bound(res, scene, crb)
    glass = v["thickness0"]
    assert glass.kind == "not_determined" and glass.value == pytest.approx(0.008)
    assert "layer 0 thickness = 8 mm (not determined" in glass.text()
    assert json.loads(json.dumps(res.to_dict()))["verdicts"]["shared"]["thickness0"][
        "value"
    ] == pytest.approx(0.008)


def _touching_pair():
    hp = hard_port(6)  # d = 1 mm behind 14.5 mm of glass
    rig = stereo_rig(0.2, port_left=hp.port, port_right=hp.port)
    views = stereo_views(rig, checkerboard_points(9, 6, 0.04), 10, seed=3, noise_px=0.2)
    return hp, rig, views


@pytest.mark.slow  # minutes of a loaded 2-core run: .ci/run runs it (make test's 10-minute budget)
def test_windows_touching_the_lenses_are_at_the_bound_in_calibrate_stereo(tmp_path, capsys):
    """Both windows 1 mm from their lenses (sigma_d ~ 1 mm): the right camera's d runs to its bound 0 (a
    minimum on the bound: the fit checks that the cost rises as d does), at_bound with a one-sided 95 %
    limit above the true 1 mm; the left one's comes out determined, within its sigma of the truth. In the
    JSON of `flatport calibrate-stereo` and its table."""
    hp, rig, views = _touching_pair()
    doc = dict(
        K1=np.asarray(rig.left.K).tolist(), dist1=np.asarray(rig.left.dist).tolist(),
        K2=np.asarray(rig.right.K).tolist(), dist2=np.asarray(rig.right.dist).tolist(),
        views=[
            dict(name=f"v{i}", object_points=o.tolist(), image_points_left=a.tolist(),
                 image_points_right=b.tolist())
            for i, (o, a, b) in enumerate(
                zip(views.object_points, views.image_points_left, views.image_points_right, strict=True)
            )
        ],
    )  # fmt: skip
    (tmp_path / "corners.json").write_text(json.dumps(doc))
    argv = ["calibrate-stereo", "--corners", tmp_path / "corners.json", "--out", tmp_path / "rig.json",
            "--ratio", "1.333", "--layer", f"{hp.glass}:{GLASS_RATIO}", "--fix", "thickness"]  # fmt: skip
    assert cli.main([str(a) for a in argv]) == 0
    out = json.loads((tmp_path / "rig.json").read_text())
    d = out["verdicts"]["right"]["distance"]
    assert d["verdict"] == "at_bound" and d["bound"] == 0.0 and d["text"].startswith("d < ")
    assert hp.distance < d["limit"] < np.inf
    d = out["verdicts"]["left"]["distance"]
    # against the stereo bound at the truth (the ratio and the glass given, normal and d free in each port)
    crb = calib.stereo_cramer_rao_bound(
        views.object_points,
        rig,
        np.array([np.ravel(r) for r, _ in views.poses_left]),
        np.array([np.ravel(t) for _, t in views.poses_left]),
        views.noise_px,
        free_left=("normal", "distance"),
        free_right=("normal", "distance"),
    )
    assert d["verdict"] == "determined"
    assert abs(d["value"] - hp.distance) < RIG_CRB_SIGMAS * crb.std["left_distance"]
    assert all(out["verdicts"][s]["thickness0"]["verdict"] == "held" for s in ("left", "right"))
    err = capsys.readouterr().err
    assert "left distance" in err and "right distance" in err and "at bound" in err


def test_implausible_ratio_is_a_warning_naming_the_port():
    """Two cameras above a liquid with r = 1.25 (not water): r is determined and flagged."""
    cams, cam_from_ref, _, d = multicam.water_surface_rig(2, seed=42, ratio=1.25)
    frames, *_ = multicam.charuco_frames(cams, cam_from_ref, 10, water_distance=d, seed=42)
    in_air = {n: (np.asarray(c.K), np.asarray(c.dist)) for n, c in cams.items()}
    res = calib.calibrate_rig(in_air, frames, shared_port=True)
    r = res.verdicts["shared"]["ratio"]
    assert r.kind == "determined" and not 1.30 <= r.value <= 1.36
    assert len(res.warnings) == 1 and res.warnings[0].startswith("shared: r = ")
    assert "outside [1.3, 1.36]" in res.verdict_table()


def test_a_line_of_corners_is_refused_naming_the_view_and_the_remedy():
    cam = flatport.RefractiveCamera(
        np.array([[800.0, 0, 640], [0, 800.0, 480], [0, 0, 1]]), np.zeros(5),
        flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333),
    )  # fmt: skip
    board = checkerboard_points(9, 6, 0.04)
    line = np.stack([np.linspace(0.0, 0.3, 54), np.zeros(54), np.zeros(54)], axis=1)
    assert collinear_views([board, line, line[:1]]) == [1, 2]
    objs = [board, line]
    t = np.array([-0.15, -0.1, 0.8])
    R = np.asarray(flatport.rotation_from_rvec(np.array([0.3, 0.2, 0.0])))
    imgs = [np.asarray(cam.project(board @ R.T + t)), np.asarray(cam.project(line + t))]
    with pytest.raises(ValueError) as err:
        calib.calibrate_housing(objs, imgs, cam.K, cam.dist)
    msg = str(err.value)
    assert "corners of view 1 are collinear" in msg and "does not fix the board's pose" in msg
    assert "Drop view 1" in msg and "information rank" in msg
    # a rig frame whose cameras together saw only a line is refused at the input check, naming the frame
    frames = [{"a": (board, imgs[0]), "b": (board, imgs[0])}, {"a": (line, imgs[1])}]
    in_air = {"a": (cam.K, cam.dist), "b": (cam.K, cam.dist)}
    with pytest.raises(
        ValueError, match=r"frames\[1\]: the corners its cameras saw are collinear.*drop frames"
    ):
        calib.calibrate_rig(in_air, frames)
