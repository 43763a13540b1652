"""The measuring session: rig, videos, sync offset, points and lengths, saved as one JSON file.

Every change goes through `Session.apply(change)`, which validates it, keeps the previous state for undo, and
saves the whole file atomically (written to a temporary file in the same folder, then renamed: cli/_io's
writer), so a crash or a full disk never leaves half a session. Running the command again with the same
--session resumes it. Schema "flatport.measure_session/1":

  rig, left, right       the inputs as given (paths)
  offset                 right frame = left frame + offset (the videos' sync, set by hand)
  frame                  the left frame last shown
  depth_range, sigma_px  the epipolar curve's depth range [m] and the click noise of the sigmas [px]
  rules                  the measurement rules (geometry.DEFAULT_RULES)
  opcode                 the OpCode the EventMeasure-style exports carry (CheckEM's `sample`)
  campaign               the campaign the EventMeasure-style files are named by (CheckEM's `campaignid`), or
                         null: the files are then named by the OpCode
  species                the label given to new lengths
  points   [{id, label, frame_left, frame_right, uv_left, uv_right, result}]   (result: geometry.point)
  lengths  [{id, a, b, label, comment, result, rules}]                        (a, b: point ids)
"""

import json
import re
import zlib
from pathlib import Path

from .. import _io
from . import geometry

SCHEMA = "flatport.measure_session/1"
UNDO_DEPTH = 200
_OPCODE = re.compile(r"^[A-Za-z0-9_.\- ]{1,64}$")


class NotFound(ValueError):
    """An id that is not in the session (the server's 404)."""


def _text(v, name, limit=500):
    if not isinstance(v, str):
        raise ValueError(f"{name} must be a string, got {type(v).__name__}")
    if len(v) > limit or any(c in v for c in "\t\r\n"):
        raise ValueError(f"{name} must be one line of at most {limit} characters, without tabs")
    return v


