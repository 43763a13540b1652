"""The CLI's failure path (issue 12): one line on stderr and a non-zero exit for what a command expects to go
wrong, a bug report line (exit 3, traceback only under --debug) for what it does not, output paths checked
before the work, all outputs written together, no temporary file left, rig and intrinsics files refused when
read. Every case runs the real command (`flatport.cli.main.main`) in a temporary folder.
"""

import json
import os

import numpy as np
import pytest

from flatport.cli import main as cli
from flatport.data_synth.rig import stereo_rig, stereo_scene_points
from tests.helpers import calibrated_rig

EXIT_FAILURE, EXIT_BUG = 1, 3


def _files_in(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    syn = stereo_rig(baseline=0.3)
    calibrated_rig(syn).save(d / "rig.json")
    sp = stereo_scene_points(syn, 6, depth=(1.0, 3.0), seed=2, noise_px=0.0)
    for name, uv in (("L.csv", sp.true_pixels_left), ("R.csv", sp.true_pixels_right)):
        (d / name).write_text(
            "id,u,v\n" + "".join(f"p{i},{float(u)!r},{float(v)!r}\n" for i, (u, v) in enumerate(uv))
        )
    (d / "pairs.csv").write_text("id_a,id_b\np0,p1\n")
    # a corners file the calibration would accept (the failures below happen before it runs)
    views = [
        dict(name=f"v{k}", object_points=np.c_[np.random.default_rng(k).uniform(0, 0.2, (8, 2)), np.zeros(8)].tolist(),
             image_points=np.random.default_rng(k).uniform(100, 900, (8, 2)).tolist())
        for k in range(3)
    ]  # fmt: skip
    (d / "corners.json").write_text(json.dumps(dict(K=np.asarray(syn.left.K).tolist(), dist=[], views=views)))
    return d


def _run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    return rc, err


def _one_line_failure(rc, err, fragment):
    assert rc == EXIT_FAILURE, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert fragment in lines[0], lines[0]


def _tri(d, out, *extra):
    return ["triangulate", "--rig", d / "rig.json", "--left", d / "L.csv", "--right", d / "R.csv", "--out", out,
            "--quiet", *extra]  # fmt: skip


def test_lengths_in_missing_folder_fails_first_and_keeps_the_old_points(scene, tmp_path, capsys):
    """`--lengths nodir/l.csv` replaced the points file, then failed."""
    out = tmp_path / "pts.csv"
    out.write_text("old\n")
    rc, err = _run(
        capsys, *_tri(scene, out, "--pairs", scene / "pairs.csv", "--lengths", tmp_path / "nodir/l.csv")
    )
    _one_line_failure(rc, err, "does not exist")
    assert out.read_text() == "old\n"
    assert _files_in(tmp_path) == ["pts.csv"]


def test_out_naming_a_folder_leaves_no_temporary_file(scene, tmp_path, capsys):
    """`--out <directory>` left a stray .tmp file."""
    folder = tmp_path / "here.csv"
    folder.mkdir()
    rc, err = _run(capsys, *_tri(scene, folder))
    _one_line_failure(rc, err, "is a folder")
    assert _files_in(tmp_path) == ["here.csv"]


def test_out_under_a_regular_file(scene, tmp_path, capsys):
    """The output check as any user, root included (no permission bit stops root): a folder that is a file."""
    (tmp_path / "afile").write_text("x")
    rc, err = _run(capsys, *_tri(scene, tmp_path / "afile" / "p.csv"))
    _one_line_failure(rc, err, "is a file, not a folder")
    assert _files_in(tmp_path) == ["afile"] and (tmp_path / "afile").read_text() == "x"


@pytest.mark.skipif(
    hasattr(os, "geteuid") and os.geteuid() == 0,
    reason="root writes through permission bits; test_out_under_a_regular_file runs the output check as root",
)
def test_out_in_a_folder_that_cannot_be_written(scene, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc, err = _run(capsys, *_tri(scene, ro / "p.csv"))
    finally:
        ro.chmod(0o700)
    _one_line_failure(rc, err, "not writable")


def test_both_outputs_are_written_together(scene, tmp_path, capsys):
    out = tmp_path / "pts.csv"
    rc, _ = _run(capsys, *_tri(scene, out, "--pairs", scene / "pairs.csv"))
    assert rc == 0
    assert _files_in(tmp_path) == ["pts.csv", "pts_lengths.csv"]


def _bad_rig(scene, tmp_path, edit):
    doc = json.loads((scene / "rig.json").read_text())
    doc = edit(doc)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(doc))
    return path


def _drop(key):
    def edit(doc):
        del doc[key]
        return doc

    return edit


def _set(path, value):
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        return doc

    return edit


@pytest.mark.parametrize(
    "edit, fragment",
    [
        (lambda doc: [doc], "JSON object"),
        (_drop("t"), "missing key"),
        (_drop("left"), "missing key"),
        (_set(("left", "port", "ratio"), "1.333"), "ratio"),
        (_set(("t",), [float("nan"), 0.0, 0.0]), "t must be finite"),
        (_set(("R",), np.diag([1.0, 1.0, -1.0]).tolist()), "reflection"),
        (_set(("left", "port", "normal"), [0, 0, 0]), "normal"),
        (_set(("right", "port", "distance"), -0.05), "distance"),
        (_set(("left", "K"), None), "K"),
        (_set(("left",), "a"), "left"),
    ],
)
def test_a_rig_that_cannot_be_right_is_refused_when_read(scene, tmp_path, capsys, edit, fragment):
    """A rig JSON that is a list, lacks a key, has a string ratio, a NaN t, a reflection: refused in one line,
    nothing written (before: tracebacks, or every row invalid and exit 0)."""
    rig = _bad_rig(scene, tmp_path, edit)
    out = tmp_path / "p.csv"
    argv = _tri(scene, out)
    argv[2] = rig
    rc, err = _run(capsys, *argv)
    _one_line_failure(rc, err, fragment)
    assert not out.exists()


def test_binary_input_csv(scene, tmp_path, capsys):
    bad = tmp_path / "L.csv"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    argv = _tri(scene, tmp_path / "p.csv")
    argv[4] = bad
    rc, err = _run(capsys, *argv)
    _one_line_failure(rc, err, "not a UTF-8 text")


@pytest.mark.parametrize(
    "extra, fragment",
    [
        (["--ratio", "-1.333"], "--ratio must be"),
        (["--ratio", "nan"], "--ratio must be"),
        (["--yaml", "{tmp}/bad/r.yaml"], "does not exist"),
        (["--yaml", "{tmp}/r.txt"], ".yaml"),
        (["--out", "{tmp}"], "is a folder"),
        (["--plots", "{tmp}/p.csv"], "not a folder"),
        (["--layer", "0.01:-1"], "--layer"),
    ],
)
def test_calibrate_refuses_bad_options_before_the_work(scene, tmp_path, capsys, extra, fragment):
    """--ratio -1.333 reported "got nan"; --yaml in a missing folder was found only after the calibration,
    with the result JSON already written."""
    (tmp_path / "p.csv").write_text("a file where --plots wants a folder\n")
    extra = [x.replace("{tmp}", str(tmp_path)) for x in extra]
    argv = ["calibrate", "--corners", scene / "corners.json", "--out", tmp_path / "res.json", "--quiet"]
    rc, err = _run(capsys, *argv, *extra)
    _one_line_failure(rc, err, fragment)
    assert _files_in(tmp_path) == ["p.csv"]


@pytest.mark.parametrize(
    "doc, fragment",
    [
        ({"dist": []}, "no camera matrix"),
        ({"K": [[1, 0], [0, 1]]}, "K must have shape (3, 3)"),
        ({"K": "K"}, "K"),
        ({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": [0.1, 0.2]}, "dist"),
        ([1, 2], "expected a mapping"),
        ({"K": [[500, 0, 320], [0, float("nan"), 240], [0, 0, 1]]}, "finite"),
        ({"K": [[-500, 0, 320], [0, 500, 240], [0, 0, 1]]}, "fx"),
    ],
)
def test_calibrate_refuses_intrinsics_that_cannot_be_right(scene, tmp_path, capsys, doc, fragment):
    """Intrinsics without K crashed with a KeyError."""
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    (tmp_path / "intr.json").write_text(json.dumps(doc))
    argv = ["calibrate", "--images", imgs, "--board", "9x6", "--square", "0.03", "--intrinsics",
            tmp_path / "intr.json", "--out", tmp_path / "res.json", "--quiet"]  # fmt: skip
    rc, err = _run(capsys, *argv)
    _one_line_failure(rc, err, fragment)
    assert not (tmp_path / "res.json").exists()


@pytest.mark.parametrize("board", ["0x0", "1x1", "9", "axb"])
def test_calibrate_refuses_a_board_that_cannot_be_detected(scene, tmp_path, capsys, board):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    (tmp_path / "intr.json").write_text(json.dumps({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}))
    argv = ["calibrate", "--images", imgs, "--board", board, "--square", "0.03", "--intrinsics",
            tmp_path / "intr.json", "--out", tmp_path / "res.json", "--quiet"]  # fmt: skip
    rc, err = _run(capsys, *argv)
    _one_line_failure(rc, err, "--board")


@pytest.mark.parametrize("content", [b"not a png at all", b"\x89PNG\r\n\x1a\n" + b"\0" * 20, "tiny"])
def test_calibrate_with_corrupt_or_tiny_images(scene, tmp_path, capsys, content):
    """A corrupt or 1x1 image was a traceback."""
    import matplotlib.pyplot as plt

    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k in range(3):
        if content == "tiny":
            plt.imsave(imgs / f"v{k}.png", np.zeros((1, 1)), cmap="gray")
        else:
            (imgs / f"v{k}.png").write_bytes(content)
    (tmp_path / "intr.json").write_text(json.dumps({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}))
    argv = ["calibrate", "--images", imgs, "--board", "9x6", "--square", "0.03", "--intrinsics",
            tmp_path / "intr.json", "--out", tmp_path / "res.json", "--quiet"]  # fmt: skip
    rc, err = _run(capsys, *argv)
    _one_line_failure(rc, err, "v0.png" if content != "tiny" else "views")
    assert not (tmp_path / "res.json").exists()


def test_an_unexpected_exception_is_a_bug_with_traceback_only_under_debug(
    scene, tmp_path, capsys, monkeypatch
):
    import flatport.cli.triangulate as tri

    def broken(*_a, **_k):
        raise RuntimeError("something flatport did not expect")

    monkeypatch.setattr(tri, "read_observations", broken)
    rc, err = _run(capsys, *_tri(scene, tmp_path / "p.csv"))
    assert rc == EXIT_BUG and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "bug" in err and "--debug" in err
    rc, err = _run(capsys, "--debug", *_tri(scene, tmp_path / "p.csv"))
    assert rc == EXIT_BUG and "Traceback" in err and "RuntimeError" in err
    rc, err = _run(capsys, *_tri(scene, tmp_path / "p.csv"), "--debug")
    assert rc == EXIT_BUG and "Traceback" in err
    assert _files_in(tmp_path) == []


def test_outputs_commit_is_all_or_nothing(tmp_path):
    from flatport.cli import _io

    (tmp_path / "a.txt").write_text("before\n")
    outputs = _io.Outputs()
    outputs.add_text(tmp_path / "a.txt", "after\n")
    outputs.add_text(tmp_path / "new" / "b.txt", "b\n")

    def fail(_tmp):
        raise OSError("disk full")

    outputs.add_file(tmp_path / "c.yaml", fail)
    with pytest.raises(OSError, match="disk full"):
        outputs.commit()
    assert _files_in(tmp_path) == ["a.txt"] and (tmp_path / "a.txt").read_text() == "before\n"
    ok = _io.Outputs()
    ok.add_text(tmp_path / "a.txt", "after\n")
    ok.add_text(tmp_path / "new" / "b.txt", "b\n")
    ok.commit()
    assert _files_in(tmp_path) == ["a.txt", "new", "new/b.txt"]
    assert (tmp_path / "a.txt").read_text() == "after\n"
