"""Triangulation and projection on Dask, on a dask.distributed LocalCluster of 2 worker processes: lazy results
that equal the in-memory call bit for bit (every chunk runs the in-memory kernels on its rows)."""

import numpy as np
import pytest

import flatport
from flatport import reconstruct
from flatport.data_synth.rig import stereo_rig, stereo_scene_points

da = pytest.importorskip("dask.array")
dd = pytest.importorskip("dask.dataframe")
distributed = pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture(scope="module")
def scene():
    rig = stereo_rig(baseline=0.2)
    sp = stereo_scene_points(rig, 1500, seed=5, noise_px=0.2)
    uv_l, uv_r = sp.pixels_left.copy(), sp.pixels_right.copy()
    uv_l[7] = np.nan  # an unseen point stays an invalid row
    return rig, uv_l, uv_r


def _same(a, b):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _check_lazy_triangulation(compute, scene, method, kw):
    rig, uv_l, uv_r = scene
    chunks = (1500, 2) if method == "refined" else (400, 2)  # refined: the in-memory call's block shape
    lazy = reconstruct.triangulate(
        rig, da.from_array(uv_l, chunks=chunks), da.from_array(uv_r, chunks=(600, 2)), method=method, **kw
    )
    assert isinstance(lazy.points, da.Array) and lazy.points.shape == (1500, 3)
    got = compute([a for a in lazy if a is not None])
    ref = reconstruct.triangulate(rig, uv_l, uv_r, method=method, **kw)
    assert (lazy.covariance is None) == (ref.covariance is None)
    for g, r in zip(got, [a for a in ref if a is not None], strict=True):
        _same(g, r)
    assert not got[4][7] and got[4].sum() >= 1450


def test_triangulate_dask_arrays_on_two_workers(client, scene):
    assert len(client.scheduler_info()["workers"]) == 2
    _check_lazy_triangulation(lambda xs: client.compute(xs, sync=True), scene, "midpoint", {})


@pytest.mark.parametrize(
    "method, kw", [("refined", dict(sigma_px=0.2)), ("midpoint", dict(reprojection=False))]
)
def test_triangulate_dask_arrays_threaded_scheduler(scene, method, kw):
    import dask

    _check_lazy_triangulation(lambda xs: dask.compute(*xs, scheduler="threads"), scene, method, kw)


def test_project_dask_array_on_two_workers(client, scene):
    rig, _, _ = scene
    rng = np.random.default_rng(1)
    z = rng.uniform(0.5, 4.0, 1200)
    pts = np.c_[rng.uniform(-0.5, 0.5, (1200, 2)) * z[:, None], z]
    lazy_uv, lazy_ok = rig.left.project_with_mask(da.from_array(pts, chunks=(500, 3)))
    uv, ok = client.compute([lazy_uv, lazy_ok], sync=True)
    ref_uv, ref_ok = rig.left.project_with_mask(pts)
    _same(uv, ref_uv)
    _same(ok, ref_ok)


def test_dataframe_of_observations(client, scene):
    rig, uv_l, uv_r = scene
    table = pd.DataFrame(
        dict(
            frame=np.arange(1500) // 100,
            u_left=uv_l[:, 0],
            v_left=uv_l[:, 1],
            u_right=uv_r[:, 0],
            v_right=uv_r[:, 1],
        )
    )
    lazy = reconstruct.triangulate_frame(rig, dd.from_pandas(table, npartitions=3))
    got = client.compute(lazy, sync=True)
    ref = reconstruct.triangulate(rig, uv_l, uv_r)
    _same(got[["x", "y", "z"]].to_numpy(), ref.points)
    _same(got["valid"].to_numpy(), ref.valid)
    _same(got["frame"].to_numpy(), table["frame"].to_numpy())  # other columns ride along
    # the same table in memory gives the same rows
    _same(reconstruct.triangulate_frame(rig, table)[["x", "y", "z"]].to_numpy(), ref.points)


def test_dask_inputs_are_checked():
    rig = stereo_rig(baseline=0.2)
    with pytest.raises(ValueError, match="uv_left"):
        reconstruct.triangulate(rig, da.zeros((10, 3), chunks=5), da.zeros((10, 3), chunks=5))
    with pytest.raises(ValueError, match="column"):
        reconstruct.triangulate_frame(rig, pd.DataFrame(dict(u=[1.0])))
    assert flatport.is_dask_collection(da.zeros(3)) and not flatport.is_dask_collection(np.zeros(3))
