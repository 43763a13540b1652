"""calib's parameter tree and residuals: the block-structured JVP equals plain forward mode, and the layout.

The solver's speed rests on the block rule (G + 6 tangents instead of one per parameter), so it is checked
against `jax.jacfwd` of the undecorated residual, for a mono problem, a stereo problem with a layer, and for
tangents that enter through the arguments (K) rather than the parameters. Tolerance: JACFWD_REL
(tests/tolerances.py). The layout tests pin what the solver's flat vector is, and that a rig behind one
shared port is expressed by the same tree.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import flatport
from flatport.calib._calib_problem import CalibProblem, views_and_problem
from flatport.calib._params import (
    PortParams,
    column_indices,
    flatten,
    get_group,
    port_in_camera,
    unflatten,
    with_group,
)
from flatport.calib._residuals import plain_rig_residuals, rig_residuals
from flatport.data_synth.views import typical_scene
from tests.helpers import scene_poses
from tests.tolerances import JACFWD_REL, TRUTH_RESIDUAL_PX


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


def _jac(fn, params, args, mode=jax.jacfwd):
    y, unravel = ravel_pytree(params)
    return jax.jit(mode(lambda y: fn(unravel(y), args)))(y)


def _mono_setup(layers=()):
    sc = typical_scene(3, n_views=5)
    prob, thick = views_and_problem(sc.object_points, sc.image_points, sc.camera.K, sc.camera.dist, layers)
    rng = np.random.default_rng(0)
    poses = scene_poses(sc) + rng.normal(0, 1e-3, (len(sc.poses), 6))
    port = PortParams.from_values([0.02, -0.01, 1.0], 0.047, 1.31, thick)
    params = prob.params([port], poses, intrinsics=[rng.normal(0, 1e-3, 4)])  # intrinsics away from zero
    return prob, params, prob.mask(prob.group_names())


def test_mono_block_jacobian_matches_forward_mode():
    for layers in ((), ((0.01, 1.49),)):
        prob, params, mask = _mono_setup(layers)
        args = prob.args(params, mask)
        J_block = _jac(rig_residuals, params, args)
        J_plain = _jac(plain_rig_residuals, params, args)
        assert J_block.shape == J_plain.shape == (J_plain.shape[0], flatten(params).size)
        assert _rel(J_block, J_plain) <= JACFWD_REL
        # reverse mode goes through the same rule (transposed)
        assert _rel(_jac(rig_residuals, params, args, jax.jacrev), J_plain) <= JACFWD_REL


def test_mono_block_jvp_honours_argument_tangents():
    prob, params, mask = _mono_setup()
    args = prob.args(params, mask)

    def through_K(fn):
        def f(K):
            cam = args.data.cameras[0]._replace(K0=K)
            return fn(params, args._replace(data=args.data._replace(cameras=(cam,))))

        return f

    K = jnp.asarray(prob.K[0])
    J_block = jax.jit(jax.jacfwd(through_K(rig_residuals)))(K)
    assert _rel(J_block, jax.jit(jax.jacfwd(through_K(plain_rig_residuals)))(K)) <= JACFWD_REL


def test_stereo_block_jacobian_matches_forward_mode():
    prob1, mono, _ = _mono_setup()
    prob = CalibProblem(
        prob1.objs,
        (prob1.imgs[0], [i + 3.0 for i in prob1.imgs[0]]),
        (prob1.K[0], prob1.K[0] * np.array([1.02, 1.02, 1.0])[:, None]),
        (prob1.dist[0], prob1.dist[0]),
        (prob1.layer_ratios[0], prob1.layer_ratios[0]),
    )
    left = mono.cameras[0]
    right_port = jax.tree_util.tree_map(lambda x: x * 1.01, left.port)
    params = prob.params(
        [left.port, right_port],
        np.asarray(mono.ref_from_board)[: prob.V],
        cam_from_ref=[[0.01, -0.07, 0.02, -0.12, 0.003, 0.004]],
        intrinsics=[left.intrinsics, left.intrinsics * 1.01],
    )
    mask = jax.tree_util.tree_map(lambda x: np.ones(np.shape(x), bool), params)
    args = prob.args(params, mask)
    r_block = jax.jit(rig_residuals)(params, args)
    assert jnp.array_equal(r_block, jax.jit(plain_rig_residuals)(params, args))
    assert _rel(_jac(rig_residuals, params, args), _jac(plain_rig_residuals, params, args)) <= JACFWD_REL


def test_layout_columns_and_groups():
    """The flat vector is the tree's leaves in order: [normal a, b, d, log r, tau_i [m], intrinsics (4),
    cam_from_ref, ref_from_board]; groups address entries, masks are the same tree with bool leaves."""
    prob, params, _ = _mono_setup(((0.01, 1.49), (0.02, 1.4)))
    cols = column_indices(params)
    port = cols.cameras[0].port
    assert list(port.normal_ab) == [0, 1] and port.distance == 2 and port.log_ratio == 3
    assert list(port.thickness) == [4, 5] and list(cols.cameras[0].intrinsics) == [6, 7, 8, 9]
    assert cols.ref_from_board[0, 0] == 10 and cols.cam_from_ref.shape == (0, 6)
    flat = flatten(params)
    assert np.array_equal(flatten(unflatten(params, flat)), flat)
    assert flat[5] == 0.02 and get_group(params, "thickness1") == 0.02
    mask = prob.mask(["thickness1", "ratio"], poses=False)
    assert list(np.flatnonzero(flatten(mask))) == [3, 5]
    moved = with_group(params, "distance", 0.1)
    assert float(moved.port_of(0).distance) == pytest.approx(0.1)
    assert float(params.port_of(0).distance) == pytest.approx(0.047)  # the source is unchanged
    with pytest.raises(ValueError, match="unknown group 'thickness2'"):
        prob.mask(["thickness2"])


def test_shared_port_rig_residuals_vanish_at_truth():
    """Two cameras behind one window: the port lives once, in camera 0's frame, and camera 1 sees it through
    cam_from_ref; at the truth the residuals of noiseless pixels vanish in both cameras."""
    sc = typical_scene(3, n_views=4, noise_px=0.0)
    cam0 = sc.camera
    rig = np.array([0.0, 0.02, 0.0, -0.06, 0.0, 0.0])  # right camera 6 cm along +x, turned by 1.1 deg
    window = PortParams.from_port(cam0.port)
    port1 = port_in_camera(cam0.port, jnp.asarray(rig))
    cam1 = flatport.RefractiveCamera(cam0.K, cam0.dist, port1)
    R1 = np.asarray(flatport.rotation_from_rvec(rig[:3]))
    imgs = ([], [])
    for obj, (rvec, tvec) in zip(sc.object_points, sc.poses, strict=True):
        x0 = obj @ np.asarray(flatport.rotation_from_rvec(rvec)).T + tvec
        imgs[0].append(np.asarray(cam0.project(x0)))
        imgs[1].append(np.asarray(cam1.project(x0 @ R1.T + rig[3:])))
    assert all(np.all(np.isfinite(i)) for i in imgs[1])
    prob = CalibProblem(
        sc.object_points, imgs, (cam0.K,) * 2, (cam0.dist,) * 2, np.zeros(0), shared_port=True
    )
    params = prob.params([window], scene_poses(sc), cam_from_ref=[rig])
    assert params.cameras[1].port is None and params.shared_port is not None
    norms = prob.raw_residual_norms(params)
    assert norms.shape[:2] == (2, 4) and norms.max() < TRUTH_RESIDUAL_PX
    # the port's groups of either camera address the one shared port
    assert np.array_equal(
        flatten(prob.mask({1: ["distance"]}, False, False)), flatten(prob.mask(["distance"], False, False))
    )
    assert np.allclose(prob.camera(params, 1).port.normal, port1.normal, atol=1e-15)
