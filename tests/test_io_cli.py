"""`flatport convert` end to end, its one-line failures with nothing written, and the layering of flatport.io."""

import ast
from pathlib import Path

import numpy as np
import pytest

from flatport import io
from flatport.calib import Rig, StereoRig
from flatport.cli.main import main
from tests import io_helpers as h
from tests import tolerances as tol

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def tank_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ptv")
    io.write_openptv(h.tank_rig(distorted=True, centred=True), folder)
    return folder


def test_convert_chain_openptv_json_colmap_openptv(tmp_path, tank_folder, capsys):
    rig = io.read_openptv(tank_folder)
    assert main(["convert", "--from", "openptv", str(tank_folder), "--to", str(tmp_path / "rig.json")]) == 0
    assert "3 camera(s), 1280x1024" in capsys.readouterr().out
    assert (
        main(["convert", "--from", str(tmp_path / "rig.json"), "--to", "colmap", str(tmp_path / "model")])
        == 0
    )
    assert (
        main(
            [
                "convert",
                "--from",
                "colmap",
                str(tmp_path / "model"),
                "--to",
                "openptv",
                str(tmp_path / "ptv2"),
            ]
        )
        == 0
    )
    back = io.read_openptv(tmp_path / "ptv2")
    pts = h.scene_points(rig, n=50)
    for c in range(3):
        assert np.abs(h.pixels(back, c, pts) - h.pixels(rig, c, pts)).max() < tol.IO_ROUND_TRIP_PX
    assert (
        main(["convert", "--from", str(tmp_path / "rig.json"), "--to", "opencv", str(tmp_path / "s.yaml")])
        == 1
    )
    assert "holds 2 cameras; the input has 3: pick them with --cameras 0,1" in capsys.readouterr().err
    args = ["convert", "--from", str(tmp_path / "rig.json"), "--to", "opencv", str(tmp_path / "s.yaml")]
    assert main([*args, "--cameras", "2,0"]) == 0
    pair = io.read_opencv_stereo(tmp_path / "s.yaml")
    assert np.allclose(pair.R, rig.pair(2, 0).R, rtol=0, atol=1e-15) and pair.image_size == rig.image_size


def _fails(args, capsys, match):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and match in err, err
    return err


def test_convert_failures_are_one_line_and_write_nothing(tmp_path, tank_folder, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    ptv, out = ["--from", "openptv", str(tank_folder)], str(tmp_path / "p")
    board = ["--aquacal-board", "12x9,0.06,0.045,DICT_5X5_100"]
    for args, match in (
        ([*ptv, "--to", "aquacal", str(tmp_path / "out" / "c.json")], "--aquacal-board"),
        ([*ptv, "--to", "aquacal", str(tmp_path / "c.json"), *board], "slabs"),
        (["--from", "openptv", str(tmp_path / "nowhere"), "--to", str(tmp_path / "r.json")], "not a folder"),
        ([*ptv, "--to", str(tmp_path / "r.txt")], "name the format"),
        (["--from", "nosuch", str(tank_folder), "--to", str(tmp_path / "r.json")], "unknown format"),
        ([*ptv, "--to", "openptv", out, "--pixel-size-mm", "-1"], "--pixel-size-mm must be"),
        ([*ptv, "--to", "openptv", out, "--max-error-px", "nan"], "--max-error-px must be"),
        (["--from", str(bad), "--to", "colmap", str(tmp_path / "m")], "not valid JSON"),
    ):
        _fails(["convert", *args], capsys, match)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]  # nothing partial written


