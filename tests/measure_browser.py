"""The page of `flatport measure` in a real browser: headless Chromium (Debian's chromium and chromium-driver,
`make browser` installs them) driven over the W3C WebDriver protocol by chromedriver, with the standard
library's HTTP client (no driver library, nothing downloaded).

    python -m tests.measure_browser [--screenshot docs/measure.jpg] [--keep DIR]

Renders the fish video (tests/measure_data.py), starts `flatport measure` on it, opens the page, goes to frame
15, clicks the snout and the tail in the left view and then in the right view at their true pixels (zoomed in,
so that a CSS pixel is a quarter of an image pixel), reads the length and its sigma off the page, presses
Export and checks the files: the length in `_Lengths.txt` is the page's, within the page's sigma of the true
length, and the CSV and JSON agree. Then it clicks the fish's flank in the left view and presses S: the
snapped match must lie within tests/tolerances.py's MEASURE_SNAP_PX of the clicked pixel's true match. Exit status 0 when every check passes; one line per failure otherwise.
"""

import argparse
import base64
import csv
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
CHROME_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--window-size=1600,1000",
]  # fmt: skip
FRAME = 15
ZOOM = 4.0


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class WebDriver:
    """The few W3C WebDriver commands the check needs, over HTTP."""

    def __init__(self, port, user_data_dir):
        self.base = f"http://127.0.0.1:{port}"
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": CHROMIUM, "args": CHROME_ARGS + [f"--user-data-dir={user_data_dir}"]}}}}  # fmt: skip
        self.sid = self._call("POST", "/session", caps)["sessionId"]

    def _call(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                doc = json.loads(r.read())
        except urllib.error.HTTPError as err:
            raise RuntimeError(f"webdriver {method} {path}: {err.read()[:300]!r}") from None
        return doc.get("value", doc)

    def cmd(self, method, path, body=None):
        return self._call(method, f"/session/{self.sid}{path}", body)

    def js(self, script, *args):
        return self.cmd("POST", "/execute/sync", {"script": script, "args": list(args)})

    def find(self, css):
        v = self.cmd("POST", "/element", {"using": "css selector", "value": css})
        return next(iter(v.values()))

    def click_at(self, x, y):
        actions = {"actions": [{"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"},
                                "actions": [{"type": "pointerMove", "duration": 0, "origin": "viewport",
                                             "x": int(round(x)), "y": int(round(y))},
                                            {"type": "pointerDown", "button": 0},
                                            {"type": "pointerUp", "button": 0}]}]}  # fmt: skip
        self.cmd("POST", "/actions", actions)
        self.cmd("DELETE", "/actions")

    def keys(self, text):
        acts = []
        for ch in text:
            acts += [{"type": "keyDown", "value": ch}, {"type": "keyUp", "value": ch}]
        self.cmd("POST", "/actions", {"actions": [{"type": "key", "id": "kb", "actions": acts}]})

    def wait(self, script, timeout=30.0, what="the page"):
        t0 = time.time()
        while time.time() - t0 < timeout:
            v = self.js(script)
            if v:
                return v
            time.sleep(0.1)
        raise RuntimeError(f"timed out waiting for {what}")

    def quit(self):
        try:
            self.cmd("DELETE", "")
        except Exception:  # the browser may be gone already
            pass


def _click_pixel(wd, view, u, v):
    wd.js(
        "window.flatportMeasure.zoomAt(arguments[0], arguments[1], arguments[2], arguments[3])",
        view,
        u,
        v,
        ZOOM,
    )
    p = wd.js(
        "return window.flatportMeasure.clientPoint(arguments[0], arguments[1], arguments[2])", view, u, v
    )
    wd.click_at(p["x"], p["y"])


