"""`python -m benchmarks` (what `make bench` runs): run every benchmark section and write docs/benchmarks.md + docs/benchmarks.json.

Each section is a function returning JSON-able rows; the markdown is generated from the same rows, so every
number in the report comes from this command. Sections that need a missing component (AquaCal's environment)
say so in the report instead of failing.
"""

import argparse
import importlib
import json
import os
import sys
import time
from pathlib import Path


def build_parser():
    p = argparse.ArgumentParser(
        prog="python -m benchmarks", description="run the benchmarks and write docs/benchmarks.md and .json"
    )
    p.add_argument("--out", default="docs", help="output folder (default: docs)")
    p.add_argument("--quick", action="store_true", help="smaller N and fewer repeats (smoke run)")
    p.add_argument("--aquacal-python", default=None, help="python of AquaCal's own venv (make bench sets it)")
    p.add_argument(
        "--only",
        default=None,
        help="comma-separated section names to run; a name also selects the sections it prefixes up to an "
        "underscore (robust: robust_calibration)",
    )
    p.add_argument(
        "--render",
        action="store_true",
        help="rewrite the .md from the .json without running anything (after a merge)",
    )
    return p


def _fmt(v):
    if isinstance(v, float):
        if v == 0 or 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}"
        return f"{v:.3g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return "" if v is None else str(v)


