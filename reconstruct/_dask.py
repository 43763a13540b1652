"""Triangulation on dask arrays: lazy results, one task per row chunk (tables of observations: `_frame`).

dask is optional (`pip install 'flatport[dask]'`); nothing here imports it until a dask input comes in.
Every row chunk is one task that calls the in-memory `triangulate` (passed in, so this module imports nothing
of the triangulation) on numpy blocks, so results are the in-memory ones, bit for bit, and a task holds one
chunk at a time: memory stays bounded by the chunk size times the tasks in flight. The scheduler is whatever
dask uses (threads by default, or a dask.distributed Client: a LocalCluster or a cluster's address).
"""

import contextlib

import numpy as np

import flatport


def _dask_array(a, name):
    """A dask array of rows from a dask array or a dask DataFrame/Series of pixel columns."""
    if hasattr(a, "to_dask_array"):
        return a.to_dask_array(lengths=True)
    if not hasattr(a, "chunks"):
        raise TypeError(f"{name} must be a dask array or DataFrame here, got {type(a).__name__}")
    return a


def triangulate_dask(triangulate, left, right, R, t, uv_l, uv_r, method, **kw):
    """`triangulate` over row chunks of dask inputs: the fields of a `Triangulation` (points, gap, err_left,
    err_right, valid, covariance) as lazy dask arrays."""
    uv_l, uv_r = _dask_array(uv_l, "uv_left"), _dask_array(uv_r, "uv_right")
    if uv_l.shape != uv_r.shape or uv_l.ndim != 2 or uv_l.shape[-1] != 2:
        raise ValueError(f"uv_left {uv_l.shape} and uv_right {uv_r.shape} must both be (N, 2)")
    refined = method == "refined"

    def block(a, b):
        res = triangulate(left, right, R, t, a, b, method=method, **kw)
        return tuple(res)

    shapes = [(3,), (), (), (), (), (3, 3)]
    dtypes = [np.float64] * 4 + [bool, np.float64 if refined else None]
    return tuple(flatport.map_dask_rows(block, [uv_l, uv_r], shapes, dtypes))


@contextlib.contextmanager
def dask_client(scheduler):
    """A dask.distributed Client for the length of a `with`: `scheduler` a running scheduler's address
    (tcp://10.0.0.5:8786; its workers must see the files), or "local": a LocalCluster of worker processes on
    this machine, closed with the client."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(processes=True) if str(scheduler).strip().lower() == "local" else None
    client = Client(cluster if cluster is not None else scheduler)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
