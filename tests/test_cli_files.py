"""The files the CLI writes (issue 22): JSON without NaN, the umask's mode, no stale temporary files; and the
image decoders' silence (a damaged image is the caller's one ValueError line, nothing else on stderr)."""

import contextlib
import io
import json
import os
import signal
import stat
import subprocess
import sys
import tempfile

import numpy as np
import pytest
from hypothesis import strategies as st

from flatport import atomic, calib, opencv_adapter
from flatport.cli import _io
from flatport.cli import main as cli
from flatport.data_synth.rig import stereo_rig

from .fuzz_strategies import fuzz


def _strict(text):
    """json.loads that refuses NaN, Infinity and -Infinity (which are not JSON)."""

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


@contextlib.contextmanager
def _umask(mask):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path):
    return stat.S_IMODE(path.stat().st_mode)


def test_json_outputs_write_null_for_values_that_are_not_finite(tmp_path):
    import jax.numpy as jnp

    doc = {
        "rms": np.float64(0.3),
        "std": {"ratio": np.nan, "d": 1e-4},
        "limit": np.inf,
        "v": jnp.asarray([1.0, jnp.nan]),
    }
    out = _io.Outputs()
    out.add_json(tmp_path / "r.json", doc)
    out.commit()
    back = _strict((tmp_path / "r.json").read_text())
    assert back == {"rms": 0.3, "std": {"ratio": None, "d": 1e-4}, "limit": None, "v": [1.0, None]}


def test_a_result_document_with_nulls_reads_back_as_its_rig(tmp_path):
    rig = stereo_rig(baseline=0.3)
    srig = calib.StereoRig(rig.left, rig.right, rig.R, rig.t)
    out = _io.Outputs()
    out.add_json(tmp_path / "result.json", {"rig": srig.to_dict(), "std": {"ratio": np.nan}, "rms_px": 0.2})
    out.commit()
    back = calib.StereoRig.load(tmp_path / "result.json")
    assert np.array_equal(np.asarray(back.t), np.asarray(srig.t))
    assert _strict((tmp_path / "result.json").read_text())["std"]["ratio"] is None


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_every_writer_gives_the_mode_the_umask_implies(tmp_path, mask):
    """tempfile.mkstemp's 0600 survived the rename: colleagues could not read the results."""
    from flatport.cli import triangulate_stream

    rig = stereo_rig(baseline=0.3)
    want = 0o666 & ~mask
    with _umask(mask):
        out = _io.Outputs()
        out.add_json(tmp_path / "a.json", {"x": 1})
        out.add_file(tmp_path / "a.yaml", lambda tmp: opencv_adapter.write_yaml(tmp, {"K": np.eye(3)}))
        out.add_text(tmp_path / "sub" / "a.csv", "id\n")
        out.commit()
        calib.StereoRig(rig.left, rig.right, rig.R, rig.t).save(tmp_path / "rig.json")
        atomic.write_text(tmp_path / "b.txt", "x")
        triangulate_stream._write_parts(tmp_path / "p.csv", iter([]))
    for name in ("a.json", "a.yaml", "sub/a.csv", "rig.json", "b.txt", "p.csv"):
        assert _mode(tmp_path / name) == want, (name, oct(_mode(tmp_path / name)))
    assert sorted(p.name for p in tmp_path.iterdir() if ".tmp" in p.name) == []


def test_a_killed_runs_temporary_file_is_removed_by_the_next_run_and_a_live_ones_kept(tmp_path):
    target = tmp_path / "points.csv"
    # a real run killed mid-write (SIGKILL: no cleanup of its own); flatport/_atomic.py is loaded by itself
    # (it needs only the standard library), so the process starts in milliseconds, not with JAX
    code = (
        "import importlib.util as u, os, signal, sys; s = u.spec_from_file_location('a', sys.argv[2]); "
        "a = u.module_from_spec(s); s.loader.exec_module(a); t = a.temporary_beside(sys.argv[1]); "
        "open(t, 'w').write('half'); os.kill(os.getpid(), signal.SIGKILL)"
    )
    run = subprocess.run([sys.executable, "-c", code, str(target), atomic.__file__], capture_output=True)
    assert run.returncode == -signal.SIGKILL
    stale = [p for p in tmp_path.iterdir() if ".tmp" in p.name]
    assert len(stale) == 1 and atomic.stale_temporaries(target) == stale
    # another run writing there now (a live process: this one's parent) keeps its file
    live = tmp_path / f".points.csv.{os.getppid()}-0a1b2c3d.tmp.csv"
    live.write_text("busy")
    other = tmp_path / ".other.csv.1-00.tmp.csv"  # another target's: not ours to remove
    other.write_text("x")
    out = _io.Outputs()
    out.add_text(target, "id,x\n")
    out.commit()
    assert not stale[0].exists() and live.exists() and other.exists()
    assert target.read_text() == "id,x\n"


