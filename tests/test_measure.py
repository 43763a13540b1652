"""`flatport measure`: its JSON endpoints on a rendered stereo video (a fish of known length swimming past, 30
frames, MP4 written by OpenCV), the video input, the session file and the exports.

The server runs in this process on a free port (the same App and handler the command serves); requests go
through urllib like the page's fetch calls. The endpoints are checked in ONE test, step by step (the _check_*
functions, in order: each builds on the session the previous ones left), so that pytest-xdist runs them in one
worker: the video is rendered, and each kernel (curve, refined triangulation) compiled, once in the suite. The
video input's tests need no rendering: a pattern drifting across 30 frames.
"""

import argparse
import csv
import json
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from flatport import opencv_adapter
from flatport.cli import main as cli_main
from flatport.cli import measure
from flatport.cli._measure import frames, server
from tests import tolerances as tol
from tests.measure_data import FISH_LENGTH, N_FRAMES, demo_rig, make_inputs, save_rig

FRAME = 15


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("measure")
    paths, video, rig = make_inputs(folder)
    return folder, paths, video, rig


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """rig.json and left.mp4 = right.mp4: a smooth random pattern drifting 2 px per frame (no rendering); the
    frames written (N, 240, 320) uint8."""
    from scipy import ndimage

    from flatport import opencv_adapter

    folder = tmp_path_factory.mktemp("measure_plain")
    rig = demo_rig()
    w, h = rig.image_size
    base = ndimage.gaussian_filter(np.random.default_rng(0).uniform(0, 255, (h, w + 2 * N_FRAMES)), 2.0)
    base = 255 * (base - base.min()) / np.ptp(base)
    written = np.stack([base[:, 2 * i : 2 * i + w] for i in range(N_FRAMES)]).round().astype(np.uint8)
    paths = {"rig": folder / "rig.json", "left": folder / "left.mp4", "right": folder / "right.mp4"}
    save_rig(rig, paths["rig"])
    for view in ("left", "right"):
        opencv_adapter.write_video(paths[view], written, fps=25.0)
    return paths, written, rig


def _args(paths, **kw):
    a = dict(rig=str(paths["rig"]), left=str(paths["left"]), right=str(paths["right"]), session=None,
             export_dir=None, opcode=None, campaign=None, depth_range=(0.3, 20.0), sigma_px=0.5, port=0, no_browser=True)  # fmt: skip
    a.update(kw)
    return argparse.Namespace(**a)


class Client:
    def __init__(self, app):
        self.app = app
        self.httpd = server.serve(app)
        self.base = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def raw(self, path, body=None, data=None, headers=None):
        if body is not None:
            data = json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method="GET" if data is None else "POST")
        req.add_header("Content-Type", "application/json")
        for k, v in (headers or {}).items():
            req.add_header(k, v)
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.status, r.headers.get("Content-Type"), r.read()
        except urllib.error.HTTPError as err:
            return err.code, err.headers.get("Content-Type"), err.read()

    def get(self, path):
        code, _, data = self.raw(path)
        assert code == 200, data
        return json.loads(data)

    def post(self, path, body):
        code, _, data = self.raw(path, body)
        assert code == 200, data
        return json.loads(data)

    def error(self, path, body=None, data=None, headers=None):
        code, ctype, raw = self.raw(path, body, data, headers)
        assert 400 <= code < 500, (code, raw)
        assert ctype == "application/json"
        return code, json.loads(raw)["error"]

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture(scope="module")
def client(inputs, tmp_path_factory):
    folder, paths, video, rig = inputs
    out = tmp_path_factory.mktemp("measure_out")
    app = measure.prepare(
        _args(paths, session=str(out / "fish_measure.json"), export_dir=str(out / "exports"))
    )
    c = Client(app)
    yield c
    c.close()


def _polyline_distance(poly, p):
    a, b = poly[:-1], poly[1:]
    ab = b - a
    s = np.clip(np.sum((p - a) * ab, 1) / np.maximum(np.sum(ab * ab, 1), 1e-300), 0, 1)
    return float(np.min(np.linalg.norm(a + s[:, None] * ab - p, axis=1)))


