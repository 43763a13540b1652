"""`flatport dense` and `flatport match`: outputs written, and nothing written when the input is wrong."""

import numpy as np
import pytest

from flatport import calib, opencv_adapter, reconstruct
from flatport.cli.dense import read_ply_cloud
from flatport.cli.main import main
from flatport.data_synth import fish_scene, render_stereo_pair, scaled_rig, stereo_rig
from tests.helpers import calibrated_rig
from tests.tolerances import DENSE_MEDIAN_REL_160, DENSE_VALID_SHARE_160


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("dense")
    syn = scaled_rig(stereo_rig(baseline=0.2), 0.125)
    calibrated_rig(syn).save(d / "rig.json")
    calibrated_rig(stereo_rig(0.2)).save(d / "rig_full.json")
    pair = render_stereo_pair(syn, fish_scene(seed=2), supersample=2, noise_std=1.0)
    opencv_adapter.write_image(d / "L.png", pair.left)
    opencv_adapter.write_image(d / "R.png", pair.right)
    opencv_adapter.write_image(d / "R_small.png", pair.right[:100])
    return d, pair


def _args(d, **kw):
    a = dict(rig="rig.json", left="L.png", right="R.png", out="cloud.ply")
    a.update(kw)
    out = []
    for k, v in a.items():
        if v is None:
            continue
        out += [f"--{k.replace('_', '-')}"] + (v.split() if k == "depth_range" else [str(d / v)])
    return out


def test_dense_writes_cloud_depth_and_arrays(files, capsys):
    d, pair = files
    rc = main(["dense", *_args(d, depth="depth.png", npz="res.npz", depth_range="0.5 4")])
    assert rc == 0
    cap = capsys.readouterr()
    assert "pixels matched" in cap.out and "level 0" in cap.err  # summary on stdout, progress on stderr
    pts, rgb, conf = read_ply_cloud(d / "cloud.ply")
    arr = np.load(d / "res.npz")
    valid = np.isfinite(arr["depth"])
    assert len(pts) == valid.sum() > 0.7 * valid.size
    np.testing.assert_allclose(pts[:, 2], arr["depth"][valid], rtol=1e-6)  # float32 in the PLY
    np.testing.assert_array_equal(rgb[:, 0], pair.left[valid])
    np.testing.assert_allclose(conf, arr["confidence"][valid], rtol=1e-6)
    png = opencv_adapter.read_image(d / "depth.png")
    assert png.ndim == 3 and png.shape[1] > 160  # a picture with a colour bar, not the raw map
    assert not list(d.glob("*.tmp*"))


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(right="R_small.png"), "one size"),
        (dict(rig="rig_full.json"), "calibrated|principal point"),
        (dict(depth_range="0.01 4"), "camera side of the left port"),
        (dict(out="cloud.txt"), "must end in .ply"),
        (dict(left="missing.png"), "no such file"),
        (dict(scheduler="local"), "--scheduler runs the pairs of videos"),  # one image pair: no runs to cut
    ],
)
def test_dense_bad_input_writes_nothing(files, capsys, kw, message):
    d, _ = files
    target = d / "bad"
    target.mkdir(exist_ok=True)
    kw.setdefault("out", "bad/cloud.ply")
    kw["out"] = kw["out"] if "/" in kw["out"] else "bad/" + kw["out"]
    rc = main(["dense", *_args(d, depth="bad/depth.png", **kw)])
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len([x for x in err if "error" in x]) == 1
    assert __import__("re").search(message, err[-1])
    assert list(target.iterdir()) == []


