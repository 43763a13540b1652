"""The array types of the public API, written as Equinox and Optimistix write them (jaxtyping):
`Float[Array, "N 3"]` is a float array of N rows of 3.

Inputs are array-likes of real numbers (numpy or jax arrays, Python or numpy scalars): `Real[ArrayLike, ...]`.
Outputs are float64 arrays, jax arrays for jax inputs (and inside a jit) and numpy arrays for the numpy fast
paths (README, "Speed"): `Float[AnyArray, ...]`; dask arrays in give dask arrays out where the README says so
(not in the annotations). Shape names: N rows (points, pixels), K a few (views, rotations), C the crossings
of a ray with a port's interfaces (its layers + 1), `*#B` a batch shape that the arguments broadcast to.
`tests/test_typing.py` checks the core's annotations at run time (jaxtyping + beartype), as optimistix's
tests do.
"""

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, TypeAlias

import jax
import numpy as np
from jaxtyping import ArrayLike as ArrayLike
from jaxtyping import Bool as Bool
from jaxtyping import Float as Float
from jaxtyping import Int as Int
from jaxtyping import Real as Real
from jaxtyping import UInt8 as UInt8

if TYPE_CHECKING:
    from ._camera import RefractiveCamera

AnyArray: TypeAlias = jax.Array | np.ndarray
# A real scalar: a Python number, a numpy scalar or a 0-d array (traced inside jit).
RealScalar: TypeAlias = Real[ArrayLike, ""]
# A 3-vector (a port's normal, a translation): an array, or a list or tuple of three numbers.
Vector3: TypeAlias = Real[ArrayLike, "3"] | Sequence[float | int]
# A file or folder path, as open() and pathlib take it.
PathLike: TypeAlias = str | os.PathLike
# Per view of a target: its points (M_i, 3) [m] or pixels (M_i, 2) [px]; M_i differs from view to view.
ViewPoints: TypeAlias = Sequence[Real[ArrayLike, "_ 3"]]
ViewPixels: TypeAlias = Sequence[Real[ArrayLike, "_ 2"]]
# A board-to-camera pose as OpenCV gives it: (rvec (3,), tvec (3,) [m]).
Pose: TypeAlias = tuple[Real[ArrayLike, "3"], Real[ArrayLike, "3"]]


class StereoRigLike(Protocol):
    """Any stereo rig (calib.StereoRig, calib.calibrate_stereo's result, data_synth's rigs): two refractive
    cameras and right_from_left, x_right = R x_left + t [m]."""

    left: "RefractiveCamera"
    right: "RefractiveCamera"
    R: Real[ArrayLike, "3 3"]
    t: Real[ArrayLike, "3"]


class BoardLike(Protocol):
    """A calibration target (data_synth.BoardSpec): kind ("checkerboard", "charuco", "acircles"), cols, rows,
    square [m] (and marker [m], dictionary for ChArUco), and its points (M, 3) in the board frame [m]."""

    kind: str
    cols: int
    rows: int
    square: float

    def object_points(self) -> Real[ArrayLike, "M 3"]: ...