# ------------------------------------------------------------------ video input


def test_video_frames_seek_exactly(plain):
    paths, written, rig = plain
    src = frames.FrameSource(paths["left"], "--left", rig.image_size)
    assert src.frame_count == N_FRAMES and src.size == rig.image_size
    order = [17, 3, 29, 0, 18, 18, 5, 28]
    jumped = [src.read(i).copy() for i in order]
    fresh = frames.FrameSource(paths["left"], "--left", rig.image_size)
    seq = [fresh.read(i) for i in range(N_FRAMES)]
    for i, img in zip(order, jumped, strict=True):
        assert np.array_equal(img, seq[i])  # the same decoded frame whichever way it was reached
        grey = opencv_adapter.rgb_to_gray(img).astype(float)
        err = np.abs(grey - written[i]).mean()
        others = [np.abs(grey - written[j]).mean() for j in (i - 1, i + 1) if 0 <= j < N_FRAMES]
        assert err < tol.MEASURE_VIDEO_GREY  # the codec's loss
        assert all(err < o for o in others)  # and frame i is frame i, not its neighbour
    with pytest.raises(ValueError, match=r"frame 30 is outside 0\.\.29"):
        src.read(30)
    with pytest.raises(ValueError, match="outside"):
        src.read(-1)


def test_image_folders_and_globs_are_frame_sources(plain, tmp_path):
    _, written, rig = plain
    for i in (2, 0, 1):  # names sort as frames 0, 1, 2 whatever order they were written in
        opencv_adapter.write_image(tmp_path / f"f{i:03d}.png", written[i])
    (tmp_path / "notes.txt").write_text("not an image")
    for spec in (tmp_path, str(tmp_path / "f*.png")):
        src = frames.FrameSource(spec, "--left", rig.image_size)
        assert src.frame_count == 3 and src.size == rig.image_size
        for i in (2, 0, 1):
            assert np.array_equal(src.read(i)[..., 0], written[i])  # PNG: lossless, grey as RGB
    with pytest.raises(ValueError, match="matches no images"):
        frames.FrameSource(str(tmp_path / "g*.png"), "--left")


def test_video_of_another_size_and_unreadable_video_are_refused(plain, tmp_path):
    paths, _, _ = plain
    with pytest.raises(ValueError, match=r"frames are 320x240 px but the rig's image_size is 640x480"):
        frames.FrameSource(paths["left"], "--left", (640, 480))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 20)
    with pytest.raises(ValueError, match="OpenCV cannot") as err:
        frames.FrameSource(bad, "--left")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="no such file"):
        frames.FrameSource(tmp_path / "missing.mp4", "--left")


def test_cli_failure_is_one_line_and_writes_nothing(plain, tmp_path, capsys):
    paths, _, _ = plain
    small = tmp_path / "rig640.json"
    doc = json.loads(paths["rig"].read_text())
    doc["image_size"] = [640, 480]
    small.write_text(json.dumps(doc))
    session = tmp_path / "s.json"
    argv = ["--no-compile-cache", "measure", "--rig", str(small), "--left", str(paths["left"]), "--right",
            str(paths["right"]), "--session", str(session), "--no-browser"]  # fmt: skip
    assert cli_main.main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "320x240" in err[0] and "640x480" in err[0]
    assert not session.exists()
    argv[argv.index("--no-browser")] = "--sigma-px=-1"
    assert cli_main.main(argv + ["--no-browser"]) == 1
    assert "--sigma-px" in capsys.readouterr().err


# ------------------------------------------------------------------ endpoints


def _check_frame_endpoint(client, inputs):
    _, _, video, _ = inputs
    code, ctype, data = client.raw(f"/api/frame?view=right&index={FRAME}")
    assert code == 200 and ctype == "image/jpeg" and data[:2] == b"\xff\xd8"
    info = client.get("/api/session")
    assert info["videos"]["left"]["frames"] == N_FRAMES and info["image_size"] == [320, 240]
    assert client.error("/api/frame?view=right&index=30")[1].endswith("outside 0..29")
    assert "view" in client.error("/api/frame?view=middle&index=1")[1]
    assert "integer" in client.error("/api/frame?view=left&index=x")[1]
    code, ctype, page = client.raw("/")
    assert code == 200 and b"flatport measure" in page and b"http" not in page.replace(b"http-equiv", b"")
    assert client.raw("/static/app.js")[0] == 200
    assert client.raw("/static/../server.py")[0] == 404


