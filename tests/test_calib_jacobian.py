"""calib._blockjac: the block-structured JVP of the calibration residuals equals plain forward mode.

The solver's speed rests on that rule (G + 6 tangents instead of one per parameter), so it is checked
against `jax.jacfwd` of the undecorated residual, for a mono problem, a stereo problem with a layer, and for
tangents that enter through the arguments (K) rather than y. Tolerance: JACFWD_REL (tests/tolerances.py).
"""

import jax
import jax.numpy as jnp
import numpy as np

from flatport.calib import _params
from flatport.calib._mono import views_and_problem
from flatport.calib._params import block_size, pack_block
from flatport.calib._problem import as_jnp
from flatport.data_synth.views import typical_scene
from tests.tolerances import JACFWD_REL


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


def _mono_setup(layers=()):
    sc = typical_scene(3, n_views=5)
    prob, thick = views_and_problem(sc.object_points, sc.image_points, sc.camera.K, sc.camera.dist, layers)
    rng = np.random.default_rng(0)
    poses = np.array([np.concatenate([np.ravel(a) for a in p]) for p in sc.poses])
    poses = poses + rng.normal(0, 1e-3, poses.shape)
    block = pack_block([0.02, -0.01, 1.0], 0.047, 1.31, thick)
    block[-4:] = rng.normal(0, 1e-3, 4)  # intrinsics offsets away from zero
    y = prob.pack(block, poses)
    free = ["normal", "distance", "ratio", "intrinsics"] + [f"thickness{i}" for i in range(prob.L)]
    return prob, y, prob.mask(free)


def _plain_mono(y, args):
    y0, mask, *rest = args
    y = jnp.where(mask, y, y0)
    nb = block_size(rest[-1].shape[0])
    return _params._mono_core(y[:nb], y[nb:].reshape(-1, 6), tuple(rest)).reshape(-1)


def test_mono_block_jacobian_matches_forward_mode():
    for layers in ((), ((0.01, 1.49),)):
        prob, y, mask = _mono_setup(layers)
        args = prob.args(y, mask)
        J_block = jax.jit(jax.jacfwd(_params.mono_residuals))(jnp.asarray(y), args)
        J_plain = jax.jit(jax.jacfwd(_plain_mono))(jnp.asarray(y), args)
        assert J_block.shape == J_plain.shape == (J_plain.shape[0], prob.n_params)
        assert _rel(J_block, J_plain) <= JACFWD_REL
        # reverse mode goes through the same rule (transposed)
        assert _rel(jax.jit(jax.jacrev(_params.mono_residuals))(jnp.asarray(y), args), J_plain) <= JACFWD_REL


def test_mono_block_jvp_honours_argument_tangents():
    prob, y, mask = _mono_setup()

    def through_K(K):
        args = prob.args(y, mask)
        args = (*args[:5], K, *args[6:])
        return _params.mono_residuals(jnp.asarray(y), args)

    def plain_K(K):
        args = prob.args(y, mask)
        args = (*args[:5], K, *args[6:])
        return _plain_mono(jnp.asarray(y), args)

    K = jnp.asarray(prob.K)
    assert _rel(jax.jit(jax.jacfwd(through_K))(K), jax.jit(jax.jacfwd(plain_K))(K)) <= JACFWD_REL


def test_stereo_block_jacobian_matches_forward_mode():
    prob, y_mono, _ = _mono_setup()
    nb = prob.nb
    rig = np.array([0.01, -0.07, 0.02, -0.12, 0.003, 0.004])
    y = np.concatenate([y_mono[:nb], y_mono[:nb] * 1.01, rig, y_mono[nb:]])
    mask = np.ones(y.shape, bool)
    img_r = prob.img + 3.0
    args = as_jnp(
        y, mask, prob.obj, prob.img, img_r, prob.w, prob.w, prob.K, prob.dist, prob.s_valid,
        prob.layer_ratios, prob.K * np.array([1.02, 1.02, 1.0])[:, None], prob.dist, prob.s_valid, prob.layer_ratios,
    )  # fmt: skip

    def plain(y, args):
        y0, m, *rest = args
        y = jnp.where(m, y, y0)
        n = 2 * nb + 6
        poses = y[n:].reshape(-1, 6)
        r = _params._stereo_core(y[:n], poses, tuple(rest))
        return r.reshape(poses.shape[0], 2, -1).transpose(1, 0, 2).reshape(-1)

    yj = jnp.asarray(y)
    assert jnp.array_equal(jax.jit(_params.stereo_residuals)(yj, args), jax.jit(plain)(yj, args))
    J_block = jax.jit(jax.jacfwd(_params.stereo_residuals))(yj, args)
    assert _rel(J_block, jax.jit(jax.jacfwd(plain))(yj, args)) <= JACFWD_REL
