"""Hypothesis strategies and the outcome contract shared by the fuzz suites (tests/test_fuzz*.py).

Every fuzz example ends in one of three outcomes (issue 12): a correct result (the test checks what it can:
masks against NaN rows, invariants), a NaN row with mask False, or a ValueError/TypeError with a message. Any
other exception is a failure of the example.
"""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

# Default run (make test): ~1 minute for all fuzz files together. `pytest -m slow tests/test_fuzz*.py` runs the
# slow twins with SLOW_EXAMPLES each (FLATPORT_FUZZ_EXAMPLES overrides the default count).
DEFAULT_EXAMPLES = int(os.environ.get("FLATPORT_FUZZ_EXAMPLES", "12"))
SLOW_EXAMPLES = 200
_COMMON = dict(deadline=None, derandomize=True, suppress_health_check=list(HealthCheck), print_blob=True)
# No shrinking in the default run (a failure is reported as found; shrinking compiles kernels for minutes).
FUZZ = settings(max_examples=DEFAULT_EXAMPLES, phases=[Phase.explicit, Phase.generate], **_COMMON)
FUZZ_SLOW = settings(max_examples=SLOW_EXAMPLES, **_COMMON)

REFUSED = object()


def outcome(call):
    """call() under the contract: its result, or REFUSED for a ValueError/TypeError with a message."""
    try:
        return call()
    except (ValueError, TypeError) as err:
        assert str(err).strip(), f"{type(err).__name__} without a message"
        return REFUSED


def fuzz(body, *strategies, examples=None):
    """(default test, slow test) of a fuzz body taking hypothesis strategies' values: the default with
    DEFAULT_EXAMPLES examples, the slow one with SLOW_EXAMPLES, marked slow and run only when selected
    (`pytest -m slow`; make test leaves it out)."""
    default = (FUZZ if examples is None else settings(FUZZ, max_examples=examples))(given(*strategies)(body))
    slow = FUZZ_SLOW(given(*strategies)(body))
    skip = pytest.mark.skipif("'slow' not in (config.getoption('-m') or '')", reason="run with -m slow")
    return default, pytest.mark.slow(skip(slow))


# ------------------------------------------------------------------ values

_EXPONENT = st.integers(-300, 300)
MAGNITUDE = st.one_of(
    _EXPONENT.map(lambda k: 10.0**k),
    _EXPONENT.map(lambda k: -(10.0**k)),
    st.floats(-10.0, 10.0),
    st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1.7e308]),
)
MODERATE = st.floats(-5.0, 5.0)
DTYPES = st.sampled_from(["float64", "float64", "float64", "float32", "int64", "bool", "complex128", "str"])


def _cast(values, dtype):
    a = np.asarray(values, np.float64)
    if dtype == "str":
        return a.astype(str)
    if dtype == "complex128":
        return a + 1j
    if dtype in ("int64", "bool"):
        with np.errstate(invalid="ignore"):
            return np.nan_to_num(a, nan=0.0, posinf=1e9, neginf=-1e9).clip(-1e9, 1e9).astype(dtype)
    with np.errstate(over="ignore"):
        return a.astype(dtype)


@st.composite
def arrays(draw, shape, values=MAGNITUDE, good=0.8):
    """An array that is usually float64 of `shape` (None: a row count in {0, 1, 3}) and otherwise of another
    shape or dtype; entries drawn from `values`."""
    rows = draw(st.sampled_from([0, 1, 3]))
    shape = tuple(rows if s is None else s for s in shape)
    if not draw(st.booleans()) and draw(st.floats(0, 1)) > good:
        shape = draw(st.sampled_from([(), (2,), (3,), (1, 2), (2, 4), (3, 1, 3), (0,)]))
    size = int(np.prod(shape)) if shape else 1
    vals = draw(st.lists(values, min_size=size, max_size=size))
    a = np.asarray(vals, np.float64).reshape(shape)
    dtype = draw(DTYPES) if draw(st.floats(0, 1)) > good else "float64"
    return _cast(a, dtype)


@st.composite
def scalars(draw, good_values, bad_weight=0.25):
    """A scalar that is usually drawn from `good_values` and otherwise anything: NaN, inf, negative, a string,
    a list, complex, None, a bool."""
    if draw(st.floats(0, 1)) > bad_weight:
        return draw(good_values)
    return draw(
        st.one_of(
            MAGNITUDE,
            st.sampled_from(["1.333", None, True, [1.0, 2.0], 1 + 1j, np.array([0.05]), np.float32(0.05)]),
        )
    )


def check_mask(values, mask, name):
    """Rows where mask is True are finite, rows where it is False are NaN (the per-point contract)."""
    v = np.asarray(values, np.float64)
    m = np.asarray(mask, bool)
    assert v.shape[:1] == m.shape, (name, v.shape, m.shape)
    v = v.reshape(m.shape[0], int(np.prod(v.shape[1:])))
    assert np.all(np.isfinite(v[m])), f"{name}: a row marked valid is not finite"
    assert np.all(np.isnan(v[~m])), f"{name}: a row marked invalid is not NaN"


@st.composite
def rig_docs(draw, rig):
    """A stereo rig dict with up to three random edits: a key dropped, a value replaced by any JSON value."""
    from flatport import calib

    doc = calib.StereoRig(rig.left, rig.right, rig.R, rig.t).to_dict()
    junk = st.one_of(
        st.none(), st.booleans(), st.text(max_size=4), MAGNITUDE, st.lists(MODERATE, max_size=4),
        st.just([[1.0, 0.0], [0.0, 1.0]]), st.just({}),
    )  # fmt: skip
    paths = [("R",), ("t",), ("schema",), ("left",), ("right",), ("left", "K"), ("left", "dist"), ("left", "port"),
             ("right", "port", "normal"), ("right", "port", "distance"), ("left", "port", "ratio"),
             ("left", "port", "layers")]  # fmt: skip
    for _ in range(draw(st.integers(0, 3))):
        path = draw(st.sampled_from(paths))
        node = doc
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict):
            if draw(st.booleans()):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = draw(junk)
    return doc if draw(st.floats(0, 1)) < 0.95 else [doc]