def table(rows):
    if not rows:
        return "(no rows)\n"
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _sections(args):
    from benchmarks import refrax_bench as rb

    n = 400_000 if args.quick else 4_000_000
    reps = 3 if args.quick else 5
    n_ref = 300 if args.quick else 2000
    from benchmarks import dask_stream, public_speed

    secs = [
        (
            "public_speed",
            "The speed a user gets: public calls, numpy in and out",
            "Every row calls the function as the README shows it (`as_written`), numpy in and numpy out, "
            f"N = {4_000_000 if not args.quick else 1 << 18:,} points or pairs; rows interleaved round by round, "
            "median of the rounds; each row's baseline is numpy.hypot over the same input arrays, timed just "
            "before it in the same round (`ratio_to_hypot`: call time / baseline time, median over rounds). "
            "Rows whose `pattern` is not the public call are other ways to call the same kernels, for "
            "comparison only. Cameras: 1280x960, f = 1000 px, k1 = -0.05, k2 = 0.01; the rig of the "
            "triangulation section. The VM is shared with other jobs: compare ratios before absolute rates.",
            lambda log: public_speed.run_public_speed(quick=args.quick),
        ),
        (
            "cli_cold_start",
            "Cold starts: each CLI command as a new process, without and with the compilation cache",
            "Each command runs twice as a subprocess with a compilation cache folder of its own "
            "(FLATPORT_CACHE_DIR): the first process starts from an empty cache (the first run on a machine), "
            "the second loads what the first compiled (every later run). Wall and CPU seconds of each process "
            "(CPU: user + system of the child, getrusage); the VM is shared, so wall time includes waiting.",
            lambda log: __import__("benchmarks.cli_bench", fromlist=["x"]).run_cli_bench(
                quick=args.quick, log=log
            ),
        ),
        (
            "small_jobs",
            "Small jobs start fast: each small command as a new process on a filled cache (target 1.5 s)",
            "Each command (triangulate 1,000 pairs, advise, convert, match a 160 x 120 pair, measure until its "
            "server is up, refine 8 frames x 150 tracks) runs once on an empty cache folder of its own, then "
            "3 more new processes on the folder it filled (median wall and CPU s, the 1-minute load before "
            "each), then once under `python -X importtime` for the imports' share (wall). The VM is shared: "
            "CPU seconds are the comparable figure. `python -m benchmarks.cli_bench --small` alone.",
            lambda log: __import__("benchmarks.cli_bench", fromlist=["x"]).run_small_jobs(log=log),
        ),
        (
            "dask_stream",
            "An archive larger than memory through the CLI on Dask: peak memory",
            "The rows stream file pair by file pair (a window of 2 x cores pairs in flight), so the peak resident "
            "memory of the process stays near a few pairs' worth, not the archive's.",
            lambda log: dask_stream.run_dask_stream(quick=args.quick, log=log),
        ),
        (
            "refrax_methods",
            "Refrax: every method on every stress family",
            "Errors in units of kappa*eps against a 50-digit mpmath reference (kappa: the root's relative "
            f"condition number), {n_ref} points per family; failures: non-finite or > 1e-6 relative error. "
            f"Speed: N = {n:,} points of the family (tiled), warm, median of {reps} runs; numpy_roots is timed on "
            "2000 points (Python loop).",
            lambda log: rb.refrax_methods(n_ref, n, reps, log=log),
        ),
        (
            "refrax_scalar_port",
            "Refrax with one port (scalar e, r), N points",
            "The real-camera case: per-point e and r arrays cost memory traffic that a fixed port does not.",
            lambda log: [rb.scalar_port_speed(n, reps)],
        ),
        (
            "halley_pareto",
            "Error against run time: Halley step count",
            "Worst error over all stress families vs cost on the typical family.",
            lambda log: rb.halley_pareto(n_ref, n, reps, log=log),
        ),
        (
            "projection",
            "RefractiveCamera.project, and AquaCal's refractive_project_batch on the same points",
            "1280x960, f = 1000 px, k1 = -0.05, port 5 cm tilted 1 deg, points 1-3 m. AquaCal runs in its own "
            "venv (it pins another OpenCV), IPP disabled as its notes advise, on the first 100k points.",
            lambda log: [rb.projection(n, reps, args.aquacal_python, 20_000 if args.quick else 100_000, log)],
        ),
        (
            "pinhole_cost",
            "What ignoring refraction costs (pixels)",
            "Points at the given depth seen through a 5 cm port; a pixel grid over the whole image.",
            lambda log: rb.pinhole_cost(),
        ),
        (
            "io_aquacal",
            "flatport.io against AquaCal's own loader and projector",
            "A calibration.json written by flatport.io.write_aquacal (three cameras above one water surface, "
            "distorted lenses, a reference frame tilted 2.1 deg), read by AquaCal's load_calibration and "
            "projected by its refractive_project_batch; max |AquaCal - flatport| over the points seen by all.",
            lambda log: __import__("benchmarks.io_bench", fromlist=["x"]).run_io_aquacal(
                args.aquacal_python, log
            ),
        ),
        (
            "io_openptv",
            "flatport.io against OpenPTV's own library (optv)",
            "An OpenPTV folder written by flatport.io.write_openptv (three cameras before a tilted aquarium wall, "
            "lenses distorted about the sensor centre), read and projected by optv (.venv-optv): max |optv - "
            "flatport|. In water, optv's multimedia iteration stops at |dr| < 1e-3 mm (multimed_r_nlay), which "
            "is the difference; in air nothing iterates. reread: optv's own writer rewrites the files (angles "
            "and addpar to 8 decimals, xh, yh, cc to 4) and flatport reads them: optv's rounding.",
            lambda log: __import__("benchmarks.io_bench", fromlist=["x"]).run_io_openptv(None, log),
        ),
        (
            "io_colmap",
            "flatport.io against COLMAP's own library (pycolmap)",
            "A COLMAP text model written by flatport.io.write_colmap (three cameras: FULL_OPENCV, OPENCV, PINHOLE), "
            "read by pycolmap (.venv-pycolmap) and projected by its Image.project_point for world points: max "
            "|COLMAP - flatport| (COLMAP's pixels less 0.5). COLMAP has no FLATPORT (colmap_underwater adds it): "
            "the ports refract nothing (ratio 1) and the FLATPORT part is cut, so this checks the lens models, the "
            "pixel convention and the poses; the flat port itself is checked against its equations in the tests.",
            lambda log: __import__("benchmarks.io_bench", fromlist=["x"]).run_io_colmap(None, log),
        ),
    ]
    for modname, fname, key, title, note in (
        ("benchmarks.calib_bench", "run_calib_bench", "calibration", "Calibration", ""),
        (
            "benchmarks.calib_bench",
            "run_stereo_calib_bench",
            "stereo_calibration",
            "Stereo calibration against its Cramér–Rao bound",
            "",
        ),
        (
            "benchmarks.calib_bound_bench",
            "run_calib_bound_bench",
            "calibration_bound",
            "Calibration spread against its Cramér–Rao bound (Monte Carlo)",
            "benchmarks/calib_bound_bench.py's docstring defines the scenes and z = error / sigma_CRB; rms_z is 1 "
            "where the bound describes the spread (standard error ~0.13 at 30 seeds).",
        ),
        (
            "benchmarks.capture_bench",
            "run_capture_bench",
            "capture",
            "Calibration on real-capture renders (`flatport calibrate --images`)",
            "648 x 486 renders with water colour and haze, vignetting, sensor grain, blur and a hand over the "
            "board in one view, through the real command; d and the normal against the truth and their "
            "Cramér–Rao bound at the truth (for the groups the fit kept free, at the pixel noise it estimated).",
        ),
        (
            "benchmarks.robust_bench",
            "run_robust_bench",
            "robust_calibration",
            "Calibration without a lucky start: calibmar's flat-port test and hard ports",
            "calibmar: their BasicHousingCalibrationFlat rebuilt from its parameters (our noise draws); ML from "
            "28 tight fits. single_view: one view of 144 corners on two planes through a 260 mm tank. "
            "planar_once: one view of the 9 x 6 board (0.8 m, tilted 30 deg). hard_ports: tilt 0-15 deg, glass "
            "5-20 mm, d 5-100 mm (every sixth seed 1 mm), normal, d and r free; z = error / CRB sigma; the "
            "summary's rmse_over_crb per parameter against the issue's bar 1.25.",
        ),
        (
            "benchmarks.rig_bench",
            "run_rig_bench",
            "rig_calibration",
            "Rig calibration: cameras above one water surface (AquaCal's scenario), flatport and AquaCal",
            "AquaCal 2.1.0's 'minimal' preset regenerated from its parameters (its own detections to 6e-13 px): 2 "
            "cameras 1.03 m above the water, 10 ChArUco frames, 0.3 px. flatport in fresh child processes: cold = "
            "first calibration of the process, compilation included (imports apart), warm = median of later calls. "
            "AquaCal (own venv, OPENCV_IPP disabled): its Stages 2 + 3. plane_d_err: the water plane's distance "
            "from the reference camera minus the truth; bound: Cramér–Rao of that distance at the truth.",
        ),
        (
            "benchmarks.lab_rig_bench",
            "run_lab_rig_bench",
            "lab_rig",
            "A lab's tank rig: four cameras behind two glass walls, port groups, against the Cramér–Rao bound",
            "data_synth.lab_rig_scene (issue 25): 4 cameras, 2 walls of 6 mm glass 60 deg apart, one view each of "
            "a 12 x 9 dot target on three depths (16 mm) at 0.45 m, 0.7-1 px, a third of the target hidden from "
            "cam2 and cam4; 50 seeds. cost_over_truth <= 1: no fit in a worse basin; rmse_over_crb per group "
            "over the seeds where the fit determined it, against the bar 1.25.",
        ),
        ("benchmarks.triangulate_bench", "run_triangulate_bench", "triangulation", "Triangulation", ""),
        ("benchmarks.refractor_bench", "run_refractor_bench", "refractor", "Refractor transform", ""),
        (
            "benchmarks.pareto_bench",
            "run_pareto_bench",
            "pareto",
            "Error against run time (Pareto fronts)",
            "",
        ),
        (
            "benchmarks.stability_bench",
            "run_stability_bench",
            "stability",
            "Stability on stiff and extreme cases",
            "",
        ),
        (
            "benchmarks.calib_speed",
            "run_calib_speed",
            "calib_speed",
            "Calibration speed: the public call in a new process (empty cache, filled cache, warm)",
            "benchmarks/calib_speed.py's docstring defines the rows. cpu_seconds beside seconds: on the shared VM "
            "read ratio_to_baseline (call / a numpy.hypot baseline timed just before, same process) and the CPU "
            "seconds before the wall seconds.",
        ),
        (
            "benchmarks.scaling_bench",
            "run_scaling_bench",
            "scaling",
            "How cost grows with N and with views",
            "",
        ),
        (
            "benchmarks.core_bench",
            "run_core_bench",
            "core_scaling",
            "Speed against the cores a process may use",
            "N = 1M; each row a child process pinned with os.sched_setaffinity before JAX starts. XLA:CPU splits "
            "a loop evenly over its threads, so on a VM whose vCPUs do not scale one pinned core can beat all "
            "of them: compare these rows before reading the other speed tables against a target.",
        ),
        (
            "benchmarks.dense_bench",
            "run_dense_bench",
            "dense",
            "From image pairs to 3D: epipolar curves, feature matching, dense stereo",
            "Rendered textured scenes with exact depth (benchmarks/dense_bench.py's docstring defines every "
            "column); the rig is the typical 1280x960 one (--quick: 640x480, three scenes). Targets (issue 14): "
            "flatport's median depth error <= 0.3 % at 1-3 m on the textured plane, |bias| within its standard "
            "error, <= 30 s per 1280x960 pair on 2 cores.",
        ),
        (
            "benchmarks.dense_last_pass",
            "run_dense_last_pass",
            "dense_last_pass",
            "The dense last pass from exact centres: where its bias comes from",
            "benchmarks/dense_last_pass.py's docstring defines the rows. Errors along the epipolar curve [px, + = "
            "nearer] and of depth [ppm]; means over held-out seeds with their standard error across seeds.",
        ),
        (
            "benchmarks.dense_fast",
            "run_dense_fast",
            "dense_fast",
            'Dense depth at the speed of the pinhole practice (dense_stereo coarse="sgbm")',
            "benchmarks/dense_fast.py's docstring defines the rows. Targets (issue 26): later pairs <= the "
            "practice's StereoSGBM, a new process's first pair <= 2x, median <= 0.05 % at 1-3 m, no bias beyond "
            "one standard error, valid share >= SGBM's in air; a 4K pair within 4 GB and <= 10x 1280x960's time.",
        ),
        (
            "benchmarks.measure_bench",
            "run_measure_bench",
            "measure",
            "`flatport measure`: the endpoints a click waits for",
            "HTTP round trips to the local server on the rendered fish video (benchmarks/measure_bench.py's "
            "docstring defines the rows); targets (issue 21): curve <= 50 ms, snap <= 200 ms on 2 cores.",
        ),
        (
            "benchmarks.advise_bench",
            "run_advise_bench",
            "advise",
            "Do I need the refractive model? (`flatport.advise` on the README's rigs)",
            "benchmarks/advise_bench.py's docstring; the page docs/do_i_need_the_refractive_model.md. Target "
            "(issue 24): <= 5 s on a stereo rig, the fits included (warm_s, and new_process_s: a new process "
            "with a filled compilation cache); each time beside its load average and CPU time.",
        ),
        (
            "benchmarks.scene_bench",
            "run_scene_bench",
            "scene",
            "Calibration from the scene itself: a stereo rig refined over its own tracks (no board)",
            "benchmarks/scene_bench.py's docstring defines the rows (issue 20): speed rows cold and warm, LM steps "
            "and seconds per step against frames x tracks (target: 30 x 1,500 in <= 20 s on 2 cores); recovery "
            "rows: z = error / the fit's own std over 20 registered seeds, from the housing's nominal specs; "
            "render rows: the same from scene_tracks on rendered JPEG frames of a seafloor and a fish (20 "
            "registered seeds), and the held-out frame's dense depth from the refined, true and start rigs.",
        ),
        ("benchmarks.plots", "run_plots", "plots", "Pictures", ""),
    ):
        try:
            mod = importlib.import_module(modname)
        except ImportError:
            continue
        fn = getattr(mod, fname)
        secs.append((key, title, note, lambda log, fn=fn: fn(args.out, quick=args.quick)))
    return secs