# ------------------------------------------------------------------ damaged images

_FORMATS = ("png", "jpg", "bmp", "tif")


def _image_bytes(fmt):
    """An image of the format encoded by OpenCV (24 x 32, 8-bit grey)."""
    img = (np.random.default_rng(1).uniform(size=(24, 32)) * 255).astype(np.uint8)
    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/i.{fmt}"
        opencv_adapter.write_image(path, img)
        with open(path, "rb") as f:
            return f.read()


IMAGES = {fmt: _image_bytes(fmt) for fmt in _FORMATS}


@contextlib.contextmanager
def _fd2_captured(sink):
    """The process's stderr (file descriptor 2, where C libraries write) into `sink` (a list of str)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as f:
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            f.seek(0)
            sink.append(f.read().decode("utf-8", "replace"))


@st.composite
def damaged_images(draw):
    fmt = draw(st.sampled_from(_FORMATS))
    data = bytearray(IMAGES[fmt])
    kind = draw(st.sampled_from(["truncated", "corrupted"]))
    if kind == "truncated":
        data = data[: draw(st.integers(1, len(data) - 1))]
    else:
        at = draw(st.integers(0, len(data) - 8))
        data[at : at + 8] = draw(st.binary(min_size=8, max_size=8))
    return fmt, kind, bytes(data)


def _damaged_image_body(case):
    """A damaged image is one ValueError and nothing on stderr. OpenCV's log lines ([ERROR] imread_ ..., [ WARN] read_chunk ...) and libjpeg's "Premature end of JPEG
    file" went to the terminal before flatport's own line. A truncated image is refused (libjpeg returned
    a truncated JPEG with its missing part grey); a corrupted one is refused or read, never half-said."""
    fmt, kind, data = case
    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/v.{fmt}"
        with open(path, "wb") as f:
            f.write(data)
        said = []
        with _fd2_captured(said):
            try:
                img = opencv_adapter.read_image_gray(path)
            except ValueError as err:
                img = None
                assert path in str(err) and "\n" not in str(err)
    assert said == [""], said
    if kind == "truncated":
        assert img is None, f"a truncated {fmt} was read"
    if img is not None:
        assert img.dtype == np.uint8 and img.ndim == 2


# decoding takes milliseconds: 60 examples in the default run, 200 under -m slow
test_a_damaged_image_is_one_value_error_and_nothing_on_stderr, test_damaged_images_slow = fuzz(
    _damaged_image_body, damaged_images(), examples=60
)


@pytest.mark.parametrize("fmt", _FORMATS)
def test_a_truncated_image_is_exactly_one_stderr_line_and_exit_1(tmp_path, fmt):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    (imgs / f"v0.{fmt}").write_bytes(IMAGES[fmt][: len(IMAGES[fmt]) // 2])
    (tmp_path / "intr.json").write_text(json.dumps({"K": [[500, 0, 16], [0, 500, 12], [0, 0, 1]]}))
    argv = ["calibrate", "--images", imgs, "--board", "9x6", "--square", "0.03", "--intrinsics",
            tmp_path / "intr.json", "--out", tmp_path / "res.json", "--quiet"]  # fmt: skip
    said, err = [], io.StringIO()
    with _fd2_captured(said), contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main([str(a) for a in argv])
    lines = [x for x in (said[0] + err.getvalue()).splitlines() if x.strip()]
    assert rc == 1 and len(lines) == 1 and f"v0.{fmt}" in lines[0], lines
    assert not (tmp_path / "res.json").exists()