def _check_curve_passes_through_the_true_match(client, inputs):
    _, _, video, _ = inputs
    for uv_l, uv_r in ((video.snout_left_px[FRAME], video.snout_right_px[FRAME]),
                       (video.tail_left_px[FRAME], video.tail_right_px[FRAME])):  # fmt: skip
        c = client.post("/api/curve", {"uv_left": uv_l.tolist()})
        poly = np.asarray(c["curve"])
        assert len(poly) > 50 and np.all(np.isfinite(poly))
        assert _polyline_distance(poly, uv_r) < tol.MEASURE_CURVE_PX
        assert min(c["depths"]) >= 0.3 and max(c["depths"]) <= 20.0


def _check_length_from_true_pixels_is_within_its_sigma(client, inputs):
    _, _, video, _ = inputs
    ids = []
    for uv_l, uv_r in ((video.snout_left_px[FRAME], video.snout_right_px[FRAME]),
                       (video.tail_left_px[FRAME], video.tail_right_px[FRAME])):  # fmt: skip
        p = client.post("/api/point", {"uv_left": uv_l.tolist(), "uv_right": uv_r.tolist(),
                                       "frame_left": FRAME, "frame_right": FRAME, "label": "snout"})  # fmt: skip
        r = p["result"]
        assert r["valid"] and r["err_left_px"] < 1e-3 and r["err_right_px"] < 1e-3
        assert len(r["sigma_axes"]) == 3 and r["sigma_axes"][0] >= r["sigma_axes"][2] > 0
        ids.append(p["id"])
    truth = [video.snout[FRAME], video.tail[FRAME]]
    pts = client.get("/api/session")["state"]["points"]
    for p, X in zip(pts[-2:], truth, strict=True):
        assert np.linalg.norm(np.asarray(p["result"]["xyz"]) - X) < 1e-6  # exact pixels, exact point
    ln = client.post("/api/length", {"a": ids[0], "b": ids[1], "label": "Sparidae Chrysophrys auratus"})
    r = ln["result"]
    assert abs(r["length"] - FISH_LENGTH) <= tol.MEASURE_LENGTH_SIGMAS * r["sigma"]
    assert 0 < r["sigma"] < 0.02 and r["rms"] < 1e-6 and 1.0 < r["range"] < 1.5
    assert ln["rules"]["passes"] and ln["rules"]["direction"] is None
    # the rules are settable and re-applied: a 1 mm precision bar fails this length
    info = client.post("/api/settings", {"rules": {"use_precision": True, "max_precision_m": 0.001}})
    assert info["state"]["lengths"][-1]["rules"]["precision"] is False
    assert not info["state"]["lengths"][-1]["rules"]["passes"]
    client.post("/api/undo", {})
    assert client.get("/api/session")["state"]["lengths"][-1]["rules"]["passes"]
    client.app.test_ids = ids


def _check_snap_finds_the_match_on_the_fish(client, inputs):
    _, _, video, _ = inputs
    uv_l, truth = video.flank_left_px[FRAME], video.flank_right_px[FRAME]  # the body's middle, near side
    r = client.post("/api/snap", {"uv_left": uv_l.tolist(), "frame_left": FRAME, "frame_right": FRAME})
    assert r["score"] > 0.8
    assert np.linalg.norm(np.asarray(r["uv_right"]) - truth) < tol.MEASURE_SNAP_PX
    # on the curve: the snapped pixel's epipolar distance is ~0
    c = np.asarray(client.post("/api/curve", {"uv_left": uv_l.tolist()})["curve"])
    assert _polyline_distance(c, np.asarray(r["uv_right"])) < tol.MEASURE_CURVE_PX


