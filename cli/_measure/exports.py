"""Exports of a session: CSV and JSON, and EventMeasure-style `_Lengths.txt` and `_3DPoints.txt`.

The EventMeasure-style files are tab-separated with EventMeasure's header names (OpCode, ImagePtPair,
FilenameLeft, FrameLeft, FilenameRight, FrameRight, Time, Period, PeriodTime, Length, Precision, RMS, Range,
Direction, HorzDir, VertDir, MidX, MidY, MidZ / X, Y, Z, sX, sY, sZ, Family, Genus, Species, Code, Number,
Stage, Activity, Comment, Attribute9, Attribute10), millimetres and degrees, so that CheckEM's
`read_em_length` (readr::read_tsv by header, then clean_names) reads them unchanged. Coordinates: millimetres
from the rig's centre (the midpoint of the camera centres), axes of the left camera (x right, y down, z
forward). A label "Family Genus species" (three words) fills the three columns; other labels go to Species.
_3DPoints.txt holds the points that are not ends of a length (EventMeasure's single-point measurements).
CheckEM takes its campaignid from the file name (the stem before _Lengths.txt) and its sample from OpCode: the
files are named <OpCode>_..., or <campaign>_... when the session names a campaign, and then each export
merges into the campaign's files, replacing the rows of its own OpCode and keeping the other deployments'.
Time is the left frame over the video's frame rate in minutes, when the rate is known.

Every file goes through cli/_io.Outputs: all written, or none.
"""

import json

from .. import _io

LENGTH_COLUMNS = (
    "OpCode", "ImagePtPair", "FilenameLeft", "FrameLeft", "FilenameRight", "FrameRight", "Time", "Period",
    "PeriodTime", "Length", "Precision", "RMS", "Range", "Direction", "HorzDir", "VertDir", "MidX", "MidY",
    "MidZ", "Family", "Genus", "Species", "Code", "Number", "Stage", "Activity", "Comment", "Attribute9",
    "Attribute10",
)  # fmt: skip
POINT_COLUMNS = (
    "OpCode", "ImagePtPair", "FilenameLeft", "FrameLeft", "FilenameRight", "FrameRight", "Time", "Period",
    "PeriodTime", "X", "Y", "Z", "sX", "sY", "sZ", "RMS", "Range", "Direction", "Family", "Genus", "Species",
    "Code", "Number", "Stage", "Activity", "Comment", "Attribute9", "Attribute10",
)  # fmt: skip
CSV_COLUMNS = (
    "id", "label", "comment", "frame_left", "frame_right", "point_a", "point_b", "length_m", "sigma_m", "rms_m",
    "range_m", "direction_deg", "horz_dir_deg", "vert_dir_deg", "passes", "rule_range", "rule_rms",
    "rule_precision_ratio", "rule_direction", "rule_precision",
)  # fmt: skip
POINT_CSV_COLUMNS = (
    "id", "label", "frame_left", "frame_right", "u_left", "v_left", "u_right", "v_right", "x", "y", "z",
    "sigma_x", "sigma_y", "sigma_z", "sigma_major", "err_left_px", "err_right_px", "rms_m", "range_m",
    "direction_deg",
)  # fmt: skip


def _num(x, scale=1.0, digits=5):
    return "" if x is None else f"{x * scale:.{digits}f}"


def _taxon(label):
    words = label.split()
    if len(words) == 3:
        return words
    return ["", "", label]


def _csv_field(v):
    s = "" if v is None else str(v)
    return '"' + s.replace('"', '""') + '"' if any(c in s for c in ',"\n') else s


def _time_min(frame, fps):
    return f"{frame / fps / 60.0:.5f}" if fps else ""


