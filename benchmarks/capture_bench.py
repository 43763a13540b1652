"""Real-capture renders through the real command: `flatport calibrate --images` on rendered captures (water
colour and haze, vignetting, sensor grain, blur, a hand over the board in one view) saved as JPG and BMP, and on
the small set in tests/data; the recovered port against the truth and its Cramér–Rao bound (at the truth, for
the parameters the fit kept free, with the pixel noise the fit estimated).

Cases (`data_synth.window_scene`: 648 x 486, lens known from an in-air step, port 15 mm away tilted 3 degrees,
14 views of a 9 x 6 board at 0.35-0.8 m):
- window, no glass, JPG q85 and BMP: the model the calibration fits;
- tests/data (5 mm glass, JPG q70): the glass held at its thickness (`--layer 0.005:1.49 --fix thickness`);
- the same with the glass thickness free, and a 12-view BMP render through the 5 mm window with the glass free:
  the public real-image case that once returned a 355 mm slab and flagged nothing.
"""

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from flatport import calib
from flatport import opencv_adapter as oa
from flatport.cli.main import main
from flatport.data_synth import BoardSpec, render_capture_views, window_scene

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "window_648x486"


def _port(truth):
    import flatport

    p = truth["port"]
    return flatport.FlatPort(p["normal"], p["distance"], p["ratio"], layers=[tuple(x) for x in p["layers"]])


def _row(case, res, truth, used, seconds):
    spec = BoardSpec.from_dict(truth["board"])
    free = [g for g in res["determined"] if g in ("normal", "distance", "ratio") or g.startswith("thickness")]
    free = tuple(dict.fromkeys("thickness" if g.startswith("thickness") else g for g in free))
    rv, tv = np.asarray(truth["rvecs"])[used], np.asarray(truth["tvecs"])[used]
    crb = calib.cramer_rao_bound([spec.object_points()] * len(used), np.asarray(truth["K"]),
                                 np.asarray(truth["dist"]), _port(truth), rv, tv, res["sigma_px"], free=free)  # fmt: skip
    n_true = np.asarray(truth["port"]["normal"])
    angle = float(np.degrees(np.arccos(np.clip(np.dot(res["port"]["normal"], n_true), -1.0, 1.0))))
    d, d_true = res["port"]["distance"], truth["port"]["distance"]
    layers = res["port"]["layers"]
    row = dict(
        case=case,
        views=f"{len(res['views'])}/{res.get('detection', {}).get('n_views', len(res['views']))}",
        rms_px=res["rms_px"],
        sigma_px=res["sigma_px"],
        d_mm=d * 1e3,
        d_true_mm=d_true * 1e3,
        d_crb_mm=crb.std["distance"] * 1e3 if "distance" in free else None,
        d_err_sigmas=(d - d_true) / crb.std["distance"] if "distance" in free else None,
        normal_err_deg=angle,
        normal_crb_deg=crb.normal_deg.get(""),
        ratio=res["port"]["ratio"],
        glass_mm=layers[0][0] * 1e3 if layers else None,
        held=", ".join(f"{k} ({v['reason'].split(':')[0]})" for k, v in res["held"].items()) or "none",
        warnings="; ".join(res.get("warnings", [])) or "none",
        seconds=seconds,
    )
    return row


def _calibrate(folder, intrinsics, out, *extra):
    argv = ["calibrate", "--images", str(folder), "--board", "9x6", "--square", "0.025", "--intrinsics",
            str(intrinsics), "--out", str(out), "--quiet", *extra]  # fmt: skip
    t0 = time.perf_counter()
    rc = main(argv)
    dt = time.perf_counter() - t0
    if rc != 0:
        return None, dt
    return json.loads(Path(out).read_text()), dt


def run_capture_bench(out_dir, quick=False):
    """Rows: one per case (see the module docstring). quick: supersample 2 instead of 3 for the renders."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = window_scene(glass=None)
        images = render_capture_views(scene.camera, scene.board, scene.poses, scene.image_size, scene.effects,
                                      hand_view=scene.hand_view, supersample=2 if quick else 3, seed=11)  # fmt: skip
        truth = scene.truth_dict()
        intr = tmp / "intrinsics.yaml"
        oa.write_yaml(intr, dict(camera_matrix=np.asarray(scene.camera.K),
                                 distortion_coefficients=np.asarray(scene.camera.dist)[:5].reshape(1, -1)))  # fmt: skip
        used = [k for k in range(len(images)) if k != scene.hand_view]
        for fmt, quality in (("jpg", 85), ("bmp", None)):
            (tmp / fmt).mkdir()
            for k, img in enumerate(images):
                oa.write_image(tmp / fmt / f"view{k:02d}.{fmt}", img, jpeg_quality=quality or 95)
            res, dt = _calibrate(tmp / fmt, intr, tmp / f"{fmt}.json")
            name = f"window, no glass, {fmt.upper()}{f' q{quality}' if quality else ''}"
            rows.append(_row(name, res, truth, used, dt) if res else dict(case=name, status="failed"))
        # the public real-image case as it was run: 12 views through a 5 mm window, BMP, the glass free
        glass = window_scene(n_views=12)
        images = render_capture_views(glass.camera, glass.board, glass.poses, glass.image_size, glass.effects,
                                      hand_view=glass.hand_view, supersample=2, seed=1)  # fmt: skip
        (tmp / "glass").mkdir()
        for k, img in enumerate(images):
            oa.write_image(tmp / "glass" / f"view{k:02d}.bmp", img)
        res, dt = _calibrate(tmp / "glass", intr, tmp / "glass.json", "--layer", "0.005:1.49")
        used = [k for k in range(len(images)) if k != glass.hand_view]
        name = "window 5 mm glass, 12 views BMP, glass thickness free"
        rows.append(
            _row(name, res, glass.truth_dict(), used, dt) if res else dict(case=name, status="failed")
        )
        data_truth = json.loads((DATA / "truth.json").read_text())
        used = [k for k in range(len(data_truth["rvecs"])) if k != data_truth["hand_view"]]
        for name, extra in (
            ("tests/data, 5 mm glass held", ("--layer", "0.005:1.49", "--fix", "thickness")),
            ("tests/data, glass thickness free", ("--layer", "0.005:1.49")),
        ):
            res, dt = _calibrate(DATA / "images", DATA / "intrinsics.yaml", tmp / "data.json", *extra)
            rows.append(_row(name, res, data_truth, used, dt) if res else dict(case=name, status="failed"))
    return rows
