"""The public API's annotations (issue 22): every public function, class and method of `flatport` and of its
packages (`flatport.calib`, `flatport.reconstruct`, `flatport.data_synth`, `flatport.io`) is annotated, with
array shapes as jaxtyping writes them. The core's annotations also hold at run time: each call below runs
through `jaxtyping.jaxtyped(typechecker=beartype)`, which checks every argument and the result against them
(shapes bound across arguments: the N of the points is the N of the pixels), as optimistix's tests check
theirs."""

import importlib
import inspect

import jax.numpy as jnp
import numpy as np
import pytest
from beartype import beartype
from jaxtyping import TypeCheckError, jaxtyped

import flatport

K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.1, 0.02, 0.0, 0.0, 0.0])
PORT = flatport.FlatPort([0.02, -0.01, 1.0], 0.05, 1.333)
SLAB = flatport.FlatPort([0.0, 0.0, 1.0], 0.03, 1.333, layers=((0.01, 1.49),))
CAM = flatport.RefractiveCamera(K, DIST, PORT)
POINTS = np.array([[0.1, 0.2, 1.5], [-0.3, 0.1, 2.0], [0.0, 0.0, 1.0], [0.2, -0.2, 3.0]])
PIXELS = np.array([[320.0, 240.0], [100.0, 80.0], [500.0, 400.0], [10.0, 470.0]])
XY = np.array([[0.1, -0.05], [0.0, 0.0], [-0.2, 0.1]])
SX, SY = np.linspace(0.01, 2.0, 5), np.linspace(0.5, 3.0, 5)


# The packages whose public names (those of the package's __init__ without a leading underscore, modules
# aside: the names .ci/check_reference.py requires in the API reference) must all be annotated.
PACKAGES = ("flatport", "flatport.calib", "flatport.reconstruct", "flatport.data_synth", "flatport.io")


def _public_callables(package):
    module = importlib.import_module(package)
    for name in sorted(n for n in dir(module) if not n.startswith("_")):  # dir: lazy names too
        obj = getattr(module, name)
        if inspect.ismodule(obj) or not callable(obj):
            continue
        yield name, obj
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if isinstance(member, classmethod | staticmethod):
                    member = member.__func__
                if not attr.startswith("_") and inspect.isfunction(member):
                    yield f"{name}.{attr}", member


def _unannotated(obj):
    sig = inspect.signature(obj)
    params = [p for p in sig.parameters.values() if p.name not in ("self", "cls") and p.kind != p.VAR_KEYWORD]
    return any(p.annotation is inspect.Parameter.empty for p in params) or (
        not inspect.isclass(obj) and sig.return_annotation is inspect.Signature.empty
    )


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_callable_is_annotated(package):
    names = dict(_public_callables(package))
    assert len(names) > 5  # the package's API was found (not an empty namespace)
    missing = [name for name, obj in names.items() if _unannotated(obj)]
    assert missing == [], f"public callables of {package} without annotations: {missing}"


def test_the_annotation_check_catches_a_missing_annotation():
    def bare(points, port: int) -> int: ...

    def no_return(points: int): ...

    def full(points: int, *args: int, **kw: object) -> int: ...

    class Bare:
        def __init__(self, points): ...

    assert _unannotated(bare) and _unannotated(no_return) and _unannotated(Bare)
    assert not _unannotated(full)


def _checked(fn):
    """fn with its annotations checked at each call. A class is checked through a subclass of its own:
    jaxtyped decorates a dataclass's __init__ in place, and FlatPort itself would then raise TypeCheckError
    instead of its ValueError in every later test of the process (make test-oldest found that)."""
    if inspect.isclass(fn):
        fn = type(f"Checked{fn.__name__}", (fn,), {})
    return jaxtyped(typechecker=beartype)(fn)


