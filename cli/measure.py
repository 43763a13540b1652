"""`flatport measure`: measure fish (or anything) in stereo video, in a local browser page.

    flatport measure --rig rig.json --left L.mp4 --right R.mp4 [--session S.json] [--export-dir DIR]
                     [--depth-range 0.3 20] [--sigma-px 0.5] [--port 0] [--no-browser]

--left/--right are video files (anything OpenCV's video I/O decodes), folders of images, or quoted globs
('left/*.png'). Frames must have the rig's image_size. The command serves a page on 127.0.0.1 at a free port
(printed; opened in the browser when one is found); Ctrl+C stops it. Nothing on the page comes from the
network: it works offline.

On the page: click a point in the left view and the right view draws its exact refractive epipolar curve over
--depth-range; click its match on the curve, or press S to snap (a ZNCC search along the curve, refined to a
fraction of a pixel). The point's 3D position, sigma (the axes of its covariance ellipsoid, for click noise
--sigma-px), reprojection errors, RMS and range show at once. In length mode every two points make a length
(snout-fork, say) with its precision sigma_L, RMS, range and direction, checked against the field's
measurement rules (defaults: range <= 8 m, RMS <= 20 mm, precision/length <= 10 %; direction <= 45 deg and
precision <= 10 mm optional), each with a species/label and a comment. Keys: the page's "?" lists them.

The session (--session, default <left stem>_measure.json beside the left video) is saved on every change
(atomically) and resumed when the command runs again. Export (button or E) writes, into --export-dir (default:
the session's folder): <stem>_lengths.csv, <stem>_points.csv, <stem>_export.json, and EventMeasure-style
<OpCode>_Lengths.txt and <OpCode>_3DPoints.txt (tab-separated, millimetres), which CheckEM reads (its
campaignid is the file name's stem, its sample the OpCode). With --campaign NAME they are NAME_Lengths.txt and
NAME_3DPoints.txt, and every session of the campaign exports into the same two files: an export replaces the
rows of its own OpCode and keeps the others'.
"""

import sys
from pathlib import Path

from . import _inputs, _io

DEFAULT_SIGMA_PX = 0.5
DEFAULT_DEPTH_RANGE = (0.3, 20.0)


def add_parser(subparsers):
    p = _inputs.add_command(
        subparsers, "measure", "measure lengths in stereo video in a local browser page", __doc__
    )
    p.add_argument("--rig", required=True, help="rig JSON from `flatport calibrate-stereo`")
    p.add_argument("--left", required=True, help="left video, image folder or quoted glob")
    p.add_argument("--right", required=True, help="right video, image folder or quoted glob")
    p.add_argument("--session", help="session JSON (default: <left stem>_measure.json beside the left input)")
    p.add_argument("--export-dir", help="folder of the exports (default: the session's folder)")
    p.add_argument("--opcode", help="EventMeasure OpCode of the exports (default: the left input's stem)")
    p.add_argument(
        "--campaign",
        help="name the EventMeasure-style files <campaign>_Lengths.txt / _3DPoints.txt, shared by the sessions "
        "of one campaign: an export replaces its own OpCode's rows and keeps the others' (default: <OpCode>_...)",
    )
    p.add_argument(
        "--depth-range", nargs=2, type=float, metavar=("NEAR", "FAR"),
        help="depths [m, left camera z] the epipolar curve and the snap cover (default: the session's, or 0.3 20)",
    )  # fmt: skip
    p.add_argument(
        "--sigma-px", type=float,
        help="click noise [px] of the sigmas (default: the session's, or 0.5; a session keeps the one it began with)",
    )  # fmt: skip
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default 0: a free one)")
    p.add_argument("--no-browser", action="store_true", help="print the address only")
    p.set_defaults(func=run)
    return p


def _default_stem(spec):
    path = Path(spec)
    if path.is_dir():
        return path, path.name or "measure"
    if path.is_file():
        return path.parent, path.stem
    return Path(str(spec)).parent, Path(str(spec)).parent.name or "measure"


