"""`flatport triangulate`: CSV/PLY output, lengths with ±, malformed input, no partial files.

Tolerances: CLI_POINT_M = 1e-9 (noise-free points through the CSV round trip, repr() keeps all digits).
"""

import numpy as np
import pytest

from flatport.cli.main import main
from flatport.data_synth.rig import stereo_rig, stereo_scene_points
from tests.helpers import calibrated_rig
from tests.tolerances import CLI_POINT_M


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tri")
    syn = stereo_rig(baseline=0.3)
    rig = calibrated_rig(syn)
    rig.save(d / "rig.json")
    sp = stereo_scene_points(syn, 40, depth=(1.0, 4.0), seed=1, noise_px=0.0)
    ids = [f"p{i}" for i in range(40)]
    with open(d / "L.csv", "w") as f:
        f.write(
            "id,u,v\n"
            + "".join(
                f"{i},{float(u)!r},{float(v)!r}\n" for i, (u, v) in zip(ids, sp.true_pixels_left, strict=True)
            )
        )
    # Right file: other order, one id missing, one unseen point.
    rows = [f"{i},{float(u)!r},{float(v)!r}\n" for i, (u, v) in zip(ids, sp.true_pixels_right, strict=True)]
    rows[5] = "p5,nan,\n"
    with open(d / "R.csv", "w") as f:
        f.write("# right camera\n" + "".join(reversed(rows[:-1])))
    with open(d / "pairs.csv", "w") as f:
        f.write("id_a,id_b\np0,p1\np2,p5\n")
    return d, sp.points_left, ids


def _read(path):
    return np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")


def test_points_and_lengths(files, capsys):
    d, X, ids = files
    args = [
        "triangulate",
        "--rig",
        str(d / "rig.json"),
        "--left",
        str(d / "L.csv"),
        "--right",
        str(d / "R.csv"),
    ]
    rc = main(args + ["--pairs", str(d / "pairs.csv"), "--out", str(d / "pts.csv"), "--chunk-rows", "16"])
    assert rc == 0
    assert "38/39 valid" in capsys.readouterr().out
    t = _read(d / "pts.csv")
    assert list(t["id"]) == ids[:-1]
    P = np.stack([t["x"], t["y"], t["z"]], axis=1)
    ok = t["valid"] == 1
    assert not ok[5] and ok.sum() == 38
    assert np.max(np.abs(P[ok] - X[:-1][ok])) < CLI_POINT_M
    lengths = _read(d / "pts_lengths.csv")
    assert lengths["valid"].tolist() == [1, 0]
    assert lengths["length"][0] == pytest.approx(np.linalg.norm(X[0] - X[1]), abs=CLI_POINT_M)
    assert 0 < lengths["sigma"][0] < 0.01  # sigma 0.2 px at 1-4 m with a 0.3 m baseline: millimetres
    assert main(args + ["--out", str(d / "pts.ply"), "--quiet"]) == 0
    text = (d / "pts.ply").read_text().splitlines()
    assert "element vertex 38" in text
    body = np.array([list(map(float, x.split())) for x in text[text.index("end_header") + 1 :]])
    assert body.shape == (38, 6)


@pytest.mark.parametrize(
    "content, message",
    [
        ("id,u,v\na,1,2\nb,3\n", "line 3: expected 3"),
        ("a,1,2\nb,x,2\n", "line 2: u = 'x' is not a number"),
        ("a,1,2\na,1,2\n", "line 2: id 'a' already given on line 1"),
    ],
)
def test_malformed_csv_names_the_line_and_writes_nothing(files, capsys, content, message):
    d, _, _ = files
    bad = d / "bad.csv"
    bad.write_text(content)
    out = d / "never.csv"
    args = ["triangulate", "--rig", str(d / "rig.json"), "--left", str(bad), "--right", str(d / "R.csv")]
    assert main(args + ["--out", str(out)]) == 1
    assert message in capsys.readouterr().err
    assert not out.exists()
    assert not list(d.glob("never.csv*"))


def test_bad_pairs_and_out_suffix(files, capsys):
    d, _, _ = files
    (d / "bp.csv").write_text("p0,nope\n")
    base = [
        "triangulate",
        "--rig",
        str(d / "rig.json"),
        "--left",
        str(d / "L.csv"),
        "--right",
        str(d / "R.csv"),
    ]
    assert main(base + ["--pairs", str(d / "bp.csv"), "--out", str(d / "x.csv")]) == 1
    assert "bp.csv line 1: id 'nope'" in capsys.readouterr().err
    assert main(base + ["--out", str(d / "x.txt")]) == 1
    assert ".csv or .ply" in capsys.readouterr().err
    assert not (d / "x.csv").exists()