CALLS = {
    "refrax_2d numpy": (flatport.refrax_2d, (0.05, 1.333, SX, SY)),
    "refrax_2d jax": (flatport.refrax_2d, (jnp.asarray(0.05), 1.333, jnp.asarray(SX), jnp.asarray(SY))),
    "refrax_2d_yu": (flatport.refrax_2d_yu, (0.05, 1.333, SX, SY)),
    "refrax_quartic": (flatport.refrax_quartic, (0.05, 1.333, SX, SY)),
    "refrax": (flatport.refrax, (POINTS, PORT)),
    "refrax_with_mask": (flatport.refrax_with_mask, (POINTS, PORT)),
    "refrax_path slab": (flatport.refrax_path, (POINTS, SLAB)),
    "FlatPort": (flatport.FlatPort, ([0.0, 0.0, 1.0], 0.05, 1.333, ((0.01, 1.49),))),
    "RefractiveCamera": (flatport.RefractiveCamera, (K, DIST, PORT)),
    "project numpy": (flatport.RefractiveCamera.project, (CAM, POINTS)),
    "project jax": (flatport.RefractiveCamera.project, (CAM, jnp.asarray(POINTS))),
    "project_with_mask": (flatport.RefractiveCamera.project_with_mask, (CAM, POINTS)),
    "backproject": (flatport.RefractiveCamera.backproject, (CAM, PIXELS)),
    "backproject_with_mask": (flatport.RefractiveCamera.backproject_with_mask, (CAM, PIXELS)),
    "backproject_path": (flatport.RefractiveCamera.backproject_path, (CAM, PIXELS)),
    "camera_rays": (flatport.RefractiveCamera.camera_rays, (CAM, PIXELS)),
    "normalized_coordinates": (flatport.RefractiveCamera.normalized_coordinates, (CAM, PIXELS)),
    "camera refrax": (flatport.RefractiveCamera.refrax, (CAM, POINTS)),
    "structure": (flatport.RefractiveCamera.structure, (CAM,)),
    "project_numpy": (flatport.project_numpy, (K, DIST, np.array([0.0, 0.0, 1.0]), 0.05, 1.333, POINTS)),
    "refract_direction": (
        flatport.refract_direction,
        (POINTS / np.linalg.norm(POINTS, axis=1)[:, None], [0, 0, 1.0], 0.75),
    ),
    "distort": (flatport.distort, (XY, DIST)),
    "distort_with_mask": (flatport.distort_with_mask, (XY, DIST)),
    "undistort": (flatport.undistort, (XY, DIST)),
    "distortion_valid_radius": (flatport.distortion_valid_radius, (DIST,)),
    "validate_dist": (flatport.validate_dist, (DIST,)),
    "validate_K": (flatport.validate_K, (K,)),
    "apply_K": (flatport.apply_K, (K, XY)),
    "apply_K_inverse": (flatport.apply_K_inverse, (K, PIXELS)),
    "rotation_from_rvec": (flatport.rotation_from_rvec, (np.array([0.1, -0.2, 0.3]),)),
    "rvec_from_rotation": (flatport.rvec_from_rotation, (np.eye(3),)),
    "rotations_from_rvecs": (flatport.rotations_from_rvecs, (np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]]),)),
    "rvecs_from_rotations": (flatport.rvecs_from_rotations, (np.stack([np.eye(3), np.eye(3)]),)),
    "transform_points": (flatport.transform_points, (np.eye(3), np.array([0.0, 0.1, 0.0]), POINTS)),
    "invert_transform": (flatport.invert_transform, (np.eye(3), np.array([0.0, 0.1, 0.0]))),
    "characteristic_conic": (flatport.characteristic_conic, (0.05, 1.333)),
    "characteristic_conic_eval": (flatport.characteristic_conic_eval, (0.05, 1.333, SX, SY)),
    "involute_conic": (flatport.involute_conic, (0.05, 1.333)),
    "involute_conic_eval": (flatport.involute_conic_eval, (0.05, 1.333, SX, SY)),
    "diacaustic": (flatport.diacaustic, (0.05, 1.333, np.linspace(-1.0, 1.0, 5))),
    "diacaustic_from_refrax": (flatport.diacaustic_from_refrax, (0.05, 1.333, SY)),
    "diacaustic_cusps": (flatport.diacaustic_cusps, (0.05, 0.75)),
    "diacaustic_implicit": (flatport.diacaustic_implicit, (0.05, 1.333, SX, SY)),
    "inside_diacaustic": (flatport.inside_diacaustic, (0.05, 1.333, SX, SY)),
    "quartic_real_root_count": (flatport.quartic_real_root_count, (0.05, 1.333, SX, SY)),
    "choose_iterations": (flatport.choose_iterations, (1e-12,)),
    "iteration_error_bound": (flatport.iteration_error_bound, (3,)),
    "iterations_for_camera": (flatport.iterations_for_camera, (CAM, 1e-6, (640, 480))),
    "native_kernels_enabled": (flatport.native_kernels_enabled, ()),
    "is_dask_collection": (flatport.is_dask_collection, (POINTS,)),
}


# These compile nothing new for the suite (numpy fast paths, host code, kernels other tests compile too); the
# others compile a kernel each (seconds) and run under `pytest -m slow`.
QUICK = {"refrax_2d numpy", "FlatPort", "RefractiveCamera", "project numpy", "project_with_mask",
         "backproject", "backproject_with_mask", "structure", "project_numpy", "validate_K", "validate_dist",
         "rotations_from_rvecs", "rvecs_from_rotations", "choose_iterations", "iteration_error_bound",
         "native_kernels_enabled", "is_dask_collection"}  # fmt: skip
_SLOW = [
    pytest.mark.slow,
    pytest.mark.skipif("'slow' not in (config.getoption('-m') or '')", reason="-m slow"),
]


@pytest.mark.parametrize("case", [c if c in QUICK else pytest.param(c, marks=_SLOW) for c in sorted(CALLS)])
def test_the_annotations_hold_at_run_time(case):
    fn, args = CALLS[case]
    _checked(fn)(*args)


@pytest.mark.parametrize(
    "fn, args",
    [
        (flatport.refrax, (POINTS[:, :2], PORT)),  # (N, 2) where (N, 3) is annotated
        (flatport.RefractiveCamera.project, (CAM, POINTS.astype(bool))),  # bool: not a real number
        (flatport.project_numpy, (K[:2], DIST, [0, 0, 1], 0.05, 1.333, POINTS)),  # K (2, 3), not (3, 3)
    ],
)
def test_the_run_time_check_catches_a_wrong_shape_or_dtype(fn, args):
    """The annotations are not decoration: with the checker on, a wrong shape fails before the call."""
    with pytest.raises(TypeCheckError):
        _checked(fn)(*args)


def test_checking_a_class_leaves_the_class_itself_unchecked():
    _checked(flatport.FlatPort)([0.0, 0.0, 1.0], 0.05, 1.333)
    with pytest.raises(TypeCheckError):
        _checked(flatport.FlatPort)([0.0, 0.0, 1.0], 0.05, 1.333, ((0.01,),))
    with pytest.raises(ValueError, match=r"layers\[0\] must be a \(thickness, ratio\) pair"):
        flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333, ((0.01,),))
