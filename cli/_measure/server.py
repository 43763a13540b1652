"""The local HTTP server of `flatport measure` (the standard library's http.server, bound to 127.0.0.1).

GET  /                      the page (static/index.html; app.js, app.css under /static/)
GET  /api/session           the session (state, the videos' names, frame counts, image size)
GET  /api/frame?view=left|right&index=I        the frame as JPEG
POST /api/curve    {uv_left}                   the epipolar curve in the right image
POST /api/snap     {uv_left, frame_left, frame_right}   ZNCC match along the curve -> {uv_right, score}
POST /api/point    {uv_left, uv_right, frame_left, frame_right[, label]}  a new point (triangulated)
POST /api/point/update {id[, uv_left][, uv_right][, label]}   /api/point/delete {id}
POST /api/length   {a, b[, label][, comment]}  a new length;  /api/length/update {id[, label][, comment]}
POST /api/length/delete {id};  /api/settings {[offset][, frame][, rules][, opcode][, species][, campaign]}
POST /api/undo;  POST /api/export              writes the exports into the export folder

Answers are JSON; a bad request is a 4xx with {"error": message}. Only the page's own requests are served:
the Host header must name 127.0.0.1 or localhost at the server's port (403 otherwise: another site's page
that a DNS name points here), and a POST must say Content-Type: application/json (415 otherwise), which a
page of another origin cannot send without a CORS preflight that this server never grants. Requests are served one at a time (a lock:
the session and JAX are not shared between threads). The server writes nothing but the session file and the
files of /api/export in the export folder, whose names it makes itself.
"""

import http.server
import json
import math
import threading
import time
import urllib.parse
from importlib import resources

import numpy as np

from flatport import opencv_adapter

from . import exports
from .session import NotFound

MAX_BODY = 1 << 20
_STATIC = {"index.html": "text/html; charset=utf-8", "app.js": "text/javascript; charset=utf-8",
           "app.css": "text/css; charset=utf-8"}  # fmt: skip


class BadRequest(ValueError):
    pass


def _field(body, name, kind, required=True):
    if name not in body:
        if required:
            raise BadRequest(f"missing field {name!r}")
        return None
    v = body[name]
    if kind == "uv":
        if not (isinstance(v, list) and len(v) == 2 and all(_is_num(x) for x in v)):
            raise BadRequest(f"{name} must be [u, v] (two finite numbers), got {v!r}")
        return [float(x) for x in v]
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise BadRequest(f"{name} must be an integer, got {v!r}")
        return v
    if kind == "str":
        if not isinstance(v, str):
            raise BadRequest(f"{name} must be a string, got {v!r}")
        return v
    if kind == "dict":
        if not isinstance(v, dict):
            raise BadRequest(f"{name} must be an object, got {v!r}")
        return v
    raise AssertionError(kind)


def _is_num(x):
    return not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)