def export_files(session, folder, stem):
    """Paths written: {stem}_lengths.csv, {stem}_points.csv, {stem}_export.json, {name}_Lengths.txt,
    {name}_3DPoints.txt in `folder` (name: the campaign, else the OpCode)."""
    st = session.state
    pts = {p["id"]: p for p in st["points"]}
    centre = session.m.centre
    names = session.sources["left"].name, session.sources["right"].name
    fps = getattr(session.sources["left"]._src, "fps", 0.0)
    op = st["opcode"]

    def rel_mm(xyz):
        return [(xyz[k] - centre[k]) * 1000.0 for k in range(3)]

    em_len = ["\t".join(LENGTH_COLUMNS)]
    csv_len = [",".join(CSV_COLUMNS)]
    for ln in st["lengths"]:
        a = pts[ln["a"]]
        r, v = ln["result"], ln["rules"]
        mid = rel_mm(r["mid"]) if r.get("valid") else [None] * 3
        fam, gen, sp = _taxon(ln["label"])
        row = [op, ln["id"], names[0], a["frame_left"], names[1], a["frame_right"],
               _time_min(a["frame_left"], fps), "", "",
               _num(r.get("length"), 1000), _num(r.get("sigma"), 1000), _num(r.get("rms"), 1000),
               _num(r.get("range"), 1000), _num(r.get("direction_deg")), _num(r.get("horz_dir_deg")),
               _num(r.get("vert_dir_deg")), *(_num(m) if m is not None else "" for m in mid),
               fam, gen, sp, "", 1, "", "", ln["comment"], "", ""]  # fmt: skip
        em_len.append("\t".join(str(x) for x in row))
        row = [ln["id"], ln["label"], ln["comment"], a["frame_left"], a["frame_right"], ln["a"], ln["b"],
               *(r.get(k) for k in ("length", "sigma", "rms", "range", "direction_deg", "horz_dir_deg",
                                    "vert_dir_deg")),
               int(v["passes"]), *(_flag(v[k]) for k in ("range", "rms", "precision_ratio", "direction",
                                                          "precision"))]  # fmt: skip
        csv_len.append(",".join(_csv_field(x) for x in row))

    in_length = {ln["a"] for ln in st["lengths"]} | {ln["b"] for ln in st["lengths"]}
    em_pts = ["\t".join(POINT_COLUMNS)]
    csv_pts = [",".join(POINT_CSV_COLUMNS)]
    for p in st["points"]:
        r = p["result"]
        ok = r.get("valid")
        if p["id"] not in in_length:
            xyz = rel_mm(r["xyz"]) if ok else [None] * 3
            sxyz = r["sigma_xyz"] if ok else [None] * 3
            fam, gen, sp = _taxon(p["label"])
            row = [op, p["id"], names[0], p["frame_left"], names[1], p["frame_right"],
                   _time_min(p["frame_left"], fps), "", "",
                   *(_num(x) if x is not None else "" for x in xyz), *(_num(s, 1000) for s in sxyz),
                   _num(r.get("rms"), 1000), _num(r.get("range"), 1000), _num(r.get("direction_deg")),
                   fam, gen, sp, "", 1, "", "", "", "", ""]  # fmt: skip
            em_pts.append("\t".join(str(x) for x in row))
        xyz = r["xyz"] if ok else [None] * 3
        sxyz = r["sigma_xyz"] if ok else [None] * 3
        row = [p["id"], p["label"], p["frame_left"], p["frame_right"], *p["uv_left"], *p["uv_right"], *xyz,
               *sxyz, r["sigma_axes"][0] if ok else None, r.get("err_left_px"), r.get("err_right_px"),
               r.get("rms"), r.get("range"), r.get("direction_deg")]  # fmt: skip
        csv_pts.append(",".join(_csv_field(x) for x in row))

    doc = {
        "schema": "flatport.measure_export/1",
        "units": "metres, degrees, pixels; points in the left camera frame",
        "opcode": op,
        "campaign": st.get("campaign"),
        "left": names[0],
        "right": names[1],
        "offset": st["offset"],
        "rules": st["rules"],
        "points": st["points"],
        "lengths": st["lengths"],
    }
    files = {
        folder / f"{stem}_lengths.csv": "\n".join(csv_len) + "\n",
        folder / f"{stem}_points.csv": "\n".join(csv_pts) + "\n",
        folder / f"{stem}_export.json": json.dumps(doc, indent=1, allow_nan=False) + "\n",
    }
    name = st.get("campaign") or op
    for suffix, rows in (("_Lengths.txt", em_len), ("_3DPoints.txt", em_pts)):
        path = folder / f"{name}{suffix}"
        files[path] = "\n".join([rows[0], *_others(path, rows[0], op), *rows[1:]]) + "\n"
    out = _io.Outputs()
    for path, text in files.items():
        out.add_text(path, text)
    out.commit()
    return [str(p) for p in files]


def _others(path, header, opcode):
    """The rows of other OpCodes already in the EventMeasure-style file at `path` (none if it does not exist);
    ValueError if it is not one of these files (another header: nothing is overwritten)."""
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or lines[0] != header:
        raise ValueError(
            f"{path} exists and is not a flatport EventMeasure-style file of these columns; move it or export "
            "elsewhere"
        )
    return [ln for ln in lines[1:] if ln and ln.split("\t", 1)[0] != opcode]


def _flag(v):
    return "" if v is None else int(bool(v))
