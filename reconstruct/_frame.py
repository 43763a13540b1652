"""Triangulation of a table of observations (`triangulate_frame`): a pandas DataFrame in and out, or a dask
DataFrame in and a lazy one out, one task per partition calling the in-memory `triangulate` (results bit for
bit the in-memory ones; see `_dask` for the scheduler and the memory bound)."""

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

import flatport
from flatport._typing import StereoRigLike

if TYPE_CHECKING:
    import dask.dataframe
    import pandas

from ._triangulate import triangulate

FRAME_COLUMNS = ("u_left", "v_left", "u_right", "v_right")
RESULT_COLUMNS = ("x", "y", "z", "gap", "err_left", "err_right", "valid")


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


def triangulate_frame(
    rig: StereoRigLike,
    frame: "pandas.DataFrame | dask.dataframe.DataFrame",
    columns: Sequence[str] = FRAME_COLUMNS,
    **kw: object,
) -> "pandas.DataFrame | dask.dataframe.DataFrame":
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
