"""Write the workflow pages of the docs (docs/workflows/*.md) by running each command and keeping its output.

Every page shows the commands as a user types them and what they print, run now on synthetic data that
flatport.data_synth makes (a housing behind a 5 cm port, a stereo rig of two housings, a rendered fish
scene), plus the figures the commands draw. Nothing on a page is typed by hand: `make docs` reruns this
before mkdocs builds the site, so the pages follow the code. The pages are build output (not in git).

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

# Pages other issues are building; each says where the workflow stands until its generator is written here.
STUBS = {
    "rig": (
        "Rig with port groups",
        "`flatport.calib.calibrate_rig` fits N cameras with a port each or one shared interface (see the API "
        "reference, `flatport.calib`). The page with the port-group commands and their output comes with the "
        "port-group work (its own issue).",
    ),
    "conversion": (
        "Conversion between tools",
        "Readers and writers for OpenPTV, refractive COLMAP, calibmar, AquaCal and OpenCV YAML "
        "(`flatport convert`) are being built in their own issue; this page will show their commands and "
        "output.",
    ),
}


class Page:
    """A markdown page whose commands run in `work` (a temporary folder)."""

    def __init__(self, title, intro, work, images):
        self.lines = [f"# {title}", "", intro, ""]
        self.work, self.images = work, images

    def text(self, *paragraphs):
        self.lines += [*paragraphs, ""]

    def run(self, *argv, show_lines=None):
        """Run `flatport ARGV` in the work folder; the command and its stdout and stderr go on the page."""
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
        if done.returncode != 0:
            raise SystemExit(f"gen_workflows: flatport {' '.join(argv)} failed:\n{done.stdout}")
        out = done.stdout.rstrip().splitlines()
        if show_lines is not None and len(out) > show_lines:
            out = [*out[:show_lines], f"... ({len(out) - show_lines} more lines)"]
        self.lines += ["```", f"$ flatport {shlex.join(argv)}", *out, "```", ""]
        self.lines += [f"(exit 0, {seconds:.1f} s wall here, compilation included)", ""]

    def file(self, name, head=None, json_keys=None):
        """Part of an output file: its first `head` lines, or the keys `json_keys` of a JSON document."""
        path = self.work / name
        if json_keys is not None:
            doc = json.loads(path.read_text())
            body = json.dumps({k: doc[k] for k in json_keys if k in doc}, indent=1)
        else:
            lines = path.read_text().splitlines()
            body = "\n".join(
                lines[:head] + ([f"... ({len(lines) - head} more lines)"] if len(lines) > head else [])
            )
        self.lines += [f"`{name}`:", "", "```", body, "```", ""]

    def figure(self, name, caption):
        target = self.images / f"{Path(self.work).name}_{Path(name).name}"
        shutil.copy(self.work / name, target)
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


PAGES = {
    "mono": ("Mono housing", "One camera in a flat-port housing: `flatport calibrate`.", _mono),
    "stereo": ("Stereo rig", "Two housings and their rig: `flatport calibrate-stereo`.", _stereo),
    "triangulation": (
        "Triangulation and lengths",
        "Matched pixels to 3D points, and lengths with their uncertainty: `flatport triangulate`.",
        _triangulation,
    ),
    "dense": ("Dense depth", "An image pair to a depth map and a point cloud: `flatport dense`.", _dense),
}


def main(argv):
    out = Path(argv[1] if len(argv) > 1 else Path(__file__).parent / "workflows")
    images = out / "img"
    images.mkdir(parents=True, exist_ok=True)
    for name, (title, text) in STUBS.items():
        page = Page(title, text, None, images)
        page.text("*This page is a stub.*")
        page.write(out / f"{name}.md")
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
