"""Write the workflow pages of the docs (docs/workflows/*.md) by running each command and keeping its output.

Every page shows the commands as a user types them and what they print, run now on synthetic data that
flatport.data_synth makes (a housing behind a 5 cm port, a stereo rig of two housings, a rendered fish
scene, a tank rig of four cameras behind two walls, a rendered fish video), plus the figures the commands
draw. A command that must refuse (exit 1) is shown with its one error line. Nothing on a page is typed by
hand: `make docs` reruns this before mkdocs builds the site, so the pages follow the code. The pages are build output (not in git).

    python docs/gen_workflows.py docs/workflows
"""

import json
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


class Page:
    """A markdown page whose commands run in `work` (a temporary folder)."""

    def __init__(self, title, intro, work, images):
        self.lines = [f"# {title}", "", intro, ""]
        self.work, self.images = work, images

    def text(self, *paragraphs):
        self.lines += [*paragraphs, ""]

    def run(self, *argv, show_lines=None, status=0):
        """Run `flatport ARGV` in the work folder; the command and its stdout and stderr go on the page. `status`:
        the exit status it must end with (1 shows a refusal; any other status stops the build)."""
        argv = [str(a) for a in argv]
        t0 = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-m", "flatport.cli.main", *argv],
            cwd=self.work,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,  # one stream, in the order the user sees it
            text=True,
        )
        seconds = time.perf_counter() - t0
        if done.returncode != status:
            raise SystemExit(
                f"gen_workflows: flatport {' '.join(argv)} exited {done.returncode}:\n{done.stdout}"
            )
        out = done.stdout.rstrip().splitlines()
        if show_lines is not None and len(out) > show_lines:
            out = [*out[:show_lines], f"... ({len(out) - show_lines} more lines)"]
        self.lines += ["```", f"$ flatport {shlex.join(argv)}", *out, "```", ""]
        self.lines += [f"(exit {status}, {seconds:.1f} s wall here, compilation included)", ""]

    def file(self, name, head=None, json_keys=None, under=None):
        """Part of an output file: its first `head` lines, or the keys `json_keys` of a JSON document (of its
        member `under`, where given)."""
        path = self.work / name
        if json_keys is not None:
            doc = json.loads(path.read_text())
            doc = doc if under is None else doc[under]
            body = json.dumps({k: doc[k] for k in json_keys if k in doc}, indent=1)
        else:
            lines = path.read_text().splitlines()
            body = "\n".join(
                lines[:head] + ([f"... ({len(lines) - head} more lines)"] if len(lines) > head else [])
            )
        self.lines += [f"`{name}`:", "", "```", body, "```", ""]

    def figure(self, name, caption, source=None):
        """The picture `name` of the work folder (or the file `source`) on the page, with its caption."""
        target = self.images / f"{Path(self.work).name}_{Path(name).name}"
        shutil.copy(self.work / name if source is None else source, target)
        self.lines += [f"![{caption}](img/{target.name})", "", f"*{caption}*", ""]

    def write(self, path):
        Path(path).write_text("\n".join(self.lines) + "\n")


def _mono(page):
    from flatport.data_synth.views import typical_scene

    s = typical_scene(13)
    doc = dict(
        K=np.asarray(s.K).tolist(),
        dist=np.asarray(s.dist).tolist(),
        views=[
            dict(name=f"v{i:02d}", object_points=np.asarray(o).tolist(), image_points=np.asarray(p).tolist())
            for i, (o, p) in enumerate(zip(s.object_points, s.image_points, strict=True))
        ],
    )
    (page.work / "corners.json").write_text(json.dumps(doc))
    page.text(
        "A housing behind a flat port, calibrated from the corners of 20 board views (`corners.json`: the "
        "in-air K and distortion and, per view, the board's 3D corners and their pixels; from images, "
        "`--images DIR --board 9x6 --square 0.03 --intrinsics intrinsics.json` detects them first). The "
        "table says what the views determine and what was held, and why."
    )
    page.run("calibrate", "--corners", "corners.json", "--out", "result.json", "--plots", "plots")
    page.file("result.json", json_keys=["port", "rms_px", "held", "determined"])
    page.figure("plots/per_view_rms.png", "per-view RMS of the fit (flatport calibrate --plots)")


