"""Fuzz suite of the CLI commands (issue 12): each example runs the real command (`flatport.cli.main.main`) in a
fresh temporary folder on malformed files (rig JSON with keys dropped or replaced, CSVs of random lines, corners
and intrinsics documents, image folders of garbage) and random option values. Every example ends in exit 0
with its outputs written, exit 1 with one line on stderr and the folder unchanged, or argparse's exit 2 (a
usage error); never exit 3 (an unexpected exception), a traceback, or a temporary file left behind.
`pytest -m slow tests/test_fuzz_cli.py` runs 200 examples per command.
"""

import contextlib
import io
import json
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import event
from hypothesis import strategies as st

from flatport.cli import main as cli
from flatport.data_synth.rig import stereo_rig, stereo_scene_points

from .fuzz_strategies import MAGNITUDE, fuzz, rig_docs

RIG = stereo_rig(baseline=0.3)
PIXELS = stereo_scene_points(RIG, 5, depth=(1.0, 3.0), seed=3, noise_px=0.0)


def _snapshot(folder):
    return {
        p.relative_to(folder).as_posix(): (p.stat().st_mtime_ns, p.stat().st_size) for p in folder.rglob("*")
    }


def _run(folder, argv):
    """(exit status, stderr) of the command; the checks every example must pass."""
    before = _snapshot(folder)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as stop:  # argparse: usage errors
            rc = stop.code
    text = err.getvalue()
    after = _snapshot(folder)
    event(f"{argv[0]}: exit {rc}")
    assert rc in (0, 1, 2), f"exit {rc}: {text}"
    assert "Traceback" not in text, text
    assert not [p for p in after if ".tmp" in p], f"temporary files left: {sorted(after)}"
    if rc == 1:
        lines = [x for x in text.splitlines() if x.strip()]
        assert len(lines) == 1 and ": error: " in lines[0], text
    if rc != 0:
        assert after == before, f"a failed command changed the folder: {sorted(set(after) ^ set(before))}"
    return rc, text


NUMBER_TEXT = st.one_of(
    MAGNITUDE.map(repr), st.sampled_from(["nan", "", "inf", "-inf", "1e999", "x", "1,2", " 3 "])
)


@st.composite
def csv_text(draw, ids, uv, header=("id", "u", "v")):
    """A CSV of the observations with random damage: lines dropped, duplicated, replaced by random fields."""
    lines = [",".join(header)] if draw(st.booleans()) else []
    for pid, (u, v) in zip(ids, uv, strict=True):
        lines.append(f"{pid},{float(u)!r},{float(v)!r}")
    for _ in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(["drop", "dup", "junk", "comment", "blank", "fields", "unicode"]))
        k = draw(st.integers(0, max(len(lines) - 1, 0)))
        if kind == "drop" and lines:
            lines.pop(k)
        elif kind == "dup" and lines:
            lines.insert(k, lines[k])
        elif kind == "junk":
            lines.insert(k, ",".join([draw(st.text(max_size=3).filter(lambda s: "," not in s and "\n" not in s))]
                                     + [draw(NUMBER_TEXT) for _ in range(2)]))  # fmt: skip
        elif kind == "comment":
            lines.insert(k, "# " + draw(st.text(max_size=10)))
        elif kind == "blank":
            lines.insert(k, "")
        elif kind == "fields":
            lines.insert(k, ",".join(draw(st.lists(NUMBER_TEXT, max_size=5))))
        else:
            lines.insert(k, "p\u00e9,1,2")
    text = "\n".join(lines) + "\n"
    return text.encode() if draw(st.floats(0, 1)) < 0.95 else b"\xff\xfe\x00garbage"


@st.composite
def triangulate_case(draw):
    ids = [f"p{i}" for i in range(len(PIXELS.true_pixels_left))]
    rig = draw(rig_docs(RIG)) if draw(st.booleans()) else None
    left = draw(csv_text(ids, PIXELS.true_pixels_left))
    right = draw(csv_text(ids, PIXELS.true_pixels_right))
    pairs = draw(st.sampled_from([None, "id_a,id_b\np0,p1\n", "p0,p9\n", "p0\n", "p0,p1\np2,p3\n"]))
    out = draw(st.sampled_from(["pts.csv", "pts.ply", "pts.txt", "nodir/pts.csv", "existing_dir", "pts.CSV"]))
    opts = []
    if draw(st.booleans()):
        opts += ["--method", draw(st.sampled_from(["midpoint", "refined", "dlt"]))]
    if draw(st.booleans()):
        opts += ["--sigma-px", draw(st.sampled_from(["0.2", "0", "-1", "nan", "x", "1e308"]))]
    if draw(st.booleans()):
        opts += ["--chunk-rows", draw(st.sampled_from(["2", "0", "-5", "x", "1000000"]))]
    if pairs is not None and draw(st.booleans()):
        opts += [
            "--lengths",
            draw(st.sampled_from(["l.csv", "nodir/l.csv", "pts.csv", "l.txt", "existing_dir"])),
        ]
    return rig, left, right, pairs, out, opts