def test_match_writes_points(files, capsys):
    d, _ = files
    rc = main(["match", *_args(d, out="pts.csv", ratio=None)])
    assert rc == 0
    assert "epipolar test" in capsys.readouterr().out
    t = np.genfromtxt(d / "pts.csv", delimiter=",", names=True)
    # the rows are the library's matches of the same files (match_features is checked against the truth in
    # tests/test_matching.py); the CSV holds each float's repr, so they are equal to the last bit
    rig = calib.StereoRig.load(d / "rig.json")
    left, right = (opencv_adapter.read_image(d / n) for n in ("L.png", "R.png"))
    m = reconstruct.match_features(rig, left, right, max_features=4000, ratio=0.8, depth_range=(0.2, 100.0))
    keep = np.flatnonzero(m.valid)
    assert t.size == len(keep) > 20
    for k, name in enumerate("xyz"):
        np.testing.assert_array_equal(t[name], m.points[keep, k])
    np.testing.assert_array_equal(t["u_left"], m.uv_left[keep, 0])
    np.testing.assert_array_equal(t["epipolar_px"], m.epipolar_px[keep])
    rc = main(["match", *_args(d, out="bad/pts.ply", right="R_small.png")])
    assert rc == 1 and not (d / "bad" / "pts.ply").exists()


def test_dense_interpolation_option_reaches_the_sweep(files, capsys):
    """--interpolation bilinear is dense_stereo(..., interpolation="bilinear") on the same pair; the default
    (cubic) gives other depths."""
    d, pair = files
    rig = calibrated_rig(scaled_rig(stereo_rig(baseline=0.2), 0.125))
    base = _args(d, out="interp.ply", npz="interp.npz", depth_range="0.5 4")
    assert main(["dense", *base, "--interpolation", "bilinear", "--quiet"]) == 0
    got = np.load(d / "interp.npz")["depth"]
    want = reconstruct.dense_stereo(rig, pair.left, pair.right, (0.5, 4.0), interpolation="bilinear").depth
    np.testing.assert_array_equal(got, want)
    cubic = reconstruct.dense_stereo(rig, pair.left, pair.right, (0.5, 4.0)).depth
    assert not np.array_equal(cubic, want, equal_nan=True)
    with pytest.raises(SystemExit):
        main(["dense", *base, "--interpolation", "nearest"])
    capsys.readouterr()


def test_dense_min_confidence_option_reaches_the_sweep(files, capsys):
    """--min-confidence 0.9 is dense_stereo(..., min_confidence=0.9) on the same pair, and keeps fewer
    pixels than the default (0.7)."""
    d, pair = files
    rig = calibrated_rig(scaled_rig(stereo_rig(baseline=0.2), 0.125))
    base = _args(d, out="conf.ply", npz="conf.npz", depth_range="0.5 4")
    assert main(["dense", *base, "--min-confidence", "0.9", "--quiet"]) == 0
    got = np.load(d / "conf.npz")["depth"]
    want = reconstruct.dense_stereo(rig, pair.left, pair.right, (0.5, 4.0), min_confidence=0.9).depth
    np.testing.assert_array_equal(got, want)
    default = reconstruct.dense_stereo(rig, pair.left, pair.right, (0.5, 4.0)).depth
    assert np.isfinite(got).sum() < np.isfinite(default).sum()
    capsys.readouterr()


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """Two 3-frame lossless (FFV1) videos of a plane moving 5 mm per frame, 160 x 120, and a 2-frame one."""
    from flatport.data_synth import textured_plane

    d = tmp_path_factory.mktemp("dense_video")
    syn = scaled_rig(stereo_rig(baseline=0.2), 0.125)
    calibrated_rig(syn).save(d / "rig.json")
    pairs = [
        render_stereo_pair(syn, textured_plane(2.0 + 0.005 * k, 40.0, seed=3), supersample=2, seed=k)
        for k in range(3)
    ]
    opencv_adapter.write_video(d / "L.avi", np.stack([p.left for p in pairs]), fourcc="FFV1")
    opencv_adapter.write_video(d / "R.avi", np.stack([p.right for p in pairs]), fourcc="FFV1")
    opencv_adapter.write_video(d / "R2.avi", np.stack([p.right for p in pairs[:2]]), fourcc="FFV1")
    return d, pairs