def _check_points_move_relabel_delete_and_undo(client, inputs):
    _, _, video, _ = inputs
    a, b = client.app.test_ids
    before = client.get("/api/session")["state"]["lengths"][-1]["result"]["length"]
    moved = (video.tail_right_px[FRAME] + [0.0, 2.0]).tolist()  # across the (near-horizontal) epipolar curve
    p = client.post("/api/point/update", {"id": b, "uv_right": moved, "label": "fork"})
    assert p["label"] == "fork" and p["uv_right"] == moved and p["result"]["err_right_px"] > 0.1
    after = client.get("/api/session")["state"]["lengths"][-1]["result"]["length"]
    assert after != before  # the length follows its point
    client.post("/api/undo", {})
    st = client.get("/api/session")["state"]
    assert st["lengths"][-1]["result"]["length"] == before and st["points"][-1]["label"] == "snout"
    n_len = len(st["lengths"])
    client.post("/api/point/delete", {"id": b})
    st = client.get("/api/session")["state"]
    assert b not in [q["id"] for q in st["points"]] and len(st["lengths"]) == n_len - 1
    client.post("/api/undo", {})
    assert len(client.get("/api/session")["state"]["lengths"]) == n_len


def _check_bad_requests_are_4xx_with_a_message(client, inputs):
    e = client.error
    assert "missing field 'uv_left'" in e("/api/curve", {})[1]
    assert "[u, v]" in e("/api/curve", {"uv_left": [1, 2, 3]})[1]
    assert "[u, v]" in e("/api/curve", {"uv_left": "12,3"})[1]
    assert "outside the 320x240 image" in e("/api/curve", {"uv_left": [500.0, 10.0]})[1]
    assert "two finite numbers" in e("/api/point", data=b'{"uv_left": [NaN, 1], "uv_right": [1, 1]}')[1]
    assert "JSON" in e("/api/point", data=b"{not json")[1]
    assert "JSON object" in e("/api/point", data=b"[1, 2]")[1]
    assert "frame" in e("/api/snap", {"uv_left": [100, 100], "frame_left": 99, "frame_right": 0})[1]
    assert "integer" in e("/api/snap", {"uv_left": [100, 100], "frame_left": 1.5, "frame_right": 0})[1]
    assert e("/api/length", {"a": 9999, "b": 1})[0] == 404
    assert e("/api/point/delete", {"id": 9999})[0] == 404
    assert e("/api/nothing", {})[0] == 404
    assert "two different points" in e("/api/length", {"a": 1, "b": 1})[1]
    assert "unknown rule" in e("/api/settings", {"rules": {"max_speed": 1}})[1]
    assert "positive number" in e("/api/settings", {"rules": {"max_rms_m": -1}})[1]
    assert "opcode" in e("/api/settings", {"opcode": "../../etc/x"})[1]
    assert "unknown settings" in e("/api/settings", {"path": "/tmp/x"})[1]
    assert "one line" in e("/api/length/update", {"id": 3, "comment": "a\tb"})[1]
    # only the page's own requests: another site's form post (not JSON) or a page reached by another name
    assert e("/api/point/delete", {"id": 1}, headers={"Content-Type": "text/plain"})[0] == 415
    assert e("/api/session", headers={"Host": "attacker.example:80"})[0] == 403
    assert e("/api/point/delete", {"id": 1}, headers={"Host": "attacker.example"})[0] == 403
    assert [p["id"] for p in client.get("/api/session")["state"]["points"]][:1] == [1]  # nothing deleted


