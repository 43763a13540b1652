"""`flatport measure`'s endpoints as the page calls them: HTTP round trips to the local server, timed from the
request to the parsed answer (what the page waits for after a click), on the rendered fish video.

Rows: curve (POST /api/curve: the exact epipolar curve of a clicked left pixel), snap (POST /api/snap: ZNCC along
the curve, sub-pixel), point (POST /api/point: refined triangulation with covariance, the session saved),
length (POST /api/length). Each endpoint is called `rounds` times on pixels spread over the fish's path, after
one warm-up call; median and 90th percentile. Two image sizes: the tests' 320 x 240 video and one 1280 x 960
frame pair of the same fish (the snap's cost grows with the curve's length in pixels). Targets (issue 21):
curve <= 50 ms, snap <= 200 ms on 2 cores. The machine is shared: the load average is recorded beside.
"""

import json
import os
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

TARGET_MS = {"curve": 50.0, "snap": 200.0}


def _post(base, path, body):
    req = urllib.request.Request(base + path, data=json.dumps(body).encode(), method="POST")
    req.add_header("Content-Type", "application/json")  # as the page sends it (the server refuses others)
    t0 = time.perf_counter()
    with urllib.request.urlopen(req, timeout=120) as r:
        out = json.loads(r.read())
    return out, 1e3 * (time.perf_counter() - t0)


def _time_endpoints(folder, scale, n_frames, rounds):
    import argparse

    from flatport.cli import measure
    from flatport.cli._measure import server
    from tests import measure_data

    old = measure_data.SCALE
    measure_data.SCALE = scale
    try:
        paths, video, rig = measure_data.make_inputs(folder, n_frames=n_frames)
    finally:
        measure_data.SCALE = old
    args = argparse.Namespace(rig=str(paths["rig"]), left=str(paths["left"]), right=str(paths["right"]),
                              session=str(folder / "bench_measure.json"), export_dir=str(folder), opcode=None, campaign=None,
                              depth_range=(0.3, 20.0), sigma_px=0.5, port=0, no_browser=True)  # fmt: skip
    app = measure.prepare(args)
    measure.warm_up(app)
    httpd = server.serve(app)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{httpd.server_address[1]}"
    times = {k: [] for k in ("curve", "snap", "point", "length")}
    try:
        for k in range(rounds + 1):
            f = k % n_frames
            s = (k % 7) / 6.0  # along the body, snout to tail
            uv_l = ((1 - s) * video.snout_left_px[f] + s * video.tail_left_px[f]).tolist()
            _, t_curve = _post(base, "/api/curve", {"uv_left": uv_l})
            snap, t_snap = _post(base, "/api/snap", {"uv_left": uv_l, "frame_left": f, "frame_right": f})
            body = {"uv_left": uv_l, "uv_right": snap["uv_right"], "frame_left": f, "frame_right": f}
            p, t_point = _post(base, "/api/point", body)
            q, _ = _post(base, "/api/point", {**body, "uv_left": video.tail_left_px[f].tolist(),
                                              "uv_right": video.tail_right_px[f].tolist()})  # fmt: skip
            _, t_len = _post(base, "/api/length", {"a": p["id"], "b": q["id"]})
            if k:  # the first round is the warm-up
                for name, t in (("curve", t_curve), ("snap", t_snap), ("point", t_point), ("length", t_len)):
                    times[name].append(t)
    finally:
        httpd.shutdown()
        httpd.server_close()
    w, h = rig.image_size
    rows = []
    for name, ts in times.items():
        ts = np.asarray(ts)
        row = dict(endpoint=name, image=f"{w}x{h}", rounds=len(ts), median_ms=float(np.median(ts)),
                   p90_ms=float(np.percentile(ts, 90)))  # fmt: skip
        if name in TARGET_MS:
            row["target_ms"] = TARGET_MS[name]
            row["within_target"] = bool(row["median_ms"] <= TARGET_MS[name])
        rows.append(row)
    return rows


def run_measure_bench(out_dir, quick=False):
    rounds = 8 if quick else 30
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="flatport-measure-bench-") as tmp:
        small = Path(tmp) / "small"
        small.mkdir()
        rows = _time_endpoints(small, 0.25, 30, rounds)
        if not quick:
            full = Path(tmp) / "full"
            full.mkdir()
            rows += _time_endpoints(full, 1.0, 1, rounds)
    return {
        "endpoints": rows,
        "load_average_1min": {"start": load0, "end": os.getloadavg()[0]},
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
    }