def _video_args(d, out):
    args = ["--rig", str(d / "rig.json"), "--left", str(d / "L.avi"), "--right", str(d / "R.avi")]
    args += ["--out", str(d / out), "--depth-range", "0.5", "4", "--coarse", "sgbm", "--keyframe-every", "2"]
    return args + ["--format", "ply", "png16", "preview"]


@pytest.fixture(scope="module")
def video_out(videos):
    """The 3 pairs through `flatport dense` in this process (keyframes 0 and 2, pair 1 warm-started)."""
    d, _ = videos
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.redirect_stderr(err):
        assert main(["dense", *_video_args(d, "out")]) == 0
    return d / "out", out.getvalue(), err.getvalue()


def test_dense_videos_stream_every_pair(videos, video_out):
    d, pairs = videos
    _, out, err = video_out
    assert "3 pairs" in out and "pairs/s" in err and "3/3" in err
    files = sorted(p.name for p in (d / "out").iterdir())
    assert files == sorted(
        ["depth_scale.json"] + [f"{kind}_{k:06d}.{ext}" for k in range(3) for kind, ext in
                                (("frame", "ply"), ("depth", "png"), ("preview", "png"))]
    )  # fmt: skip
    import json

    scale = json.loads((d / "out" / "depth_scale.json").read_text())["depth_scale_m"]
    for k, pair in enumerate(pairs):
        png = opencv_adapter.read_image(d / "out" / f"depth_{k:06d}.png")
        assert png.dtype == np.uint16
        ok = png > 0
        rel = png[ok] * scale / pair.depth_left[ok] - 1
        assert ok.mean() > DENSE_VALID_SHARE_160 and np.median(np.abs(rel)) < DENSE_MEDIAN_REL_160
        pts, _, _ = read_ply_cloud(d / "out" / f"frame_{k:06d}.ply")
        assert len(pts) == int(ok.sum())
    assert not [p for p in d.iterdir() if p.name.startswith(".out")]


def test_dense_videos_of_unequal_length_write_nothing(videos, capsys):
    d, _ = videos
    args = ["--rig", str(d / "rig.json"), "--left", str(d / "L.avi"), "--right", str(d / "R2.avi")]
    assert main(["dense", *args, "--out", str(d / "bad")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 frames but --right 2" in err[0]
    assert not (d / "bad").exists() and not [p for p in d.iterdir() if p.name.startswith(".bad")]


def test_dense_videos_on_a_scheduler_match_the_single_process_files(videos, video_out, capsys, monkeypatch):
    """--scheduler: runs of --keyframe-every pairs as Dask tasks (here on an in-process LocalCluster, so the
    fault below reaches its worker): every file is byte for byte the single-process run's, also after the
    first run's task fails once after writing pair 1 (Dask retries it) and with a dead attempt's temporary
    file left in the folder."""
    distributed = pytest.importorskip("distributed")
    from flatport.reconstruct import _dense_sequence

    d, _ = videos
    ref, _, _ = video_out
    write = _dense_sequence.write_pair_files
    failed = []

    def dies_once(out_dir, k, *a, **kw):
        paths = write(out_dir, k, *a, **kw)
        if k == 1 and not failed:
            failed.append(k)
            (paths[0].parent / f".{paths[0].name}.4194303-00ab.tmp.ply").write_bytes(b"half a cloud")
            raise RuntimeError("the worker died")
        return paths

    monkeypatch.setattr(_dense_sequence, "write_pair_files", dies_once)
    with distributed.LocalCluster(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None
    ) as c:
        assert main(["dense", *_video_args(d, "out_dask"), "--scheduler", c.scheduler_address]) == 0
    cap = capsys.readouterr()
    assert failed == [1] and "3 pairs" in cap.out and "3/3" in cap.err
    names = sorted(p.name for p in ref.iterdir())
    assert sorted(p.name for p in (d / "out_dask").iterdir()) == names and len(names) == 10
    for name in names:
        assert (d / "out_dask" / name).read_bytes() == (ref / name).read_bytes(), name
