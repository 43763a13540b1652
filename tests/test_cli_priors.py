"""`flatport calibrate` and `calibrate-stereo` take measured values as priors (issue 25, point 2), with the
parser `calibrate-rig` uses (`--prior PORT.GROUP=MEAN:SD`, repeatable, or a JSON file). The scene: a newcomer's
two photos of a chessboard through a tank wall (`data_synth.lab_rig.two_positions_scene`), one view per camera,
so the views leave the wall's distance open (mono: d = 280 +- 130 mm without a prior, measured); a prior of
5 mm pins it and the verdict says the value is the prior's. Mono names its one port "camera"; calibrate-stereo
--shared-port names the wall "shared". A malformed --prior is one stderr line naming the form, exit 1, nothing
written. The stereo fit is marked slow (.ci/run runs it); the mono fit (10 s of CPU, measured) and the
failures (< 0.1 s each) run in make test.
"""

import json

import numpy as np
import pytest

from flatport.cli import main as cli
from flatport.data_synth.lab_rig import two_positions_scene

EXIT_FAILURE = 1
PRIOR_SD = 0.005  # [m]: a tape measure's 5 mm


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Corner files of the two photos (mono: the far camera; stereo: both, row-matched) and the true d."""
    d = tmp_path_factory.mktemp("cli_priors")
    in_air, frames, truth, *_ = two_positions_scene(0)
    (o_far, uv_far), (o_near, uv_near) = frames[0]["far"], frames[0]["near"]
    assert np.array_equal(o_far, o_near)  # every corner in both images: the rows match
    (K1, d1), (K2, d2) = in_air["far"], in_air["near"]
    mono = dict(K=K1.tolist(), dist=d1.tolist(), views=[dict(name="v0", object_points=o_far.tolist(),
                                                             image_points=uv_far.tolist())])  # fmt: skip
    stereo = dict(K1=K1.tolist(), dist1=d1.tolist(), K2=K2.tolist(), dist2=d2.tolist(),
                  views=[dict(name="v0", object_points=o_far.tolist(), image_points_left=uv_far.tolist(),
                              image_points_right=uv_near.tolist())])  # fmt: skip
    (d / "mono.json").write_text(json.dumps(mono))
    (d / "stereo.json").write_text(json.dumps(stereo))
    return d, float(truth["far"].port.distance)


def _run(capsys, *argv):
    rc = cli.main(["--no-compile-cache", *argv, "--quiet"])
    return rc, capsys.readouterr().err.strip().splitlines()


def _pinned(verdict, distance):
    """The prior pins d: the verdict says it comes from its prior, its sigma is the prior's (within the 10 % of
    the rule), and the value lies within 2 prior sigmas of the mean (the truth)."""
    assert verdict["verdict"] == "determined" and verdict["source"] == "prior"
    assert "from its prior" in verdict["text"]
    assert 0.9 * PRIOR_SD <= verdict["std"] <= PRIOR_SD
    assert abs(verdict["value"] - distance) < 2 * PRIOR_SD


def test_mono_prior_pins_the_distance(scene, tmp_path, capsys):
    d, distance = scene
    out = tmp_path / "mono.json"
    prior = tmp_path / "prior.json"  # the JSON form
    prior.write_text(json.dumps({"camera": {"distance": [distance, PRIOR_SD]}}))
    rc, err = _run(capsys, "calibrate", "--corners", str(d / "mono.json"), "--ratio", "1.333", "--prior",
                   str(prior), "--out", str(out))  # fmt: skip
    assert rc == 0, err
    doc = json.loads(out.read_text())
    _pinned(doc["verdicts"]["camera"]["distance"], distance)
    assert doc["port"]["distance"] == doc["verdicts"]["camera"]["distance"]["value"]
    assert doc["priors"] == {"camera": {"distance": [distance, PRIOR_SD]}} and doc["views"] == ["v0"]


@pytest.mark.slow  # 15 s of compiling on an idle core (measured): run by .ci/run (pytest -m slow), not make test
def test_stereo_shared_port_prior_pins_the_wall(scene, tmp_path, capsys):
    d, distance = scene
    out = tmp_path / "stereo.json"
    rc, err = _run(capsys, "calibrate-stereo", "--corners", str(d / "stereo.json"), "--shared-port", "--ratio",
                   "1.333", "--layer", "0.006:1.49", "--prior", f"shared.distance={distance}:{PRIOR_SD}",
                   "--out", str(out))  # fmt: skip
    assert rc == 0, err
    doc = json.loads(out.read_text())
    assert set(doc["verdicts"]) == {"shared"}  # one wall for both cameras
    _pinned(doc["verdicts"]["shared"]["distance"], distance)


@pytest.mark.parametrize(
    "command, corners, prior, match",
    [
        ("calibrate", "mono.json", "camera.distance=0.25", "give port.group=mean:sd"),
        ("calibrate", "mono.json", "distance=0.25:0.01", "give port.group=mean:sd"),
        ("calibrate", "mono.json", "camera.distance=a:0.01", "mean and sd must be numbers"),
        ("calibrate", "mono.json", "wall_a.distance=0.25:0.01", "the ports are camera"),
        ("calibrate", "mono.json", "camera.distance=0.25:0", "sd finite and > 0"),
        ("calibrate-stereo", "stereo.json", "left.distance:0.25", "give port.group=mean:sd"),
    ],
)
def test_a_malformed_prior_is_one_line(scene, tmp_path, capsys, command, corners, prior, match):
    d, _ = scene
    out = tmp_path / "out.json"
    rc, err = _run(capsys, command, "--corners", str(d / corners), "--prior", prior, "--out", str(out))
    assert rc == EXIT_FAILURE and len(err) == 1 and err[0].startswith(f"flatport {command}: error:")
    assert match in err[0] and not out.exists()