def prepare(args):
    """Everything before serving: options and inputs checked, the session opened. Returns the server's App."""
    import math

    from ._measure import frames, geometry, server, session

    if args.sigma_px is not None and not (math.isfinite(args.sigma_px) and args.sigma_px > 0):
        raise _io.CommandError(f"--sigma-px must be a positive pixel standard deviation, got {args.sigma_px}")
    if not 0 <= args.port <= 65535:
        raise _io.CommandError(f"--port must be 0..65535, got {args.port}")
    _io.check_input(args.rig, "--rig")
    folder, stem = _default_stem(args.left)
    spath = _io.check_output(args.session or folder / f"{stem}_measure.json", "--session", (".json",))
    sigma_px, depth_range = _resumed_options(spath, args.sigma_px, args.depth_range)
    export_dir = _io.check_output_folder(args.export_dir or spath.parent, "--export-dir")
    from flatport.calib import StereoRig

    rig = StereoRig.load(args.rig)
    size = rig.image_size
    sources = {
        "left": frames.FrameSource(args.left, "--left", size),
        "right": frames.FrameSource(args.right, "--right", size),
    }
    if size is None:
        size = sources["left"].size
        if sources["right"].size != size:
            raise _io.CommandError(
                f"--left frames are {size[0]}x{size[1]} px, --right frames {sources['right'].size[0]}x"
                f"{sources['right'].size[1]}; the rig carries no image_size to say which is right"
            )
    measurer = geometry.Measurer(rig, depth_range, sigma_px, size)
    opcode = args.opcode or stem
    sess = session.Session.open(spath, measurer, sources, Path(args.rig), args.left, args.right, opcode)
    given = {k: v for k, v in (("opcode", args.opcode), ("campaign", args.campaign)) if v is not None}
    if any(sess.state.get(k) != v for k, v in given.items()):  # options given again on resuming: they win
        sess.settings(**given)
    return server.App(sess, Path(export_dir), spath.stem.removesuffix("_measure"))


def _resumed_options(spath, sigma_px, depth_range):
    """--sigma-px and --depth-range: as given, else the session's (when it exists), else the defaults. A session's
    sigmas belong to its sigma_px: another one is refused. (A malformed session file is Session.open's error.)"""
    import json

    stored = {}
    if spath.is_file():
        try:
            doc = json.loads(spath.read_text(encoding="utf-8"))
            stored = doc if isinstance(doc, dict) else {}
        except (UnicodeDecodeError, json.JSONDecodeError):
            pass
    old_sigma = stored.get("sigma_px")
    if sigma_px is not None and old_sigma is not None and sigma_px != old_sigma:
        raise _io.CommandError(
            f"--sigma-px {sigma_px}: the session {spath} was measured with {old_sigma} px (its sigmas are for "
            "that); leave --sigma-px out to resume it, or start another --session"
        )
    sigma_px = sigma_px if sigma_px is not None else old_sigma if old_sigma is not None else DEFAULT_SIGMA_PX
    if depth_range is None:
        depth_range = stored.get("depth_range") or DEFAULT_DEPTH_RANGE
    return sigma_px, tuple(depth_range)


def warm_up(app):
    """Compile the curve and the triangulation once, so that the first click answers at once."""
    w, h = app.s.m.image_size
    uv = [w / 2, h / 2]
    c, _ = app.s.m.curve(uv)
    app.s.m.point(uv, c[len(c) // 2].tolist() if len(c) else uv)


def run(args):
    import threading
    import webbrowser

    from ._measure import server

    app = prepare(args)
    httpd = server.serve(app, args.port)
    url = f"http://127.0.0.1:{httpd.server_address[1]}/"
    print(f"measure: session {app.s.path}; exports to {app.export_dir}", file=sys.stderr)
    print("measure: warming up (compiling the geometry kernels) ...", file=sys.stderr)
    warm_up(app)
    print(f"measure: serving {url}  (Ctrl+C stops)", flush=True)
    if not args.no_browser:
        try:
            opened = webbrowser.get() is not None and webbrowser.open(url)
        except webbrowser.Error:
            opened = False
        if not opened:
            print("measure: no browser found; open the address above", file=sys.stderr)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        thread.join()
    except KeyboardInterrupt:
        pass
    finally:
        httpd.shutdown()
        httpd.server_close()
    print("measure: stopped; the session is saved", file=sys.stderr)
    return 0