class Session:
    def __init__(self, path, state, measurer, sources):
        self.path = Path(path)
        self.state = state
        self.m = measurer
        self.sources = sources  # {"left": FrameSource, "right": FrameSource}
        self._undo = []  # zlib-compressed texts of the session file before each change
        self._saved = None  # the session file's text as last saved (or read)

    @classmethod
    def open(cls, path, measurer, sources, rig_path, left_spec, right_spec, opcode):
        """Resume the session at `path` if it exists, else start one. A session belongs to its videos: resuming
        it with a left or right input of another file name is a ValueError (the folder may have moved)."""
        path = Path(path)
        if path.exists():
            try:
                text = path.read_text(encoding="utf-8")
                state = json.loads(text)
            except (UnicodeDecodeError, json.JSONDecodeError) as err:
                raise ValueError(f"--session {path}: not a session JSON file ({err})") from None
            if not isinstance(state, dict) or state.get("schema") != SCHEMA:
                raise ValueError(f"--session {path}: not a flatport measure session (schema {SCHEMA})")
            state["rules"] = geometry.check_rules(state.get("rules"))
            state["depth_range"] = list(measurer.depth_range)  # the curve's range may change between runs
            for key, spec in (("left", left_spec), ("right", right_spec)):
                made_for = Path(str(state.get(key, ""))).name
                if made_for != Path(str(spec)).name:
                    raise ValueError(
                        f"--session {path} holds the measurements of --{key} {made_for!r}, not of "
                        f"{Path(str(spec)).name!r}; give those videos, or another --session"
                    )
        else:
            state = {
                "schema": SCHEMA,
                "rig": str(rig_path),
                "left": str(left_spec),
                "right": str(right_spec),
                "offset": 0,
                "frame": 0,
                "depth_range": list(measurer.depth_range),
                "sigma_px": measurer.sigma_px,
                "rules": dict(geometry.DEFAULT_RULES),
                "opcode": opcode,
                "campaign": None,
                "species": "",
                "points": [],
                "lengths": [],
                "next_id": 1,
            }
        s = cls(path, state, measurer, sources)
        if path.exists():
            s._saved = text
        else:
            s.save()
        return s

    # ------------------------------------------------------------------ persistence

    def save(self):
        text = _dumps(self.state)
        out = _io.Outputs()
        out.add_text(self.path, text)
        out.commit()
        self._saved = text

    def _commit(self):
        """Save the changed state; the text saved before it goes onto the undo stack, compressed (a session of
        a thousand fish is megabytes of JSON, and 200 undo steps of it as Python objects would be gigabytes)."""
        if self._saved is not None:
            self._undo.append(zlib.compress(self._saved.encode("utf-8"), 1))
            del self._undo[:-UNDO_DEPTH]
        self.save()

    def undo(self):
        if not self._undo:
            raise ValueError("nothing to undo")
        self.state = json.loads(zlib.decompress(self._undo.pop()).decode("utf-8"))
        self.save()

    @property
    def can_undo(self):
        return bool(self._undo)

    # ------------------------------------------------------------------ look-ups

    def _find(self, kind, pid):
        for item in self.state[kind]:
            if item["id"] == pid:
                return item
        raise NotFound(f"no {kind[:-1]} with id {pid!r}")

    def _frames(self, frame_left, frame_right):
        fl = self.sources["left"].check_index(frame_left)
        fr = self.sources["right"].check_index(frame_right)
        return fl, fr

    def _new_id(self):
        i = self.state["next_id"]
        self.state["next_id"] = i + 1
        return i

    # ------------------------------------------------------------------ changes

    def _recompute_lengths(self, point_ids=None):
        rules = self.state["rules"]
        pts = {p["id"]: p for p in self.state["points"]}
        for ln in self.state["lengths"]:
            if point_ids is None or ln["a"] in point_ids or ln["b"] in point_ids:
                ln["result"] = _clean(self.m.length(pts[ln["a"]]["result"], pts[ln["b"]]["result"]))
            ln["rules"] = geometry.apply_rules(ln["result"], rules)

    def add_point(self, uv_left, uv_right, frame_left, frame_right, label=""):
        fl, fr = self._frames(frame_left, frame_right)
        label = _text(label, "label", 100)
        result = _clean(self.m.point(uv_left, uv_right))  # validates the pixels before any change
        p = {
            "id": self._new_id(),
            "label": label,
            "frame_left": fl,
            "frame_right": fr,
            "uv_left": [float(x) for x in uv_left],
            "uv_right": [float(x) for x in uv_right],
            "result": result,
        }
        self.state["points"].append(p)
        self._commit()
        return p

    def update_point(self, pid, uv_left=None, uv_right=None, label=None):
        p = self._find("points", pid)
        new_l = p["uv_left"] if uv_left is None else [float(x) for x in uv_left]
        new_r = p["uv_right"] if uv_right is None else [float(x) for x in uv_right]
        result = _clean(self.m.point(new_l, new_r))
        label = p["label"] if label is None else _text(label, "label", 100)
        p = self._find("points", pid)
        p.update(uv_left=new_l, uv_right=new_r, label=label, result=result)
        self._recompute_lengths({pid})
        self._commit()
        return p

    def delete_point(self, pid):
        self._find("points", pid)
        self.state["points"] = [p for p in self.state["points"] if p["id"] != pid]
        self.state["lengths"] = [ln for ln in self.state["lengths"] if pid not in (ln["a"], ln["b"])]
        self._commit()

    def add_length(self, a, b, label=None, comment=""):
        if a == b:
            raise ValueError("a length needs two different points")
        pa, pb = self._find("points", a), self._find("points", b)
        label = self.state["species"] if label is None else _text(label, "label", 100)
        comment = _text(comment, "comment")
        result = _clean(self.m.length(pa["result"], pb["result"]))
        ln = {"id": self._new_id(), "a": a, "b": b, "label": label, "comment": comment, "result": result,
              "rules": geometry.apply_rules(result, self.state["rules"])}  # fmt: skip
        self.state["lengths"].append(ln)
        self._commit()
        return ln

    def update_length(self, lid, label=None, comment=None):
        self._find("lengths", lid)
        label = None if label is None else _text(label, "label", 100)
        comment = None if comment is None else _text(comment, "comment")
        ln = self._find("lengths", lid)
        if label is not None:
            ln["label"] = label
        if comment is not None:
            ln["comment"] = comment
        self._commit()
        return ln

    def delete_length(self, lid):
        self._find("lengths", lid)
        self.state["lengths"] = [ln for ln in self.state["lengths"] if ln["id"] != lid]
        self._commit()

    def settings(self, offset=None, frame=None, rules=None, opcode=None, species=None, campaign=None):
        if offset is not None:
            if isinstance(offset, bool) or not isinstance(offset, int):
                raise ValueError(f"offset must be an integer number of frames, got {offset!r}")
            n = max(self.sources["left"].frame_count, self.sources["right"].frame_count)
            if abs(offset) >= n:
                raise ValueError(f"offset {offset} is larger than the videos ({n} frames)")
        if frame is not None:
            frame = self.sources["left"].check_index(frame)
        new_rules = None if rules is None else geometry.check_rules({**self.state["rules"], **rules})
        if opcode is not None and not _OPCODE.match(str(opcode)):
            raise ValueError(f"opcode {opcode!r}: use 1-64 letters, digits, space, '_', '-' or '.'")
        if campaign is not None and not _OPCODE.match(str(campaign)):
            raise ValueError(f"campaign {campaign!r}: use 1-64 letters, digits, space, '_', '-' or '.'")
        species = None if species is None else _text(species, "species", 100)
        changes = (("offset", offset), ("frame", frame), ("opcode", opcode), ("species", species),
                   ("campaign", campaign))  # fmt: skip
        for key, v in changes:
            if v is not None:
                self.state[key] = v
        if new_rules is not None:
            self.state["rules"] = new_rules
            self._recompute_lengths(set())
        if frame is not None and rules is None and all(v is None for k, v in changes if k != "frame"):
            self.save()  # the frame shown is remembered, but stepping is not an undoable action
        else:
            self._commit()


def _dumps(state):
    """The session file's text: one key per line, and each point and length on a line of its own (readable and
    diffable, and written by json's C encoder: json.dumps(indent=...) runs the pure-Python one, about 3x slower,
    which a session of a thousand fish, megabytes of JSON, would pay on every click)."""
    lines = []
    for k, v in state.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            items = ",\n  ".join(json.dumps(x, allow_nan=False) for x in v)
            lines.append(f"{json.dumps(k)}: [\n  {items}\n ]")
        else:
            lines.append(f"{json.dumps(k)}: {json.dumps(v, allow_nan=False)}")
    return "{\n " + ",\n ".join(lines) + "\n}\n"


def _clean(d):
    """NaN and inf -> None, recursively (the session is strict JSON)."""
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if isinstance(d, float) and not (d == d and abs(d) != float("inf")):
        return None
    return d