def _render(section_rows):
    if isinstance(section_rows, dict):
        parts = []
        for k, v in section_rows.items():
            if isinstance(v, list) and v and isinstance(v[0], dict):
                parts.append(f"**{k}**\n\n" + table(v))
            elif isinstance(v, str) and v.endswith(".png"):
                parts.append(f"![{k}]({os.path.basename(v)})\n")
            else:
                parts.append(f"- {k}: {_fmt(v)}\n")
        return "\n".join(parts)
    return table(section_rows)


def render_markdown(report):
    """The report page: every section of the JSON report, then the machine it ran on."""
    md = [
        "# flatport benchmarks\n",
        "Generated by `make bench` (`python -m benchmarks --aquacal-python .venv-aquacal/bin/python --out docs`); "
        "do not edit by hand.\n",
    ]
    m = report["machine"]
    tail = [
        "## Machine\n",
        f"- CPU: {m['cpu']} ({m['cores']} cores), {m['platform']}, Python {m['python']}\n",
        f"- JAX backend {m['jax_backend']}, x64 {m['x64']}, XLA_FLAGS '{m['XLA_FLAGS']}'\n",
        f"- versions: {_fmt(m['versions'])}\n",
        f"- load average at start: {m['load_average_at_start']}\n",
        f"- sections completed: {', '.join(report['sections'])}\n",
    ]
    body = []
    for key, sec in report["sections"].items():
        body += [
            f"## {sec['title']}\n",
            f"_Reproduce: `python -m benchmarks --only {key}` (add `--quick` for a smoke run); machine, versions "
            "and flags at the end of this page._\n",
            f"{sec['note']}\n" if sec["note"] else "",
            _render(sec["rows"]),
        ]
        body.append(f"\n_section time {sec['seconds']:.0f} s_\n")
    return "\n".join(md + body + tail)


