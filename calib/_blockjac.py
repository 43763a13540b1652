"""Exact Jacobians of calibration residuals that use their block structure.

A view's residuals depend on the shared parameters g (port blocks, rig) and on that view's own pose only. So
forward mode needs len(g) + 6 tangents, not len(g) + 6 V: one tangent moves pose component k of *every* view
at once, and each view's rows pick up the derivative with respect to its own pose (column compression, the
classical colouring of a block-arrow Jacobian). `blockwise` wraps a residual function with a custom JVP built
on that; Optimistix's linearisation and `jax.jacfwd` then materialise the full Jacobian from two small
einsums instead of one tangent pass per parameter (about 9x fewer passes for 20 views).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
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


# ------------------------------------------------------------------------- the damped step, frame by frame


def compression_basis(n, n_frames):
    """(G + 6, n) tangents that read a block-arrow Jacobian whole: one per shared column (the first
    G = n - 6 n_frames), then one per pose component k moving that component of every frame's pose at once
    (a frame's rows depend on its own pose only, so each row sees its own frame's column)."""
    G = n - 6 * n_frames
    basis = np.zeros((G + 6, n))
    basis[:G, :G] = np.eye(G)
    basis[G:, G:] = np.tile(np.eye(6), n_frames)  # row k: component k of every frame's pose
    return basis


class FrameSchur(lx.AbstractLinearSolver):
    """Lineax solver for the damped Gauss-Newton step of a frame-structured least squares, by the Schur
    complement over the frames (as in bundle adjustment).

    The operator is the one Optimistix's Levenberg–Marquardt builds, y -> (J y, sqrt(lambda) y) (a plain J
    is taken too), on a flat parameter vector y = [G shared entries, then (V, 6) board poses row by row], and
    the residuals are (C, V, R): camera-major, frame v's rows in each camera's block, as `rig_residuals` and
    `_lens` lay them out. A pose moves only its own frame's rows, so J is read with G + 6 products (one per
    shared column, one per pose component for every frame at once: column compression) and the normal
    equations are per frame a pose block U_v (6, 6) and a coupling W_v (6, G), and one shared block (G, G).
    The step eliminates the poses: (G, G) and V (6, 6) Cholesky factors, work linear in V where the dense
    normal equations grow as V^2 to form and V^3 to solve.
    """

    n_frames: int = eqx.field(static=True)
    n_cameras: int = eqx.field(static=True)

    @staticmethod
    def _parts(out):
        return out if isinstance(out, tuple) else (out, None)

    def _by_frame(self, rows):
        """Rows (C V R, ...) -> (V, C R, ...): each frame's rows over all cameras."""
        V, C = self.n_frames, self.n_cameras
        r = rows.reshape((C, V, -1) + rows.shape[1:])
        return jnp.swapaxes(r, 0, 1).reshape((V, -1) + rows.shape[1:])

    def init(self, operator, options):
        del options
        n = operator.in_structure().shape[0]
        V = self.n_frames
        G = n - 6 * V
        basis = compression_basis(n, V)
        Jb, Db = self._parts(jax.vmap(operator.mv)(jnp.asarray(basis)))
        Jf = self._by_frame(Jb.T)  # (V, C R, G + 6)
        Jg, Jp = Jf[..., :G], Jf[..., G:]
        if Db is None:
            dg2, dp2 = jnp.zeros(G), jnp.zeros((V, 6))
        else:  # the damping rows: a diagonal, read off the same products
            dg2 = jnp.diagonal(Db[:G, :G]) ** 2
            dp2 = jnp.einsum("kvk->vk", Db[G:, G:].reshape(6, V, 6)) ** 2
        U = jnp.einsum("vrk,vrl->vkl", Jp, Jp) + jax.vmap(jnp.diag)(dp2)
        W = jnp.einsum("vrk,vrg->vkg", Jp, Jg)
        Lu = jnp.linalg.cholesky(U)
        UiW = jax.vmap(lambda L, B: jax.scipy.linalg.cho_solve((L, True), B))(Lu, W)
        S = jnp.einsum("vrg,vrh->gh", Jg, Jg) + jnp.diag(dg2) - jnp.einsum("vkg,vkh->gh", W, UiW)
        Ls = jnp.linalg.cholesky(S)
        return Jg, Jp, jnp.sqrt(dg2), jnp.sqrt(dp2), Lu, UiW, Ls

    def compute(self, state, vector, options):
        del options
        Jg, Jp, dg, dp, Lu, UiW, Ls = state
        res, z = self._parts(vector)
        rv = self._by_frame(res)  # (V, C R)
        gp = jnp.einsum("vrk,vr->vk", Jp, rv)
        gg = jnp.einsum("vrg,vr->g", Jg, rv)
        G = gg.shape[0]
        if z is not None:  # A^T b for b = (residual, z): the damping rows add D z
            gg = gg + dg * z[:G]
            gp = gp + dp * z[G:].reshape(-1, 6)
        Uig = jax.vmap(lambda L, b: jax.scipy.linalg.cho_solve((L, True), b))(Lu, gp)  # U_v^-1 g_v
        xg = jax.scipy.linalg.cho_solve((Ls, True), gg - jnp.einsum("vkg,vk->g", UiW, gp))
        xp = Uig - jnp.einsum("vkg,g->vk", UiW, xg)
        x = jnp.concatenate([xg, xp.reshape(-1)])
        ok = jnp.all(jnp.isfinite(x))
        return x, lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular), {}

    def transpose(self, state, options):
        raise NotImplementedError("FrameSchur solves the damped LM step only (nothing differentiates it)")

    def conj(self, state, options):
        raise NotImplementedError("FrameSchur solves the damped LM step only (nothing differentiates it)")

    def assume_full_rank(self):
        return True