def run(folder, screenshot=None):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import numpy as np

    from flatport import data_synth
    from tests import tolerances as tol
    from tests.measure_data import make_inputs

    failures = []
    t0 = time.time()
    paths, video, rig = make_inputs(folder)
    t_render = time.time() - t0
    exe = Path(sys.executable).with_name("flatport")
    cmd = [str(exe), "measure", "--rig", str(paths["rig"]), "--left", str(paths["left"]), "--right",
           str(paths["right"]), "--no-browser", "--export-dir", str(folder / "exports")]  # fmt: skip
    (folder / "exports").mkdir()
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    driver = wd = None
    profile = tempfile.mkdtemp(prefix="flatport-chromium-")
    try:
        line = server.stdout.readline()
        if "serving" not in line:
            raise RuntimeError(f"flatport measure did not start: {line!r} {server.stderr.read()[-500:]!r}")
        url = line.split("serving", 1)[1].split()[0]
        port = _free_port()
        driver = subprocess.Popen(
            [CHROMEDRIVER, f"--port={port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        for _ in range(100):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=1).read()
                break
            except OSError:
                time.sleep(0.1)
        wd = WebDriver(port, profile)
        wd.cmd("POST", "/url", {"url": url})
        wd.wait("return window.flatportMeasure && window.flatportMeasure.ready", what="the page to load")
        frame = wd.find("#frame")
        wd.cmd("POST", f"/element/{frame}/clear", {})
        wd.cmd("POST", f"/element/{frame}/value", {"text": f"{FRAME}\n"})
        wd.wait(f"return document.getElementById('lframe').textContent === '{FRAME}'", what="frame 15")
        for name, uv_l, uv_r in (("snout", video.snout_left_px, video.snout_right_px),
                                 ("tail", video.tail_left_px, video.tail_right_px)):  # fmt: skip
            n0 = wd.js("return window.flatportMeasure.state().state.points.length")
            _click_pixel(wd, "left", *map(float, uv_l[FRAME]))
            wd.wait("return document.getElementById('status').textContent.includes('epipolar curve')",
                    what=f"the {name}'s epipolar curve")  # fmt: skip
            _click_pixel(wd, "right", *map(float, uv_r[FRAME]))
            wd.wait(
                f"return window.flatportMeasure.state().state.points.length > {n0}", what=f"the {name} point"
            )
        wd.wait("return document.querySelector('td.len-mm') !== null", what="the length")
        length_mm = float(wd.js("return document.querySelector('td.len-mm').textContent"))
        sigma_mm = float(wd.js("return document.querySelector('td.sigma-mm').textContent"))
        timings = wd.js("return window.flatportMeasure.timings()")
        truth_mm = 1000 * video.length
        print(f"browser: length {length_mm} ± {sigma_mm} mm on the page, true {truth_mm:.1f} mm; "
              f"curve {timings['curve_ms']:.0f} ms after the click (in the browser)")  # fmt: skip
        if not abs(length_mm - truth_mm) <= sigma_mm:
            failures.append(f"length {length_mm} mm is not within its sigma {sigma_mm} mm of {truth_mm} mm")
        wd.js(
            "window.flatportMeasure.zoomAt('left', 160, 120, 2.2); window.flatportMeasure.zoomAt('right', 160, 120, 2.2)"
        )
        wd.cmd("POST", f"/element/{wd.find('#export')}/click", {})
        wd.wait(
            "return document.getElementById('status').textContent.startsWith('exported')", what="the export"
        )
        # a pending point on the flank (its epipolar curve shows on the right: the screenshot), then S snaps it
        n0 = wd.js("return window.flatportMeasure.state().state.points.length")
        p = wd.js("return window.flatportMeasure.clientPoint('left', arguments[0], arguments[1])",
                  *map(float, video.flank_left_px[FRAME]))  # fmt: skip
        wd.click_at(p["x"], p["y"])
        wd.wait("return document.getElementById('status').textContent.includes('epipolar curve')",
                what="the flank's epipolar curve")  # fmt: skip
        if screenshot:
            _save_screenshot(base64.b64decode(wd.cmd("GET", "/screenshot")), Path(screenshot))
        clicked = wd.js("return window.flatportMeasure.pending()")
        wd.keys("s")
        wd.wait(f"return window.flatportMeasure.state().state.points.length > {n0}", what="the snapped point")
        snapped = wd.js("return window.flatportMeasure.state().state.points.slice(-1)[0]")
        # the click lands on a whole CSS pixel, a fraction of an image pixel off the flank: the truth is the
        # exact match of the pixel clicked (the scene's surface point there, projected into the right camera)
        X, hit = data_synth.scene_points(rig, video.scenes[FRAME], np.asarray([clicked]))
        truth = np.asarray(rig.right.project(X @ np.asarray(rig.R).T + np.asarray(rig.t)))[0]
        err = float(np.hypot(*(np.asarray(snapped["uv_right"]) - truth)))
        print(f"browser: S snapped the pending point {err:.3f} px from its true match")
        if not (hit[0] and err <= tol.MEASURE_SNAP_PX):
            failures.append(
                f"the snap landed {err:.3f} px from the true match (bound {tol.MEASURE_SNAP_PX} px)"
            )
        failures += check_exports(folder / "exports", length_mm, sigma_mm)
    finally:
        if wd is not None:
            wd.quit()
        for proc in (driver, server):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        shutil.rmtree(profile, ignore_errors=True)
    print(f"browser: {time.time() - t0:.1f} s in all ({t_render:.1f} s rendering the video)")
    return failures


def _save_screenshot(png, path):
    """The PNG as given, or re-encoded as JPEG (OpenCV) when `path` ends in .jpg (the README's picture: the
    frames' texture makes a PNG of the page ~750 kB)."""
    if path.suffix.lower() not in (".jpg", ".jpeg"):
        path.write_bytes(png)
        return
    from flatport import opencv_adapter

    tmp = path.with_suffix(".tmp.png")
    tmp.write_bytes(png)
    try:
        opencv_adapter.write_image(path, opencv_adapter.read_image(tmp), jpeg_quality=85)
    finally:
        tmp.unlink()


def check_exports(folder, length_mm, sigma_mm):
    failures = []
    files = sorted(p.name for p in folder.iterdir())
    want = [
        "left_3DPoints.txt",
        "left_Lengths.txt",
        "left_export.json",
        "left_lengths.csv",
        "left_points.csv",
    ]
    if files != want:
        return [f"export folder holds {files}, expected {want}"]
    with open(folder / "left_Lengths.txt", newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    for col in ("OpCode", "FrameLeft", "FrameRight", "Length", "Precision", "RMS", "Range", "Direction",
                "MidX", "MidY", "MidZ", "Species", "Number"):  # fmt: skip
        if not rows or col not in rows[0]:
            failures.append(f"_Lengths.txt has no column {col}")
    if len(rows) != 1:
        return failures + [f"_Lengths.txt has {len(rows)} rows, expected 1"]
    r = rows[0]
    if abs(float(r["Length"]) - length_mm) > 0.05 or abs(float(r["Precision"]) - sigma_mm) > 0.005:
        failures.append(
            f"_Lengths.txt length {r['Length']} ± {r['Precision']} is not the page's {length_mm} ± {sigma_mm}"
        )
    if int(r["FrameLeft"]) != FRAME:
        failures.append(f"_Lengths.txt FrameLeft {r['FrameLeft']}, expected {FRAME}")
    with open(folder / "left_3DPoints.txt", newline="") as f:
        pts = list(csv.DictReader(f, delimiter="\t"))
    if pts:
        failures.append(f"_3DPoints.txt has {len(pts)} rows; the two points are a length's ends")
    doc = json.loads((folder / "left_export.json").read_text())
    if abs(1000 * doc["lengths"][0]["result"]["length"] - length_mm) > 0.05:
        failures.append("the JSON export's length differs from the page's")
    with open(folder / "left_lengths.csv", newline="") as f:
        c = list(csv.DictReader(f))
    if len(c) != 1 or abs(1000 * float(c[0]["length_m"]) - length_mm) > 0.05:
        failures.append("the CSV export's length differs from the page's")
    return failures


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tests.measure_browser", description=__doc__.splitlines()[0])
    p.add_argument("--screenshot", help="save a PNG of the page after the measurement")
    p.add_argument("--keep", help="work in this folder (kept) instead of a temporary one")
    args = p.parse_args(argv)
    for exe in (CHROMIUM, CHROMEDRIVER):
        if not os.access(exe, os.X_OK):
            print(
                f"measure_browser: {exe} is missing; run `make browser` (apt-get install chromium chromium-driver)"
            )
            return 1
    if args.keep:
        folder = Path(args.keep)
        folder.mkdir(parents=True, exist_ok=False)
        failures = run(folder, args.screenshot)
    else:
        with tempfile.TemporaryDirectory(prefix="flatport-measure-") as tmp:
            failures = run(Path(tmp), args.screenshot)
    for f in failures:
        print(f"measure_browser: FAIL: {f}")
    print("measure_browser: " + ("ok" if not failures else f"{len(failures)} check(s) failed"))
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