def _triangulate_body(case):
    rig, left, right, pairs, out, opts = case
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "existing_dir").mkdir()
        if rig is None:
            from flatport.calib import StereoRig

            StereoRig(RIG.left, RIG.right, RIG.R, RIG.t).save(d / "rig.json")
        else:
            (d / "rig.json").write_text(json.dumps(rig))
        (d / "L.csv").write_bytes(left)
        (d / "R.csv").write_bytes(right)
        argv = ["triangulate", "--rig", d / "rig.json", "--left", d / "L.csv", "--right", d / "R.csv",
                "--out", d / out, "--quiet", *[d / o if o.endswith((".csv", ".txt")) or o == "existing_dir" else o
                                               for o in opts]]  # fmt: skip
        if pairs is not None:
            (d / "pairs.csv").write_text(pairs)
            argv += ["--pairs", d / "pairs.csv"]
        rc, _ = _run(d, argv)
        if rc == 0:
            written = (d / out).read_text().splitlines()
            assert written and (written[0].startswith("id,x,y,z") or written[0] == "ply")


test_triangulate_command, test_triangulate_command_slow = fuzz(_triangulate_body, triangulate_case())


@st.composite
def corners_doc(draw, stereo):
    """A corners document of two views of 5 corners (so an intact one is refused for its corner count, below
    MIN_CORNERS = 6: no example runs the calibration; since issue 11's item 3 two views are not refused for
    their number) with random damage to its structure, K and dist."""
    rng = np.random.default_rng(draw(st.integers(0, 5)))
    view = lambda k: {
        "name": f"v{k}",
        "object_points": np.c_[rng.uniform(0, 0.2, (5, 2)), np.zeros(5)].tolist(),
        **(
            {"image_points_left": rng.uniform(0, 900, (5, 2)).tolist(), "image_points_right": rng.uniform(0, 900, (5, 2)).tolist()}
            if stereo
            else {"image_points": rng.uniform(0, 900, (5, 2)).tolist()}
        ),
    }  # fmt: skip
    K = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 480.0], [0.0, 0.0, 1.0]]
    doc = {"views": [view(0), view(1)], **({"K1": K, "K2": K} if stereo else {"K": K, "dist": []})}
    junk = st.one_of(
        st.none(), st.text(max_size=3), MAGNITUDE, st.just([[1, 2], [3]]), st.just([1, 2, 3]), st.just({})
    )
    for _ in range(draw(st.integers(0, 2))):
        key = draw(st.sampled_from(["views", "K", "K1", "dist", "K2", "view", "points"]))
        views = doc.get("views")
        if key in ("view", "points") and not (isinstance(views, list) and len(views) == 2):
            continue  # the views were already removed or replaced
        if key == "view":
            views[0] = draw(junk)
        elif key == "points":
            v = views[1]
            if isinstance(v, dict):
                v[draw(st.sampled_from(sorted(v)))] = draw(junk)
        elif draw(st.booleans()):
            doc.pop(key, None)
        else:
            doc[key] = draw(junk)
    return doc if draw(st.floats(0, 1)) < 0.95 else [doc]


@st.composite
def calibrate_case(draw):
    stereo = draw(st.booleans())
    source = draw(st.sampled_from(["corners", "corners", "images"]))
    opts = []
    for option, values in (
        ("--ratio", ["1.333", "-1.333", "0", "nan", "abc"]),
        ("--layer", ["0.01:1.49", "0.01:-1", "x", "0.01"]),
        ("--fix", ["normal", "tilt"]),
        ("--yaml", ["r.yaml", "nodir/r.yaml", "r.txt", "out.json"]),
        ("--plots", ["plots", "afile.txt"]),
        ("--square", ["0.03", "-1", "nan"]),
        ("--board", ["9x6", "0x0", "1x1", "charuco:5x7", "axb"]),
    ):
        if draw(st.floats(0, 1)) < 0.3:
            opts += [option, draw(st.sampled_from(values))]
    out = draw(st.sampled_from(["out.json", "existing_dir", "nodir/out.json"]))
    if source == "corners":
        return stereo, ("corners", draw(corners_doc(stereo))), out, opts
    files = draw(st.lists(st.sampled_from(["garbage", "tiny_png", "text", "empty"]), max_size=4))
    intr = draw(st.sampled_from([{"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}, {"dist": []}, [1], "x",
                                 {"K1": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}]))  # fmt: skip
    return stereo, ("images", files, intr), out, opts


def _write_images(folder, kinds):
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    for k, kind in enumerate(kinds):
        path = folder / f"v{k}.png"
        if kind == "garbage":
            path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(40)))
        elif kind == "tiny_png":
            plt.imsave(path, np.zeros((1, 1)), cmap="gray")
        elif kind == "text":
            (folder / f"v{k}.txt").write_text("not an image")
        else:
            path.write_bytes(b"")