def _check_session_is_saved_resumed_and_exports_read_as_eventmeasure(client, inputs):
    folder, paths, video, _ = inputs
    app = client.app
    client.post("/api/settings", {"offset": 0, "species": "Labridae Coris auricularis", "opcode": "FISH01"})
    # a single 3D point (not a length's end) goes to _3DPoints.txt
    client.post("/api/point", {"uv_left": video.snout_left_px[FRAME + 1].tolist(),
                               "uv_right": video.snout_right_px[FRAME + 1].tolist(),
                               "frame_left": FRAME + 1, "frame_right": FRAME + 1})  # fmt: skip
    files = client.post("/api/export", {})["files"]
    out = app.export_dir
    names = sorted(Path(f).name for f in files)
    assert names == ["FISH01_3DPoints.txt", "FISH01_Lengths.txt", "fish_export.json", "fish_lengths.csv",
                     "fish_points.csv"]  # fmt: skip
    # nothing else written: the session file and the export folder only
    assert sorted(p.name for p in app.s.path.parent.iterdir()) == ["exports", "fish_measure.json"]
    assert sorted(p.name for p in out.iterdir()) == names
    with open(out / "FISH01_Lengths.txt", newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    st = json.loads(app.s.path.read_text())  # the saved session is the live one
    assert st == json.loads(json.dumps(app.s.state))
    assert len(rows) == len(st["lengths"]) >= 1
    r, ln = rows[-1], st["lengths"][-1]
    assert r["OpCode"] == "FISH01" and r["FilenameLeft"] == "left.mp4" and int(r["FrameLeft"]) == FRAME
    assert abs(float(r["Length"]) - 1000 * ln["result"]["length"]) < 1e-4
    assert abs(float(r["Precision"]) - 1000 * ln["result"]["sigma"]) < 1e-4
    mid = np.array([float(r[k]) for k in ("MidX", "MidY", "MidZ")])
    assert (
        abs(np.linalg.norm(mid) - float(r["Range"])) < 1e-3
    )  # range from the same origin as the coordinates
    assert (r["Family"], r["Genus"], r["Species"]) == ("Sparidae", "Chrysophrys", "auratus")
    with open(out / "FISH01_3DPoints.txt", newline="") as f:
        pts = list(csv.DictReader(f, delimiter="\t"))
    assert len(pts) == 1 and int(pts[0]["FrameLeft"]) == FRAME + 1 and float(pts[0]["sZ"]) > 0
    assert pts[0]["Species"] == ""
    # resumed: a new App over the same session file has the same state
    again = measure.prepare(_args(paths, session=str(app.s.path), export_dir=str(out)))
    assert again.s.state == app.s.state
    # a campaign: the sessions of its deployments (OpCodes) export into one pair of files, each its own rows
    client.post("/api/settings", {"campaign": "BRUV2026"})
    n_len = len(rows)
    for opcode in ("FISH01", "FISH02", "FISH02"):
        client.post("/api/settings", {"opcode": opcode})
        client.post("/api/export", {})
    with open(out / "BRUV2026_Lengths.txt", newline="") as f:
        ops = [r["OpCode"] for r in csv.DictReader(f, delimiter="\t")]
    assert ops == ["FISH01"] * n_len + ["FISH02"] * n_len  # FISH02 exported twice: replaced, not repeated
    (out / "BRUV2026_3DPoints.txt").write_text("not\tours\n")
    before = (out / "BRUV2026_Lengths.txt").read_text()
    assert "not a flatport EventMeasure-style file" in client.error("/api/export", {})[1]
    assert (out / "BRUV2026_Lengths.txt").read_text() == before  # all or nothing
    # its sigmas belong to its sigma_px: resuming with another is refused, leaving it out resumes
    with pytest.raises(ValueError, match="was measured with 0.5 px"):
        measure.prepare(_args(paths, sigma_px=0.3, session=str(app.s.path), export_dir=str(out)))
    assert (
        measure.prepare(
            _args(paths, sigma_px=None, session=str(app.s.path), export_dir=str(out))
        ).s.m.sigma_px
        == 0.5
    )
    # and a session belongs to its videos
    with pytest.raises(ValueError, match="holds the measurements of --right 'right.mp4', not of 'left.mp4'"):
        measure.prepare(_args(paths, right=str(paths["left"]), session=str(app.s.path), export_dir=str(out)))


def test_endpoints_on_the_rendered_fish_video(client, inputs):
    for check in (
        _check_frame_endpoint,
        _check_curve_passes_through_the_true_match,
        _check_length_from_true_pixels_is_within_its_sigma,
        _check_snap_finds_the_match_on_the_fish,
        _check_points_move_relabel_delete_and_undo,
        _check_bad_requests_are_4xx_with_a_message,
        _check_session_is_saved_resumed_and_exports_read_as_eventmeasure,
    ):
        check(client, inputs)