def _stereo_corners(work):
    from flatport.data_synth import checkerboard_points
    from flatport.data_synth.rig import stereo_rig, stereo_views

    rig = stereo_rig(0.2)
    views = stereo_views(rig, checkerboard_points(9, 6, 0.03), 12, seed=4, noise_px=0.2)
    doc = dict(
        K1=np.asarray(rig.left.K).tolist(),
        dist1=np.asarray(rig.left.dist).tolist(),
        K2=np.asarray(rig.right.K).tolist(),
        dist2=np.asarray(rig.right.dist).tolist(),
        views=[
            dict(name=f"v{i:02d}", object_points=np.asarray(o).tolist(), image_points_left=np.asarray(a).tolist(),
                 image_points_right=np.asarray(b).tolist())
            for i, (o, a, b) in enumerate(
                zip(views.object_points, views.image_points_left, views.image_points_right, strict=True)
            )
        ],
    )  # fmt: skip
    (work / "corners.json").write_text(json.dumps(doc))
    return rig


def _stereo(page):
    _stereo_corners(page.work)
    page.text(
        "Two housings on a 0.2 m bar, 12 synchronised board views (`corners.json` with K1, dist1, K2, dist2 "
        "and both images' pixels per view). Both ports and the rig's R, t (x_right = R x_left + t) are fitted "
        'in one problem; the result JSON holds the rig under `"rig"`, which every `--rig` option reads.'
    )
    page.run("calibrate-stereo", "--corners", "corners.json", "--ratio", "1.333", "--out", "rig_result.json",
             "--plots", "plots")  # fmt: skip
    page.file("rig_result.json", json_keys=["rms_px", "held"])
    page.figure("plots/per_view_rms.png", "per-view RMS of both cameras (flatport calibrate-stereo --plots)")


def _triangulation(page):
    from flatport.data_synth.rig import stereo_scene_points

    rig = _stereo_corners(page.work)
    page.text("The rig first (as on the stereo page), quietly:")
    page.run("calibrate-stereo", "--corners", "corners.json", "--ratio", "1.333", "--out", "rig_result.json",
             "--quiet")  # fmt: skip
    scene = stereo_scene_points(rig, 6, depth=(1.0, 3.0), seed=7, noise_px=0.2)
    for side, uv in (("L", scene.pixels_left), ("R", scene.pixels_right)):
        rows = ["id,u,v", *(f"{i},{u:.3f},{v:.3f}" for i, (u, v) in enumerate(np.asarray(uv)))]
        (page.work / f"{side}.csv").write_text("\n".join(rows) + "\n")
    (page.work / "pairs.csv").write_text("id_a,id_b\n0,1\n2,3\n4,5\n")
    page.text(
        "Matched pixels of six points 1-3 m away (`L.csv`, `R.csv`: `id,u,v`), and three pairs of them to "
        "measure (`pairs.csv`: `id_a,id_b`, e.g. snout and tail of a fish):"
    )
    page.file("L.csv", head=4)
    page.run("triangulate", "--rig", "rig_result.json", "--left", "L.csv", "--right", "R.csv", "--method",
             "refined", "--pairs", "pairs.csv", "--out", "points.csv")  # fmt: skip
    page.text("Points in the left camera's frame (metres), with the rays' gap and the reprojection errors:")
    page.file("points.csv", head=7)
    page.text("Lengths, with sigma from the refined covariances for `--sigma-px` (0.2 px):")
    page.file("points_lengths.csv", head=4)