def test_convert_aquacal_and_targets(tmp_path, capsys):
    rig = h.down_rig()
    src = tmp_path / "calibration.json"
    io.write_aquacal(
        rig,
        src,
        board=dict(squares_x=12, squares_y=9, square_size=0.06, marker_size=0.045, dictionary="DICT_5X5_100"),
    )
    assert main(["convert", "--from", str(src), "--to", str(tmp_path / "rig.json")]) == 0  # its keys: aquacal
    back = io.read_rig(tmp_path / "rig.json", "flatport")
    pts = h.scene_points(rig, n=40, centre=(0.0, 0.0, 1.6), half=(0.3, 0.2, 0.4))
    in_aquacal = pts @ io.aquacal.aquacal_world_from_reference(rig).T  # its world: +z the water normal
    assert (
        max(np.abs(h.pixels(back, c, in_aquacal) - h.pixels(rig, c, pts)).max() for c in range(3))
        < tol.IO_ROUND_TRIP_PX
    )
    block = tmp_path / "calblock.txt"
    block.write_text("1 0 0 0\n2 40 0 -10\n3 40 25 12.5\n")
    assert (
        main(["convert", "--from", "openptv-target", str(block), "--to", "target", str(tmp_path / "t.txt")])
        == 0
    )
    assert (tmp_path / "t.txt").read_text().splitlines()[1] == "2 0.04 0.0 -0.01"
    assert (
        main(
            [
                "convert",
                "--from",
                "target",
                str(tmp_path / "t.txt"),
                "--to",
                "openptv-target",
                str(tmp_path / "b.txt"),
            ]
        )
        == 0
    )
    assert (tmp_path / "b.txt").read_text() == "1 0.0 0.0 0.0\n2 40.0 0.0 -10.0\n3 40.0 25.0 12.5\n"
    capsys.readouterr()
    _fails(
        ["convert", "--from", "openptv-target", str(block), "--to", str(tmp_path / "r.json")],
        capsys,
        "a target converts to",
    )


def _same_cameras(a, b, pts_cam):
    """The same lenses and ports (the pixels of camera-frame points) and the same relative poses: what a
    conversion keeps when it moves the reference frame (AquaCal's world, OpenPTV's origin in the water)."""
    for c in range(a.n_cameras):
        uv = np.asarray(a.cameras[c].project(pts_cam))
        assert (
            np.all(np.isfinite(uv))
            and np.abs(np.asarray(b.cameras[c].project(pts_cam)) - uv).max() < tol.IO_ROUND_TRIP_PX
        )
    for c in range(1, a.n_cameras):
        pa, pb = a.pair(0, c), b.pair(0, c)
        assert np.allclose(pa.R, pb.R, rtol=0, atol=1e-12) and np.allclose(pa.t, pb.t, rtol=0, atol=1e-12)


