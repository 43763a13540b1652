"""`flatport triangulate` on globs of CSV and Parquet files (the Dask path): the same rows as one file pair,
pairs matched by sorted name, ids within a pair; bad input fails in one line and writes nothing."""

import numpy as np
import pytest

from flatport.calib import StereoRig
from flatport.cli.main import main
from flatport.data_synth.rig import stereo_rig, stereo_scene_points

pd = pytest.importorskip("pandas")
pytest.importorskip("dask.dataframe")
pytest.importorskip("pyarrow")


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    d = tmp_path_factory.mktemp("many")
    syn = stereo_rig(baseline=0.3)
    StereoRig(syn.left, syn.right, syn.R, syn.t).save(d / "rig.json")
    sp = stereo_scene_points(syn, 60, depth=(1.0, 4.0), seed=1, noise_px=0.0)
    ids = np.array([f"p{i}" for i in range(60)])
    uv_r = sp.true_pixels_right.copy()
    uv_r[5] = np.nan  # unseen in the right image
    (d / "L").mkdir()
    (d / "R").mkdir()
    # pair 0: CSV, pair 1: Parquet; the right files in another order and pair 1 missing one id on the right
    for k, sl in enumerate((slice(0, 30), slice(30, 60))):
        left = pd.DataFrame(dict(id=ids[sl], u=sp.true_pixels_left[sl, 0], v=sp.true_pixels_left[sl, 1]))
        right = pd.DataFrame(dict(id=ids[sl], u=uv_r[sl, 0], v=uv_r[sl, 1])).iloc[::-1]
        if k == 1:
            right = right.iloc[1:]
            left.to_parquet(d / "L" / f"seg{k}.parquet")
            right.to_parquet(d / "R" / f"seg{k}.parquet")
        else:
            left.to_csv(d / "L" / f"seg{k}.csv", index=False, float_format="%.17g")
            right.to_csv(d / "R" / f"seg{k}.csv", index=False, float_format="%.17g", na_rep="nan")
    return d, sp.points_left


def _run(d, out, left="L/seg*", right="R/seg*", extra=()):
    return main(
        ["triangulate", "--rig", str(d / "rig.json"), "--left", str(d / left), "--right", str(d / right)]
        + ["--method", "midpoint", "--out", str(out), "--quiet", *extra]
    )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_globs_give_every_pair_in_order(archive, tmp_path, suffix):
    d, X = archive
    out = tmp_path / f"points{suffix}"
    assert _run(d, out) == 0
    table = pd.read_parquet(out) if suffix == ".parquet" else pd.read_csv(out, dtype={"id": str})
    assert list(table.columns) == ["id", "x", "y", "z", "gap", "err_left", "err_right", "valid"]
    # 59 ids are in both files of their pair (p59's right row is dropped), in the left files' order
    expected = [f"p{i}" for i in range(59)]
    assert table["id"].tolist() == expected
    valid = table["valid"].astype(bool).to_numpy()
    assert not valid[5] and valid.sum() == 58
    rows = [int(i[1:]) for i in expected]
    err = np.abs(table[["x", "y", "z"]].to_numpy()[valid] - X[rows][valid])
    assert err.max() < 1e-9


def test_bad_many_inputs_fail_in_one_line_and_write_nothing(archive, tmp_path, capsys):
    d, _ = archive
    out = tmp_path / "points.csv"
    assert _run(d, out, right="R/seg0.csv") == 1  # two left files, one right file
    assert "pair by sorted name" in capsys.readouterr().err and not out.exists()
    assert _run(d, out, left="L/none*") == 1
    assert "no file matches" in capsys.readouterr().err
    assert _run(d, tmp_path / "points.ply") == 1
    assert ".csv or .parquet" in capsys.readouterr().err
    seg0 = d / "L" / "seg0.csv"
    original = seg0.read_text()  # the archive is the module's: restored for the tests after this one
    seg0.write_text("id,u,v\np0,1.0,oops\n")
    try:
        assert _run(d, out) == 1
        err = capsys.readouterr().err
        assert "seg0.csv" in err and len(err.strip().splitlines()) == 1 and not out.exists()
        assert not list(tmp_path.glob("*.tmp"))
    finally:
        seg0.write_text(original)


def test_scheduler_runs_the_pairs_on_that_cluster(archive, tmp_path):
    """--scheduler ADDRESS: the file pairs run on the dask.distributed cluster at ADDRESS (its scheduler
    records their tasks) and give the points of the truth, as the local run does."""
    distributed = pytest.importorskip("distributed")
    d, X = archive
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None, silence_logs=40
    )
    try:
        before = cluster.scheduler.transition_counter
        out = tmp_path / "points.csv"
        assert _run(d, out, extra=["--scheduler", cluster.scheduler_address]) == 0
        assert cluster.scheduler.transition_counter > before  # the pairs' tasks went through this scheduler
    finally:
        cluster.close()
    table = pd.read_csv(out, dtype={"id": str})
    assert table["id"].tolist() == [f"p{i}" for i in range(59)]
    valid = table["valid"].astype(bool).to_numpy()
    assert valid.sum() == 58
    err = np.abs(table[["x", "y", "z"]].to_numpy()[valid] - X[:59][valid])
    assert err.max() < 1e-9