def _dense(page):
    from flatport import opencv_adapter
    from flatport.calib import StereoRig
    from flatport.data_synth import fish_scene, render_stereo_pair, scaled_rig
    from flatport.data_synth.rig import stereo_rig

    rig = scaled_rig(stereo_rig(0.2), 0.5)
    pair = render_stereo_pair(
        rig, fish_scene(1.2, 2.6, seed=3), supersample=1, blur_px=0.5, noise_std=1.0, seed=3
    )
    for side, img in (("left", pair.left), ("right", pair.right)):
        opencv_adapter.write_image(page.work / f"{side}.png", np.clip(np.rint(img), 0, 255).astype(np.uint8))
    StereoRig(rig.left, rig.right, rig.R, rig.t, rig.image_size).save(page.work / "rig.json")
    page.text(
        "A fish 1.2 m away before a textured background at 2.6 m, rendered through both housings at 640x480 "
        "(`left.png`, `right.png`; `rig.json` the rig that rendered them). `dense` sweeps depth planes in the "
        "exact refractive geometry (no rectification) and writes a depth picture and a coloured point cloud:"
    )
    page.figure("left.png", "the left image")
    page.run("dense", "--rig", "rig.json", "--left", "left.png", "--right", "right.png", "--depth-range", "0.8",
             "3.5", "--out", "cloud.ply", "--depth", "depth.png")  # fmt: skip
    page.figure("depth.png", "depth (z in the left camera frame) that flatport dense drew")


def _rig(page):
    from flatport.data_synth import lab_rig_scene

    lab = lab_rig_scene(0)
    doc = dict(
        cameras={n: dict(K=np.asarray(K).tolist(), dist=np.asarray(d).tolist()) for n, (K, d) in lab.in_air.items()},
        frames=[
            {n: dict(object_points=np.asarray(o).tolist(), image_points=np.asarray(p).tolist()) for n, (o, p) in f.items()}
            for f in lab.frames
        ],
    )  # fmt: skip
    (page.work / "corners.json").write_text(json.dumps(doc))
    truth = ", ".join(
        f"{w} d = {1e3 * float(port.distance):.2f} mm, tilt {np.degrees(np.arccos(float(port.normal[2]))):.2f} deg"
        for w, port in lab.walls.items()
    )
    page.text(
        "A tank with two glass walls 60 degrees apart and two cameras behind each (cam1, cam2 behind wall_a; "
        "cam3, cam4 behind wall_b), one synchronised view of a dot target on three depths "
        "(`data_synth.lab_rig_scene(0)`; `corners.json`: per camera the in-air K and distortion, per frame "
        "the dots each camera saw). Each `--ports` names a port group: one plane (here a 6 mm glass slab, "
        "`--layer`, held with `--fix thickness`) shared by the cameras behind it, fitted with the cameras' "
        "poses in one problem. Without `--ports` every camera has its own port; `--shared-port` puts all "
        "of them behind one interface."
    )
    page.run("calibrate-rig", "--corners", "corners.json", "--ports", "wall_a=cam1,cam2", "--ports",
             "wall_b=cam3,cam4", "--ratio", "1.333", "--layer", "0.006:1.49", "--fix", "thickness", "--out",
             "rig.json")  # fmt: skip
    page.text(
        f"The scene's truth, in the frame of each group's first camera: {truth}. One view of the target "
        "leaves the walls' distances loose (the sigmas above); more views, or a measured distance as a prior "
        "(`--prior wall_a.distance=0.06:0.002`), tighten them. The output holds the rig with its port groups "
        '(`"rig"`, which `--rig` options and `flatport convert` read) and the fit (`"result"`):'
    )
    page.file("rig.json", json_keys=["camera_names", "port_groups"], under="rig")
    page.file("rig.json", json_keys=["rms_px", "held", "warnings"], under="result")


def _stereo_rig_file(work):
    """The demo's stereo rig (data_synth.stereo_rig, 0.2 m baseline) as the JSON calibrate-stereo writes."""
    from flatport.calib import StereoRig
    from flatport.data_synth import stereo_rig

    rig = stereo_rig(0.2)
    StereoRig(rig.left, rig.right, rig.R, rig.t, rig.image_size).save(work / "rig.json")
    return rig


