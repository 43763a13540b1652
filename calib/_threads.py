"""BLAS on one thread for the calibration's small matrices."""

import functools

from threadpoolctl import threadpool_limits


def single_threaded_blas(fn):
    """fn with the BLAS libraries (OpenBLAS, MKL) on one thread. A calibration's matrices have tens to hundreds
    of columns, where BLAS's threads cost more than they give; next to XLA's CPU thread pool on a loaded
    2-core machine they made numpy's eigh of a 124 x 124 matrix 50x slower (144 ms against 2.9 ms)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper
