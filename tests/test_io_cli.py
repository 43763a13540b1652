"""`flatport convert` end to end, its one-line failures with nothing written, and the layering of flatport.io."""

import ast
from pathlib import Path

import numpy as np
import pytest

from flatport import io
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
    assert "holds two cameras; the rig has 3" in capsys.readouterr().err


def _fails(args, capsys, match):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and match in err, err
    return err


def test_convert_failures_are_one_line_and_write_nothing(tmp_path, tank_folder, capsys):
    out = tmp_path / "out"
    _fails(
        ["convert", "--from", "openptv", str(tank_folder), "--to", "aquacal", str(out / "c.json")],
        capsys,
        "--aquacal-board",
    )
    _fails(
        [
            "convert",
            "--from",
            "openptv",
            str(tank_folder),
            "--to",
            "aquacal",
            str(tmp_path / "c.json"),
            "--aquacal-board",
            "12x9,0.06,0.045,DICT_5X5_100",
        ],
        capsys,
        "slabs",
    )
    _fails(
        ["convert", "--from", "openptv", str(tmp_path / "nowhere"), "--to", str(tmp_path / "r.json")],
        capsys,
        "not a folder",
    )
    _fails(
        ["convert", "--from", "openptv", str(tank_folder), "--to", str(tmp_path / "r.txt")],
        capsys,
        "name the format",
    )
    _fails(
        ["convert", "--from", "nosuch", str(tank_folder), "--to", str(tmp_path / "r.json")],
        capsys,
        "unknown format",
    )
    _fails(
        [
            "convert",
            "--from",
            "openptv",
            str(tank_folder),
            "--to",
            "openptv",
            str(tmp_path / "p"),
            "--pixel-size-mm",
            "-1",
        ],
        capsys,
        "--pixel-size-mm must be",
    )
    _fails(
        [
            "convert",
            "--from",
            "openptv",
            str(tank_folder),
            "--to",
            "openptv",
            str(tmp_path / "p"),
            "--max-error-px",
            "nan",
        ],
        capsys,
        "--max-error-px must be",
    )
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    _fails(["convert", "--from", str(bad), "--to", "colmap", str(tmp_path / "m")], capsys, "not valid JSON")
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