def _conversion(page):
    _stereo_rig_file(page.work)
    page.text(
        "A stereo rig of two housings behind 5 cm ports (`rig.json`, as `flatport calibrate-stereo` writes "
        "it) handed to other tools, and read back. The format follows the path (`.yaml` is OpenCV's, `.json` "
        "flatport's) or is named before it. OpenCV's `stereoCalibrate` YAML (K1, D1, K2, D2, R, T) with the "
        "ports beside it, and refractive COLMAP's text model:"
    )
    page.run("convert", "--from", "rig.json", "--to", "stereo.yaml")
    page.file("stereo.yaml", head=24)
    page.run("convert", "--from", "rig.json", "--to", "colmap", "model")
    page.file("model/cameras.txt", head=8)
    page.text(
        "(COLMAP counts pixels from the top-left pixel's corner, flatport from its centre: the principal point "
        "moves by half a pixel.)"
    )
    page.text(
        "OpenPTV centres its lens distortion on the sensor, not on the principal point: a conversion that "
        "cannot be exact is refused, with the error it would make over the image,"
    )
    page.run("convert", "--from", "rig.json", "--to", "openptv", "ptv", status=1)
    page.text("and done when that error is accepted (`--max-error-px`):")
    page.run("convert", "--from", "rig.json", "--to", "openptv", "ptv", "--max-error-px", "0.2")
    page.file("ptv/cal/cam1.tif.ori", head=12)
    page.text("Back from OpenPTV's project folder to a flatport rig:")
    page.run("convert", "--from", "openptv", "ptv", "--to", "from_ptv.json", "--max-error-px", "0.2")
    page.text(
        "AquaCal models one water surface above all its cameras (a shared port): two housings with a port "
        "each are refused, with the reason. A rig from `flatport calibrate-rig --shared-port` converts."
    )
    page.run("convert", "--from", "rig.json", "--to", "aquacal", "calibration.json", "--aquacal-board",
             "9x6,0.03,0.022,DICT_4X4_50", status=1)  # fmt: skip
    page.text("calibmar's housing file holds one camera:")
    page.run("convert", "--from", "rig.json", "--to", "calibmar", "housing.yaml", status=1)
    page.run("convert", "--from", "rig.json", "--to", "calibmar", "housing.yaml", "--cameras", "0")
    page.file("housing.yaml", head=20)


def _measure_session(page, rig):
    """Run `flatport measure` on a rendered fish video, send it two clicked points and a length as the page
    does (its JSON calls), export, stop it with Ctrl+C; its output, the calls and the export go on the page."""
    import signal
    import urllib.request

    from flatport import data_synth, opencv_adapter
    from flatport.calib import StereoRig

    small = data_synth.scaled_rig(rig, 0.25)
    StereoRig(small.left, small.right, small.R, small.t, small.image_size).save(page.work / "small_rig.json")
    video = data_synth.fish_video(small, n_frames=30, length=0.4)
    opencv_adapter.write_video(page.work / "left.mp4", video.left, fps=25.0)
    opencv_adapter.write_video(page.work / "right.mp4", video.right, fps=25.0)
    argv = ["measure", "--rig", "small_rig.json", "--left", "left.mp4", "--right", "right.mp4",
            "--no-browser"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "flatport.cli.main", *argv],
        cwd=page.work,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    out, url = [], None
    try:
        for line in proc.stdout:
            out.append(line.rstrip())
            if "serving http" in line:
                url = line.split("serving ")[1].split()[0].rstrip("/")
                break
        if url is None:
            raise SystemExit("gen_workflows: flatport measure stopped:\n" + "\n".join(out))

        def post(path, body):
            req = urllib.request.Request(url + path, data=json.dumps(body).encode(), method="POST")
            req.add_header("Content-Type", "application/json")
            with urllib.request.urlopen(req, timeout=600) as r:
                return json.loads(r.read())

        frame, ids, calls = 15, [], []
        for label, (uv_l, uv_r) in (
            ("snout", (video.snout_left_px[frame], video.snout_right_px[frame])),
            ("tail", (video.tail_left_px[frame], video.tail_right_px[frame])),
        ):
            body = dict(uv_left=np.round(uv_l, 1).tolist(), uv_right=np.round(uv_r, 1).tolist(),
                        frame_left=frame, frame_right=frame, label=label)  # fmt: skip
            ids.append(post("/api/point", body)["id"])
            calls.append(f"POST /api/point {json.dumps(body)}")
        length = post("/api/length", dict(a=ids[0], b=ids[1], label="Sparidae Chrysophrys auratus"))["result"]
        calls.append(f"POST /api/length {json.dumps(dict(a=ids[0], b=ids[1]))}")
        files = post("/api/export", {})["files"]
        calls.append("POST /api/export {}")
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    out += rest.rstrip().splitlines()
    out = [ln.replace(url, "http://127.0.0.1:PORT") for ln in out]
    page.lines += ["```", f"$ flatport {shlex.join(argv)}", *out, "```", ""]
    page.text(
        "Meanwhile on the page: the snout and the tail of the fish clicked in frame 15 of both views (to 0.1 "
        "px), joined as a length, exported (E). These are the page's own JSON calls, sent here by the docs' "
        "generator:",
    )
    page.text("```", *calls, "```")
    page.text(
        f"The length: {1e3 * length['length']:.1f} mm, sigma {1e3 * length['sigma']:.1f} mm for 0.5 px of click "
        f"noise, at {length['range']:.2f} m (the rendered fish is {1e3 * video.length:.0f} mm). The export "
        f"wrote {', '.join(sorted(Path(f).name for f in files))}; its lengths table:"
    )
    page.file(next(Path(f).name for f in files if f.endswith("_lengths.csv")), head=3)  # beside left.mp4


