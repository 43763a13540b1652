"""Running a row-wise kernel over numpy inputs in cache-sized blocks: the public calls' CPU fast path.

XLA:CPU writes every intermediate that it does not fuse (each Halley or Newton step of the solvers, for one)
to memory, a pass over all N rows each. Called on blocks of BLOCK_ROWS rows, those intermediates stay in the
cache, and the outputs go straight into preallocated numpy arrays (numpy in, numpy out: no device copies of
the whole input or output). Blocks are dispatched AHEAD blocks before their copy-out (JAX dispatch is
asynchronous), so copying overlaps the next blocks' kernels. Blocks are padded with `fill`: the last one of an
input of more than BLOCK_ROWS rows to a full block, an input of fewer rows to a power of two (at least
MIN_ROWS), so any N runs on a few compiled shapes: a new N does not recompile. Only for concrete numpy inputs
on the CPU backend; jax arrays (device-resident, or on a GPU) and traced values take the one-call path.
"""

import collections
from collections.abc import Callable, Sequence

import jax
import numpy as np

# 65536 rows: fastest on the 2-core development VM against 16k, 32k, 128k and 256k (bench, interleaved runs:
# smaller blocks pay per-call dispatch, larger ones leave the cache).
BLOCK_ROWS = 1 << 16
MIN_ROWS = 1 << 8
# Blocks dispatched ahead of the one being copied out: the Python thread then waits (and, on a loaded machine,
# waits to be scheduled again) once per AHEAD blocks rather than once per block.
AHEAD = 4
# The rows that the native kernels flag for the JAX kernels (flatport/_native.py) run in blocks of this one
# shape, whatever their count (none included: the first call compiles it, later calls do not).
FLAGGED_BLOCK_ROWS = 1 << 12


def _traced(tree):
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def padded_rows(n):
    """Rows a final block of n rows runs on: n up to the next power of two, at least MIN_ROWS."""
    return max(MIN_ROWS, 1 << max(int(n) - 1, 0).bit_length())


def _pad(a, rows, fill):
    if a.shape[0] == rows:
        return a
    out = np.full((rows,) + a.shape[1:], fill, a.dtype)
    out[: a.shape[0]] = a
    return out


def map_row_blocks(
    kernel: Callable[..., tuple],
    arrays: Sequence[np.ndarray],
    fill: float = np.nan,
    block: int = BLOCK_ROWS,
    finish: Callable[[tuple, tuple], tuple] | None = None,
    fixed: bool = False,
) -> tuple | None:
    """kernel(*row_blocks) -> tuple of arrays (rows first, or None entries) on blocks of `arrays` (numpy, equal
    row counts, rows independent of each other); returns the tuple of numpy outputs over all rows.

    Returns None where blocks do not apply, and the caller makes its one call instead: an input is not a
    numpy array, the default backend is not the CPU, or the call is inside a trace (the kernel returned
    tracers). Padding rows hold `fill`; their outputs are dropped. finish(block_arrays, result) -> result, if
    given, runs on each block's result when it is collected (after the next blocks are dispatched): a second
    pass where the first one flags rows out of its range, say; entries it returns as None are dropped.
    fixed: every block has `block` rows, however few the inputs have (none: one block of padding).
    """
    if not all(isinstance(a, np.ndarray) for a in arrays) or jax.default_backend() != "cpu":
        return None
    n = arrays[0].shape[0]
    outs = None
    pending = collections.deque()

    def collect(start, stop, blocks, result):
        nonlocal outs
        if finish is not None:
            result = finish(blocks, result)
        if outs is None:
            outs = [None if r is None else np.empty((n,) + r.shape[1:], np.dtype(r.dtype)) for r in result]
        for o, r in zip(outs, result, strict=True):
            if o is not None:
                o[start:stop] = np.asarray(r)[: stop - start]

    for start in range(0, max(n, 1), block):
        stop = min(n, start + block)
        # one shape for every block of a large input (a compilation costs seconds, a padded block milliseconds);
        # a small input runs on its own power of two
        rows = block if (fixed or n >= block) else padded_rows(n)
        blocks = [_pad(a[start:stop], rows, fill) for a in arrays]
        result = kernel(*blocks)
        if outs is None and not pending and _traced(result):
            return None  # called inside a trace (e.g. closed-over numpy in a jit): the caller stages one call
        pending.append((start, stop, blocks, result))
        if len(pending) > AHEAD:
            collect(*pending.popleft())
    while pending:
        collect(*pending.popleft())
    return tuple(outs)