class App:
    """The request handlers over one session; `export_dir` and `stem` name the export files."""

    def __init__(self, session, export_dir, stem):
        self.s = session
        self.export_dir = export_dir
        self.stem = stem
        self.lock = threading.Lock()

    def info(self):
        src = self.s.sources
        return {
            "state": self.s.state,
            "videos": {
                k: {"name": v.name, "frames": v.frame_count, "size": list(v.size)} for k, v in src.items()
            },
            "image_size": list(self.s.m.image_size),
            "depth_range": list(self.s.m.depth_range),
            "can_undo": self.s.can_undo,
        }

    def frame(self, query):
        view = query.get("view", [""])[0]
        if view not in ("left", "right"):
            raise BadRequest(f"view must be left or right, got {view!r}")
        try:
            index = int(query.get("index", [""])[0])
        except ValueError:
            raise BadRequest("index must be an integer frame number") from None
        src = self.s.sources[view]
        return opencv_adapter.encode_jpeg(src.read(src.check_index(index)))

    def post(self, path, body):
        s = self.s
        if path == "/api/curve":
            t0 = time.perf_counter()
            c, w = s.m.curve(_field(body, "uv_left", "uv"))
            step = max(1, len(c) // 800)  # enough vertices to draw it; the snap uses the full curve
            keep = np.r_[np.arange(0, len(c), step), len(c) - 1] if len(c) else np.arange(0)
            return {"curve": c[keep].tolist(), "depths": (1.0 / w[keep]).tolist(),
                    "ms": 1e3 * (time.perf_counter() - t0)}  # fmt: skip
        if path == "/api/snap":
            t0 = time.perf_counter()
            uv_l = _field(body, "uv_left", "uv")
            fl, fr = s._frames(_field(body, "frame_left", "int"), _field(body, "frame_right", "int"))
            uv_r, score = s.m.snap(uv_l, s.sources["left"].grey(fl), s.sources["right"].grey(fr))
            return {"uv_right": uv_r.tolist(), "score": score, "ms": 1e3 * (time.perf_counter() - t0)}
        if path == "/api/point":
            return s.add_point(
                _field(body, "uv_left", "uv"),
                _field(body, "uv_right", "uv"),
                _field(body, "frame_left", "int"),
                _field(body, "frame_right", "int"),
                _field(body, "label", "str", False) or "",
            )
        if path == "/api/point/update":
            return s.update_point(
                _field(body, "id", "int"),
                _field(body, "uv_left", "uv", False),
                _field(body, "uv_right", "uv", False),
                _field(body, "label", "str", False),
            )
        if path == "/api/point/delete":
            s.delete_point(_field(body, "id", "int"))
            return {"ok": True}
        if path == "/api/length":
            return s.add_length(
                _field(body, "a", "int"),
                _field(body, "b", "int"),
                _field(body, "label", "str", False),
                _field(body, "comment", "str", False) or "",
            )
        if path == "/api/length/update":
            return s.update_length(
                _field(body, "id", "int"),
                _field(body, "label", "str", False),
                _field(body, "comment", "str", False),
            )
        if path == "/api/length/delete":
            s.delete_length(_field(body, "id", "int"))
            return {"ok": True}
        if path == "/api/settings":
            known = {"offset", "frame", "rules", "opcode", "species", "campaign"}
            unknown = set(body) - known
            if unknown:
                raise BadRequest(f"unknown settings {sorted(unknown)}; known: {sorted(known)}")
            s.settings(
                offset=_field(body, "offset", "int", False),
                frame=_field(body, "frame", "int", False),
                rules=_field(body, "rules", "dict", False),
                opcode=_field(body, "opcode", "str", False),
                species=_field(body, "species", "str", False),
                campaign=_field(body, "campaign", "str", False),
            )
            return self.info()
        if path == "/api/undo":
            s.undo()
            return self.info()
        if path == "/api/export":
            return {"files": exports.export_files(s, self.export_dir, self.stem)}
        raise NotFound(f"no endpoint {path}")


def make_handler(app):
    class Handler(http.server.BaseHTTPRequestHandler):
        server_version = "flatport-measure"

        def log_message(self, *args):  # quiet: the terminal shows the URL, not every request
            pass

        def _send(self, code, payload, ctype="application/json"):
            data = payload if isinstance(payload, bytes) else json.dumps(payload, allow_nan=False).encode()
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)

        def _error(self, code, msg):
            self._send(code, {"error": " ".join(str(msg).split())})

        def _run(self, fn):
            try:
                with app.lock:
                    code, payload, ctype = fn()
                self._send(code, payload, ctype)
            except NotFound as err:
                self._error(404, err)
            except (BadRequest, ValueError, TypeError) as err:
                self._error(400, err)
            except OSError as err:
                self._error(500, f"could not write: {err}")

        def _foreign(self):
            """An error answered for a request that is not the page's own (see the module docstring)."""
            port = self.server.server_address[1]
            if self.headers.get("Host", "") not in (f"127.0.0.1:{port}", f"localhost:{port}"):
                self._error(403, f"the Host header must be 127.0.0.1:{port} or localhost:{port}")
                return True
            return False

        def do_GET(self):
            if self._foreign():
                return
            url = urllib.parse.urlsplit(self.path)
            if url.path in ("/", "/index.html"):
                return self._static("index.html")
            if url.path.startswith("/static/"):
                return self._static(url.path[len("/static/") :])
            if url.path == "/api/session":
                return self._run(lambda: (200, app.info(), "application/json"))
            if url.path == "/api/frame":
                q = urllib.parse.parse_qs(url.query)
                return self._run(lambda: (200, app.frame(q), "image/jpeg"))
            self._error(404, f"no page {url.path}")

        def _static(self, name):
            if name not in _STATIC:
                return self._error(404, f"no file {name}")
            data = resources.files("flatport.cli._measure").joinpath("static", name).read_bytes()
            self._send(200, data, _STATIC[name])

        def do_POST(self):
            if self._foreign():
                return
            ctype = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                return self._error(
                    415, f"the body must be sent as application/json, not {ctype or 'untyped'}"
                )
            url = urllib.parse.urlsplit(self.path)
            try:
                n = int(self.headers.get("Content-Length") or 0)
            except ValueError:
                return self._error(400, "bad Content-Length")
            if n > MAX_BODY:
                return self._error(413, f"request body over {MAX_BODY} bytes")
            raw = self.rfile.read(n) if n else b"{}"
            try:
                body = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as err:
                return self._error(400, f"the body must be a JSON object ({err})")
            if not isinstance(body, dict):
                return self._error(400, "the body must be a JSON object")
            self._run(lambda: (200, app.post(url.path, body), "application/json"))

    return Handler


def serve(app, port=0):
    """A ThreadingHTTPServer on 127.0.0.1:port (0: a free one); the caller runs serve_forever()."""
    server = http.server.ThreadingHTTPServer(("127.0.0.1", int(port)), make_handler(app))
    server.daemon_threads = True
    return server