def _calibrate_body(case):
    stereo, source, out, opts = case
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "existing_dir").mkdir()
        (d / "afile.txt").write_text("x")
        argv = ["calibrate-stereo" if stereo else "calibrate", "--out", d / out, "--quiet"]
        if source[0] == "corners":
            (d / "c.json").write_text(json.dumps(source[1]))
            argv += ["--corners", d / "c.json"]
        else:
            _, kinds, intr = source
            if stereo:
                _write_images(d / "imgs" / "left", kinds)
                _write_images(d / "imgs" / "right", kinds)
            else:
                _write_images(d / "imgs", kinds)
            (d / "intr.json").write_text(json.dumps(intr))
            argv += ["--images", d / "imgs", "--intrinsics", d / "intr.json"]
        for option, value in zip(opts[::2], opts[1::2], strict=True):
            argv += [option, d / value if option in ("--yaml", "--plots") else value]
        rc, _ = _run(d, argv)
        assert rc != 0, "an example meant to be refused was calibrated"


test_calibrate_command, test_calibrate_command_slow = fuzz(_calibrate_body, calibrate_case())


@st.composite
def image_command_case(draw):
    command = draw(st.sampled_from(["match", "dense", "calibrate-in-air"]))
    kinds = draw(
        st.lists(st.sampled_from(["garbage", "tiny_png", "text", "empty", "noise"]), min_size=1, max_size=3)
    )
    rig = draw(rig_docs(RIG)) if draw(st.booleans()) else None
    out = draw(st.sampled_from(["out.ply", "out.csv", "out.json", "existing_dir", "nodir/o.ply", "out.png"]))
    extra = draw(st.sampled_from([[], ["--depth-range", "2", "1"], ["--window", "4"], ["--ratio", "-1"],
                                  ["--board", "0x0", "--square", "0.03"], ["--board", "9x6", "--square", "nan"],
                                  ["--depth", "d.txt"], ["--max-features", "0"], ["--distortion", "7"]]))  # fmt: skip
    return command, kinds, rig, out, extra


def _image_command_body(case):
    import matplotlib.pyplot as plt

    command, kinds, rig, out, extra = case
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "existing_dir").mkdir()
        _write_images(d / "imgs", [k if k != "noise" else "tiny_png" for k in kinds])
        if "noise" in kinds:
            plt.imsave(d / "imgs" / "noise.png", np.random.default_rng(0).uniform(size=(24, 32)), cmap="gray")
        files = sorted((d / "imgs").iterdir())
        if command == "calibrate-in-air":
            argv = [command, "--images", d / "imgs", "--out", d / out, "--quiet", *extra]
        else:
            from flatport.calib import StereoRig

            if rig is None:
                StereoRig(RIG.left, RIG.right, RIG.R, RIG.t).save(d / "rig.json")
            else:
                (d / "rig.json").write_text(json.dumps(rig))
            left, right = files[0], files[-1]
            argv = [command, "--rig", d / "rig.json", "--left", left, "--right", right, "--out", d / out]
            argv += [d / x if x.endswith(".txt") else x for x in extra]
            if command == "dense":
                argv.append("--quiet")
        if "--board" not in extra and command == "calibrate-in-air":
            argv += ["--board", "9x6", "--square", "0.03"]
        _run(d, argv)


test_image_commands, test_image_commands_slow = fuzz(_image_command_body, image_command_case())


def _demo_body(out_kind, views):
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "afile").write_text("x")
        out = {"file": d / "afile", "nodir": d / "no" / "dir" / "demo", "dir": d / "demo"}[out_kind]
        rc, _ = _run(d, ["demo", "--out", out, "--views", views])
        assert rc != 0


test_demo_command, test_demo_command_slow = fuzz(
    _demo_body, st.sampled_from(["file", "nodir", "dir"]), st.sampled_from(["-1", "0", "2", "x", "2.5"])
)
