"""The input contract of flatport's public entry points, checked once, where the call comes in.

Three tiers (as in equinox / optimistix):
  * Structure (type, shape, dtype, an iteration count): checked on every call, also inside jit, where shapes and
    dtypes are static. A mistake is a TypeError (wrong type or dtype; complex is one: flatport does not drop an
    imaginary part) or a ValueError (wrong shape or range), naming the argument and the fix.
  * Values of structural parameters (a port's distance, a rotation, a covariance): checked when they are
    concrete. Traced ones (a camera rebuilt from calibration parameters inside a solver) are not refused, because
    a trial step of a solver may leave the domain for a moment; a rotation given to a jitted triangulation is
    checked with `equinox.error_if`.
  * Per-point values (NaN pixels, points behind the port, total reflection) never raise: NaN rows with a False
    mask.

Every check here costs O(1) Python work, or one pass of numpy over a structural parameter: none runs per point,
and none changes what a jitted function is compiled for.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

# Rotation matrices: |R^T R - I| and |det R - 1| below this count as a rotation (float64 round trips through
# JSON and cv2.Rodrigues stay near 1e-15; a matrix typed by hand to 6 digits still passes).
ROTATION_TOL = 1e-6
# Covariances: the smallest eigenvalue may be this far below zero, relative to the largest (rounding of a PSD
# matrix computed in float64), and the matrix this far from symmetric.
COVARIANCE_REL_TOL = 1e-9


def is_traced(x):
    """True when `x` (or any leaf of it) is a JAX tracer: its values are not known at this call."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def _dtype_of(value, name):
    """(numpy-or-jax array, dtype) of `value`; TypeError naming `name` for what cannot be an array of numbers."""
    if isinstance(value, jax.Array | np.ndarray) or hasattr(value, "dtype") and hasattr(value, "shape"):
        return value, np.dtype(value.dtype)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as err:  # ragged nested lists, objects numpy cannot convert
        raise ValueError(
            f"{name} must be an array of numbers of one shape; got {type(value).__name__} ({err})"
        ) from None
    return arr, arr.dtype


def _check_real_dtype(name, dtype):
    if dtype.kind == "c":
        raise TypeError(
            f"{name} must be real numbers, got dtype {dtype}; flatport does not drop imaginary parts: pass "
            f"{name}.real if that is what you mean"
        )
    if dtype.kind == "b":
        raise TypeError(f"{name} must be real numbers, got booleans (dtype {dtype})")
    if dtype.kind not in "fiu":
        raise TypeError(f"{name} must be real numbers (float), got dtype {dtype}")


def real(value, name):
    """`value` as a float64 JAX array of the same shape; TypeError for complex, boolean or non-numeric input."""
    arr, dtype = _dtype_of(value, name)
    _check_real_dtype(name, dtype)
    if isinstance(arr, jax.Array):
        return arr if dtype == np.float64 else arr.astype(jnp.float64)
    return jax.device_put(np.asarray(arr, np.float64))  # (jnp.asarray compiles a copy per new shape)


def real_numpy(value, name):
    """`value` as a float64 numpy array (for numpy-side entry points); same dtype contract as `real`."""
    arr, dtype = _dtype_of(value, name)
    _check_real_dtype(name, dtype)
    if is_traced(arr):
        raise TypeError(f"{name} must be concrete (this function runs in numpy, not under jax.jit)")
    return np.asarray(arr, np.float64)


def shape_of(value, name, shape, hint=""):
    """ValueError unless value.shape == shape (None entries match any length)."""
    got = tuple(np.shape(value))
    if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got, strict=False)):
        want = (
            "("
            + ", ".join("N" if s is None else str(s) for s in shape)
            + ("," if len(shape) == 1 else "")
            + ")"
        )
        raise ValueError(f"{name} must have shape {want}, got {got}" + (f"; {hint}" if hint else ""))


def points(value, name, dim=3):
    """(N, dim) real array -> float64 JAX array. The one points check of every per-point entry point: shape and
    dtype only (per-point values are the caller's NaN rows)."""
    arr = real(value, name)
    shape_of(arr, name, (None, dim), f"one row per point; reshape a single point with .reshape(-1, {dim})")
    return arr


def concrete_values(value):
    """numpy float64 copy of a concrete array, or None when traced (value checks are then skipped)."""
    if is_traced(value):
        return None
    return np.asarray(value, np.float64)


def scalar(value, name, *, positive=False, nonnegative=False, hint=""):
    """A real scalar as a float64 JAX scalar; when concrete it must be finite (and > 0 / >= 0 if asked)."""
    arr = real(value, name)
    if arr.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}")
    v = concrete_values(arr)
    if v is not None:
        bad = not np.isfinite(v) or (positive and v <= 0) or (nonnegative and v < 0)
        if bad:
            cond = " and > 0" if positive else " and >= 0" if nonnegative else ""
            raise ValueError(f"{name} must be finite{cond}, got {float(v)!r}" + (f"; {hint}" if hint else ""))
    return arr


def positive_float(value, name, hint=""):
    """A concrete finite float > 0 (a pixel sigma, a tolerance) as a Python float."""
    if isinstance(value, bool) or is_traced(value):
        raise TypeError(f"{name} must be a concrete positive number, got {value!r}")
    return float(np.asarray(scalar(value, name, positive=True, hint=hint)))