def run(args):
    from benchmarks._common import machine_info

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.aquacal_python:
        # the AquaCal bridge runs from a temporary folder: a relative interpreter path would not resolve there
        args.aquacal_python = str(Path(args.aquacal_python).absolute())
    only = set(args.only.split(",")) if args.only else None
    report = {
        "machine": machine_info(),
        "command": " ".join(["python -m benchmarks", *sys.argv[1:]]),
        "sections": {},
    }

    def log(msg):
        print(msg, flush=True)

    suffix = "-quick" if args.quick else ""
    previous = out / f"benchmarks{suffix}.json"
    if only and previous.exists():
        # --only reruns some sections and keeps the others from the last full run (their machine note stays).
        old = json.loads(previous.read_text())
        report["sections"] = old.get("sections", {})
        report["machine_of_kept_sections"] = old.get("machine")

    def write():
        # After every section, atomically: an interrupted run keeps what it measured (and says so).
        tmp_json = out / f".benchmarks{suffix}.json.tmp"
        tmp_md = out / f".benchmarks{suffix}.md.tmp"
        # JSON has no NaN: a value that is not finite is null (calib.jsonable), in the file and on the page alike
        from flatport.calib import jsonable

        doc = jsonable(report)
        tmp_json.write_text(json.dumps(doc, indent=1, default=float, allow_nan=False))
        tmp_md.write_text(render_markdown(doc))
        tmp_json.replace(out / f"benchmarks{suffix}.json")
        tmp_md.replace(out / f"benchmarks{suffix}.md")

    if args.render:
        report = json.loads(previous.read_text())
        write()
        print(f"[bench] rendered {out / f'benchmarks{suffix}.md'} from its .json")
        return 0

    for key, title, note, fn in _sections(args):
        if only and not any(key == name or key.startswith(name + "_") for name in only):
            continue
        log(f"[bench] {title}")
        t0 = time.perf_counter()
        rows = fn(log)
        dt = time.perf_counter() - t0
        report["sections"][key] = {"title": title, "note": note, "rows": rows, "seconds": dt}
        write()
    print(f"[bench] wrote {out / f'benchmarks{suffix}.md'} and .json")
    return 0


if __name__ == "__main__":
    sys.exit(run(build_parser().parse_args()))