def _advise_measure(page):
    rig = _stereo_rig_file(page.work)
    page.text(
        '`flatport advise` answers "do I need the refractive model here?" for a rig over a depth range: the '
        "reprojection error of each simplification over the image, the 3D and length errors against the "
        "Cramér–Rao floor, and the time of each model's call, measured in this run. The rig: two housings "
        "behind 5 cm ports on a 0.2 m bar (`rig.json`), 0.5 to 5 m."
    )
    page.run(
        "advise", "--rig", "rig.json", "--depth", "0.5:5", "--plot", "advise.png", "--json", "advise.json"
    )
    page.figure("advise.png", "the largest reprojection error against depth per model, and the image map of the "
                "best pinhole's worst error (flatport advise --plot)")  # fmt: skip
    page.file("advise.json", json_keys=["recommendation"])
    page.text("## Measuring lengths in stereo video")
    page.text(
        "`flatport measure` serves a local page (127.0.0.1, nothing from the network) where you click a point in "
        "the left view, its match on the exact refractive epipolar curve in the right (or press S to snap), "
        "and join points into lengths with their sigma, checked against the field's measurement rules. The "
        "rig here is the one above at a quarter of its size (320x240), the video a rendered 400 mm fish "
        "swimming past, 30 frames (`left.mp4`, `right.mp4`):",
    )
    _measure_session(page, rig)
    page.figure(
        "measure.jpg",
        "the page with a length measured on the rendered fish and the epipolar curve of a pending point "
        "(a headless Chromium screenshot: python -m tests.measure_browser --screenshot docs/measure.jpg)",
        source=Path(__file__).parent / "measure.jpg",
    )


PAGES = {
    "mono": ("Mono housing", "One camera in a flat-port housing: `flatport calibrate`.", _mono),
    "stereo": ("Stereo rig", "Two housings and their rig: `flatport calibrate-stereo`.", _stereo),
    "triangulation": (
        "Triangulation and lengths",
        "Matched pixels to 3D points, and lengths with their uncertainty: `flatport triangulate`.",
        _triangulation,
    ),
    "dense": ("Dense depth", "An image pair to a depth map and a point cloud: `flatport dense`.", _dense),
    "rig": (
        "Rig with port groups",
        "N cameras grouped behind shared ports, fitted in one problem: `flatport calibrate-rig`.",
        _rig,
    ),
    "conversion": (
        "Conversion between tools",
        "A calibration to and from OpenCV, refractive COLMAP, OpenPTV, AquaCal and calibmar: `flatport convert`.",
        _conversion,
    ),
    "advise_measure": (
        "Advice and measuring",
        "Which model a rig needs (`flatport advise`), and lengths measured in stereo video (`flatport measure`).",
        _advise_measure,
    ),
}


def main(argv):
    out = Path(argv[1] if len(argv) > 1 else Path(__file__).parent / "workflows")
    images = out / "img"
    images.mkdir(parents=True, exist_ok=True)
    for name, (title, intro, fill) in PAGES.items():
        with tempfile.TemporaryDirectory(prefix=f"{name}_") as tmp:
            work = Path(tmp) / name
            work.mkdir()
            page = Page(title, intro, work, images)
            fill(page)
            page.write(out / f"{name}.md")
        print(f"gen_workflows: {out / name}.md", flush=True)


if __name__ == "__main__":
    main(sys.argv)
