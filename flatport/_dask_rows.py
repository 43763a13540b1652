"""Row-wise functions on dask arrays: lazy results, one task per row chunk, the same numbers as in memory.

dask is optional (the `flatport[dask]` extra): nothing here imports it until a dask array comes in.
A row function f(*numpy_blocks) -> tuple of numpy arrays (rows first) runs once per row chunk; its outputs are
packed side by side into one float64 block (booleans as 0/1), so every output of a chunk comes from one call,
and are sliced back out lazily. Columns of the inputs are merged into one chunk first.
"""

import math
from collections.abc import Callable, Sequence

import numpy as np

from . import _config


def is_dask_collection(a: object) -> bool:
    """True for a dask array or dask DataFrame (judged by type, without importing dask)."""
    return type(a).__module__.split(".")[0] == "dask"


def _as_row_chunked(arrays):
    import dask.array as da

    arrays = [da.asarray(a) for a in arrays]
    arrays = [a.rechunk({k: -1 for k in range(1, a.ndim)}) if a.ndim > 1 else a for a in arrays]
    if len({a.shape[0] for a in arrays}) > 1:
        raise ValueError(f"dask inputs must have the same number of rows, got {[a.shape for a in arrays]}")
    if any(math.isnan(c) for c in arrays[0].chunks[0]):
        raise ValueError(
            "dask inputs need known chunk sizes: call .compute_chunk_sizes() (or to_dask_array(lengths=True))"
        )
    rows = arrays[0].chunks[0]
    return [a.rechunk({0: rows}) for a in arrays], rows


class _PackedRows:
    """fn's outputs on one block, packed side by side into a float64 (rows, sum of widths) array.

    Pickled as cloudpickle bytes behind this module's `_unpack`: a worker imports flatport (which turns on
    float64 in JAX) before it rebuilds fn, so the cameras' float64 arrays inside fn arrive as float64 (a
    worker that rebuilt them before importing flatport would have cut them to float32).
    """

    def __init__(self, fn, widths):
        self.fn, self.widths = fn, widths

    def __reduce__(self):
        import cloudpickle

        return _unpack, (cloudpickle.dumps((self.fn, self.widths)),)

    def __call__(self, *blocks):
        _config.cache_from_environment()
        outs = self.fn(*(np.asarray(b) for b in blocks))
        n = len(blocks[0])
        cols = [np.asarray(o, np.float64).reshape(n, w) for o, w in zip(outs, self.widths, strict=True) if w]
        return np.concatenate(cols, axis=1) if cols else np.zeros((n, 0))


def _unpack(payload):
    import cloudpickle

    return _PackedRows(*cloudpickle.loads(payload))


def map_dask_rows(
    fn: Callable[..., tuple], arrays: Sequence, out_shapes: Sequence[tuple], out_dtypes: Sequence
) -> tuple:
    """Lazily apply fn(*numpy_row_blocks) -> tuple of arrays to row-chunked dask `arrays`.

    out_shapes: the trailing shape of each output (() for (N,), (3,) for (N, 3), ...); out_dtypes: its dtype
    (float64 or bool), or None for an output fn returns as None. Returns a tuple of dask arrays (None where
    the dtype is None). The cache directory named by FLATPORT_CACHE_DIR, if set, is used on the workers.
    """
    import dask.array as da

    arrays, rows = _as_row_chunked(arrays)
    widths = [
        0 if d is None else int(np.prod(s, dtype=int)) for s, d in zip(out_shapes, out_dtypes, strict=True)
    ]

    packed = _PackedRows(fn, widths)
    total = sum(widths)
    if any(a.ndim != 2 for a in arrays):
        raise ValueError(f"dask inputs must be (N, k) arrays, got shapes {[a.shape for a in arrays]}")
    block = da.map_blocks(packed, *arrays, chunks=(rows, (total,)), dtype=np.float64)
    out, at = [], 0
    for shape, dtype, w in zip(out_shapes, out_dtypes, widths, strict=True):
        if dtype is None:
            out.append(None)
            continue
        col = block[:, at : at + w].reshape((-1, *shape)) if shape else block[:, at]
        out.append(col > 0.5 if np.dtype(dtype) == np.bool_ else col.astype(dtype))
        at += w
    return tuple(out)
