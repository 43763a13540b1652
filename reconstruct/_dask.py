"""Triangulation on Dask: lazy results for dask arrays, a table in and a table out for (dask) DataFrames.

dask is optional (`pip install 'flatport[dask]'`); nothing here imports it until a dask input comes in.
Every row chunk (array) or partition (DataFrame) is one task that calls the in-memory `triangulate` on numpy
blocks, so results are the in-memory ones, bit for bit, and a task holds one chunk at a time: memory stays
bounded by the chunk size times the tasks in flight. The scheduler is whatever dask uses (threads by default,
or a dask.distributed Client: a LocalCluster or a cluster's address).
"""

import numpy as np

import flatport

FRAME_COLUMNS = ("u_left", "v_left", "u_right", "v_right")
RESULT_COLUMNS = ("x", "y", "z", "gap", "err_left", "err_right", "valid")


def _dask_array(a, name):
    """A dask array of rows from a dask array or a dask DataFrame/Series of pixel columns."""
    if hasattr(a, "to_dask_array"):
        return a.to_dask_array(lengths=True)
    if not hasattr(a, "chunks"):
        raise TypeError(f"{name} must be a dask array or DataFrame here, got {type(a).__name__}")
    return a


def triangulate_dask(triangulate, left, right, R, t, uv_l, uv_r, method, **kw):
    """`triangulate` over row chunks of dask inputs: a Triangulation of lazy dask arrays."""
    from ._triangulate import Triangulation

    uv_l, uv_r = _dask_array(uv_l, "uv_left"), _dask_array(uv_r, "uv_right")
    if uv_l.shape != uv_r.shape or uv_l.ndim != 2 or uv_l.shape[-1] != 2:
        raise ValueError(f"uv_left {uv_l.shape} and uv_right {uv_r.shape} must both be (N, 2)")
    refined = method == "refined"

    def block(a, b):
        res = triangulate(left, right, R, t, a, b, method=method, **kw)
        return tuple(res)

    shapes = [(3,), (), (), (), (), (3, 3)]
    dtypes = [np.float64] * 4 + [bool, np.float64 if refined else None]
    out = flatport.map_dask_rows(block, [uv_l, uv_r], shapes, dtypes)
    return Triangulation(*out)


class _FrameTask:
    """`_frame_block` with its rig, pickled as cloudpickle bytes behind a function of this module: a dask
    worker imports flatport (float64 on) before it rebuilds the rig's arrays."""

    def __init__(self, rig, columns, kw):
        self.args = (rig, columns, kw)

    def __reduce__(self):
        import cloudpickle

        return _frame_task, (cloudpickle.dumps(self.args),)

    def __call__(self, pdf):
        return _frame_block(pdf, *self.args)


def _frame_task(payload):
    import cloudpickle

    return _FrameTask(*cloudpickle.loads(payload))


def _frame_block(pdf, rig, columns, kw):
    from ._triangulate import triangulate

    uv = pdf[list(columns)].to_numpy(np.float64)
    res = triangulate(rig, uv[:, :2], uv[:, 2:], **kw)
    out = pdf.copy()
    P = np.asarray(res.points)
    for k, name in enumerate("xyz"):
        out[name] = P[:, k]
    out["gap"] = np.asarray(res.gap)
    out["err_left"] = np.asarray(res.err_left)
    out["err_right"] = np.asarray(res.err_right)
    out["valid"] = np.asarray(res.valid)
    return out


def triangulate_frame(rig, frame, columns=FRAME_COLUMNS, **kw):
    """Triangulate a table of matched observations, one pair per row.

    frame: a pandas or dask DataFrame with the pixel columns `columns` (u_left, v_left, u_right, v_right by
    default); any other columns (ids, frame numbers) are kept. Returns the same kind of table with
    x, y, z, gap, err_left, err_right, valid appended (left camera frame, metres; see `triangulate`); a dask
    DataFrame stays lazy, one task per partition. kw: `triangulate`'s options (method, sigma_px, ...).
    """
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(
            f"frame has no column(s) {missing}; give columns=(u_left, v_left, u_right, v_right) names"
        )
    if not flatport.is_dask_collection(frame):
        return _frame_block(frame, rig, columns, kw)
    import pandas as pd

    meta = {c: pd.Series(dtype=dt) for c, dt in frame.dtypes.items()}
    meta |= {name: pd.Series(dtype=bool if name == "valid" else np.float64) for name in RESULT_COLUMNS}
    return frame.map_partitions(_FrameTask(rig, tuple(columns), kw), meta=pd.DataFrame(meta))