def integer(value, name, low, high, hint=""):
    """A Python int in [low, high]; TypeError for bools, non-integral floats and arrays, ValueError out of range.
    Iteration counts are unrolled or looped at compile time: the range keeps a typo from hanging the compiler."""
    if isinstance(value, bool | np.bool_) or is_traced(value):
        raise TypeError(f"{name} must be a concrete integer, got {value!r}")
    if isinstance(value, int | np.integer):
        k = int(value)
    elif isinstance(value, float | np.floating) and float(value).is_integer():
        k = int(value)
    else:
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if not low <= k <= high:
        raise ValueError(
            f"{name} must be an integer in [{low}, {high}], got {k}" + (f"; {hint}" if hint else "")
        )
    return k


def choice(value, name, choices):
    """ValueError unless value is one of `choices` (compared by ==, so only hashable plain values)."""
    if not isinstance(value, str | int) or isinstance(value, bool) or value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def instance(value, name, cls, what):
    """TypeError unless isinstance(value, cls); `what` names the expected type for the message."""
    if not isinstance(value, cls):
        raise TypeError(f"{name} must be a {what}, got {type(value).__name__}")
    return value


def options(value, overrides, cls, where, default=None):
    """An options record (a NamedTuple or a frozen dataclass of type `cls`, COLMAP / OpenCV style) for a call of
    `where`: `value` (None: `default`, else `cls()`) with the keyword `overrides` (field names of `cls`) put in.
    So `f(x, window=7)` and `f(x, Options(window=7))` are one call. TypeError for another type or an unknown
    keyword (naming it and the valid ones); the values are the record's to check."""
    value = (cls() if default is None else default) if value is None else value
    instance(value, "options", cls, cls.__name__)
    names = cls._fields if hasattr(cls, "_fields") else tuple(f.name for f in dataclasses.fields(cls))
    unknown = [k for k in overrides if k not in names]
    if unknown:
        raise TypeError(
            f"{where}() got an unexpected keyword argument {unknown[0]!r}; its options ({cls.__name__}) are: "
            + ", ".join(names)
        )
    if not overrides:
        return value
    return value._replace(**overrides) if hasattr(cls, "_fields") else dataclasses.replace(value, **overrides)


def vector(value, name, n, hint=""):
    """A real (n,) vector (a column (n, 1) is accepted) as float64 JAX; finite when concrete."""
    arr = real(value, name)
    if arr.shape == (n, 1):
        arr = arr[:, 0]
    shape_of(arr, name, (n,), hint)
    v = concrete_values(arr)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}" + (f"; {hint}" if hint else ""))
    return arr


def rotation(
    value, name="R", hint="convert a Rodrigues vector with flatport.rotation_from_rvec", traced="skip"
):
    """A (3, 3) rotation matrix (finite, R^T R = I, det +1: no reflection) as float64 JAX.

    Concrete matrices are checked here. A traced one is checked with `equinox.error_if` (a runtime error) when
    traced="error_if", and not at all with "skip" (inside solvers, whose rotations come from rvecs)."""
    R = real(value, name)
    shape_of(R, name, (3, 3), hint)
    bad_msg = f"{name} must be a rotation matrix (finite, R^T R = I, det R = +1); {hint}"
    if is_traced(R):
        if traced == "skip":
            return R
        ortho = jnp.max(jnp.abs(R.T @ R - jnp.eye(3)))
        det = jnp.linalg.det(R)
        ok = jnp.all(jnp.isfinite(R)) & (ortho <= ROTATION_TOL) & (jnp.abs(det - 1.0) <= ROTATION_TOL)
        return eqx.error_if(R, ~ok, bad_msg)
    Rn = np.asarray(R)
    if not np.all(np.isfinite(Rn)):
        raise ValueError(f"{name} must be finite, got {Rn.tolist()}")
    ortho = float(np.max(np.abs(Rn.T @ Rn - np.eye(3))))
    det = float(np.linalg.det(Rn))
    if ortho > ROTATION_TOL:
        raise ValueError(f"{bad_msg}; |R^T R - I| = {ortho:.3g}")
    if abs(det - 1.0) > ROTATION_TOL:
        what = "a reflection" if det < 0 else "not a rotation"
        raise ValueError(f"{bad_msg}; det R = {det:.6g} ({what})")
    return R


def extrinsics(R, t, what="right_from_left (x_right = R x_left + t)"):
    """(R (3, 3) rotation, t (3,) finite translation [m]) of a rigid transform, float64 JAX."""
    R = rotation(
        R, "R", f"R is {what}; convert a Rodrigues vector with flatport.rotation_from_rvec", "error_if"
    )
    t = vector(t, "t", 3, f"t is the translation of {what}, metres")
    return R, t


def covariances(value, name, n):
    """(n, 3, 3) covariances as float64 numpy. Rows with a non-finite entry are the caller's invalid rows; a
    finite row must be symmetric positive semi-definite (within rounding), else ValueError naming the row."""
    cov = real_numpy(value, name)
    shape_of(cov, name, (n, 3, 3), "one 3x3 covariance per point, e.g. Triangulation.covariance")
    finite = np.all(np.isfinite(cov), axis=(1, 2))
    if np.any(finite):
        c = cov[finite]
        scale = np.max(np.abs(c), axis=(1, 2))
        asym = np.max(np.abs(c - np.swapaxes(c, 1, 2)), axis=(1, 2))
        lam = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2)))[:, 0]
        bad = (asym > COVARIANCE_REL_TOL * scale) | (lam < -COVARIANCE_REL_TOL * scale)
        if np.any(bad):
            row = int(np.flatnonzero(finite)[np.argmax(bad)])
            raise ValueError(
                f"{name}[{row}] is not a covariance (symmetric positive semi-definite): smallest eigenvalue "
                f"{lam[np.argmax(bad)]:.3g}; mark an unknown covariance with NaN instead"
            )
    return cov