def test_convert_through_every_format(tmp_path, capsys):
    """opencv -> aquacal -> openptv -> colmap -> flatport -> opencv, and calibmar -> flatport -> colmap ->
    calibmar: each reader and each writer once through the CLI, the cameras unchanged at the end."""
    K = [
        np.array([[1200.0, 0.0, 640.0 + c], [0.0, 1201.0, 512.0 - c], [0.0, 0.0, 1.0]]) for c in range(2)
    ]  # lens 0 distorted about the sensor centre (OpenPTV: exact)
    rig = h.rig_behind_plane(
        [0.0, 0.0, 1.0],
        0.08,
        1.333,
        (),
        K,
        [[-0.1, 0.03, 1e-4, -2e-4], []],
        [[0, 0, 0], [0.12, 0, 0]],
        [[0, 0, 0], [0.0, -0.05, 0.01]],
        (1280, 1024),
    )
    src = tmp_path / "stereo.yaml"
    io.write_opencv_stereo(rig, src)
    board = ["--aquacal-board", "12x9,0.06,0.045,DICT_5X5_100"]
    for source, target in (
        ([str(src)], ["aquacal", "a.json"]),
        (["a.json"], ["openptv", "ptv"]),
        (["openptv", "ptv"], ["colmap", "model"]),
        (["colmap", "model"], ["flatport", "rig.json"]),
        (["rig.json"], ["opencv", "back.yaml"]),
    ):
        paths = [*source[:-1], str(tmp_path / source[-1])], [target[0], str(tmp_path / target[1])]
        extra = board if target[0] == "aquacal" else []
        assert main(["convert", "--from", *paths[0], "--to", *paths[1], *extra]) == 0, capsys.readouterr().err
    said = capsys.readouterr().out
    assert "AquaCal's world is the rig's reference frame turned" not in said  # the normal is +z already
    assert "OpenPTV needs its origin in the water" in said
    assert "two cameras: written as a stereo rig" in said  # what triangulate, match and dense read
    _same_cameras(rig, StereoRig.load(tmp_path / "rig.json"), np.c_[[0.1, -0.1], [0.05, 0.02], [1.0, 1.5]])
    pts_cam = np.c_[np.linspace(-0.3, 0.3, 15), np.linspace(0.2, -0.25, 15), np.linspace(0.6, 2.5, 15)]
    _same_cameras(rig, io.read_opencv_stereo(tmp_path / "back.yaml"), pts_cam)
    one = tmp_path / "one.yaml"
    io.write_calibmar(Rig(rig.cameras[:1], [np.eye(3)], [np.zeros(3)], rig.image_size), one)
    for args in (
        ["--from", "calibmar", str(one), "--to", str(tmp_path / "one.json")],
        ["--from", str(tmp_path / "one.json"), "--to", "colmap", str(tmp_path / "one_model")],
        [
            "--from",
            "colmap",
            str(tmp_path / "one_model"),
            "--to",
            "calibmar",
            str(tmp_path / "one_back.yaml"),
        ],
    ):
        assert main(["convert", *args]) == 0, capsys.readouterr().err
    _same_cameras(io.read_calibmar(one), io.read_calibmar(tmp_path / "one_back.yaml"), pts_cam)
    capsys.readouterr()
    _fails(
        ["convert", "--from", str(one), "--to", str(tmp_path / "x.json"), *board],
        capsys,
        "applies to --to aquacal",
    )
    sizeless = tmp_path / "sizeless.json"
    Rig(rig.cameras, rig.rotations, rig.translations).save(sizeless)
    to_colmap = ["convert", "--from", str(sizeless), "--to", "colmap", str(tmp_path / "m2")]
    _fails(
        to_colmap,
        capsys,
        "--to colmap needs the image size, which the input does not hold: give --image-size",
    )
    _fails([*to_colmap, "--image-size", "12x"], capsys, "--image-size '12x': expected WxH")
    _fails([*to_colmap, "--cameras", "0,5"], capsys, "--cameras 0,5: the input has cameras 0..1")
    assert main([*to_colmap, "--image-size", "1280x1024", "--cameras", "1"]) == 0
    one_back = io.read_colmap(tmp_path / "m2")
    assert one_back.image_size == (1280, 1024) and one_back.n_cameras == 1
    _same_cameras(Rig(rig.cameras[1:], rig.rotations[1:], rig.translations[1:]), one_back, pts_cam)
    _fails(
        [
            "convert",
            "--from",
            str(tmp_path / "rig.json"),
            "--to",
            "colmap",
            str(tmp_path / "m3"),
            "--image-size",
            "640x480",
        ],
        capsys,
        "--image-size 640x480: the input says 1280x1024",
    )
    _fails(
        ["convert", "--from", str(tmp_path / "rig.json"), "--to", "calibmar", str(tmp_path / "c.yaml")],
        capsys,
        "--to calibmar holds 1 camera; the input has 2: pick one with --cameras 0",
    )


def _imported(path):
    """The absolute module names that the file at `path` (a module of the package flatport) imports."""
    rel = path.relative_to(ROOT).with_suffix("").parts
    package = ["flatport", *rel[1:]] if rel[0] == "flatport" else ["flatport", *rel]
    package = package[:-1]  # a module's package, or an __init__'s own
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            names += [module, *(f"{module}.{a.name}" for a in node.names)]
    return names


def test_flatport_io_is_a_layer_above_calib():
    """Nothing in the core or in calib imports flatport.io (absolute or relative), so `import flatport` and
    `import flatport.calib` do not load it."""
    files = [p for folder in ("flatport", "calib") for p in (ROOT / folder).rglob("*.py")]
    files = [p for p in files if p.relative_to(ROOT).parts[:2] != ("flatport", "io")]
    assert len(files) > 20
    for path in files:
        bad = [n for n in _imported(path) if n == "flatport.io" or n.startswith("flatport.io.")]
        assert not bad, (path, bad)
    assert "flatport.io._common.bad" in _imported(
        ROOT / "flatport" / "io" / "colmap.py"
    )  # relative, resolved
    assert list(io.FORMATS) == ["flatport", "openptv", "colmap", "calibmar", "aquacal", "opencv"]
