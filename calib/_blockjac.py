"""Exact Jacobians of calibration residuals that use their block structure.

A view's residuals depend on the shared parameters g (port blocks, rig) and on that view's own pose only. So
forward mode needs len(g) + 6 tangents, not len(g) + 6 V: one tangent moves pose component k of *every* view
at once, and each view's rows pick up the derivative with respect to its own pose (column compression, the
classical colouring of a block-arrow Jacobian). `blockwise` wraps a residual function with a custom JVP built
on that; Optimistix's linearisation and `jax.jacfwd` then materialise the full Jacobian from two small
einsums instead of one tangent pass per parameter (about 9x fewer passes for 20 views).
"""

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree


def blockwise(core):
    """core(g, poses (V, 6), args) -> residuals (V, S), g a pytree of G entries in all (the shared
    parameters). Returns the same function with a JVP that evaluates core's Jacobian with G + 6 tangents
    (g flattened in leaf order). Tangents of args are honoured too (plain forward mode), and skipped when
    symbolically zero, as they are inside the solver."""

    @jax.custom_jvp
    def f(g, poses, args):
        return core(g, poses, args)

    def jvp(primals, tangents):
        g, poses, args = primals
        tg, tp, targs = tangents

        g_flat, unravel = ravel_pytree(g)

        def shifted(g_, d6):
            return core(unravel(g_), poses + d6[None, :], args)

        # the value comes out of the same forward pass as the Jacobian (has_aux): a separate core() call
        # would put a second copy of the residual graph into every solver and Jacobian that uses this JVP
        value_twice = lambda g_, d6: (shifted(g_, d6),) * 2  # noqa: E731
        (jg, jp), out = jax.jacfwd(value_twice, argnums=(0, 1), has_aux=True)(
            g_flat, jnp.zeros(6, poses.dtype)
        )
        # jg (V, S, G), jp (V, S, 6)
        t_out = jnp.zeros_like(out)
        tg_flat = _flat_tangent(g, tg)
        if tg_flat is not None:
            t_out = t_out + jnp.einsum("vsg,g->vs", jg, tg_flat)
        if not isinstance(tp, SymbolicZero):
            t_out = t_out + jnp.einsum("vsk,vk->vs", jp, tp)
        t_out = t_out + _args_jvp(core, g, poses, args, targs)
        return out, t_out

    f.defjvp(jvp, symbolic_zeros=True)
    return f


def _is_zero(x):
    return isinstance(x, SymbolicZero)


def _flat_tangent(g, tg):
    """The tangent of the pytree g flattened like g (zeros for symbolically zero leaves); None if all are."""
    t_leaves = jax.tree_util.tree_leaves(tg, is_leaf=_is_zero)
    if all(_is_zero(t) for t in t_leaves):
        return None
    g_leaves = jax.tree_util.tree_leaves(g)
    parts = [jnp.zeros_like(p) if _is_zero(t) else t for p, t in zip(g_leaves, t_leaves, strict=True)]
    return ravel_pytree(parts)[0]


def _args_jvp(core, g, poses, args, targs):
    """Plain forward-mode term for the args tangents that are not symbolically zero (0 when none are)."""
    leaves, treedef = jax.tree_util.tree_flatten(args)
    t_leaves = jax.tree_util.tree_leaves(targs, is_leaf=_is_zero)
    live = [i for i, t in enumerate(t_leaves) if not _is_zero(t)]
    if not live:
        return 0.0

    def of_live(*vals):
        full = list(leaves)
        for i, v in zip(live, vals, strict=True):
            full[i] = v
        return core(g, poses, jax.tree_util.tree_unflatten(treedef, full))

    return jax.jvp(of_live, [leaves[i] for i in live], [t_leaves[i] for i in live])[1]
