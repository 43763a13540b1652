"""The damped Gauss-Newton step of a bundle adjustment, with the scene points eliminated (Schur complement
over the 3x3 point blocks), as a lineax solver for Optimistix's Levenberg-Marquardt.

Flat parameters y = [G shared entries (ports, rig), (V, 6) frame poses, (P, 3) points]. Each residual row
depends on the shared entries, on its frame's pose and on its point only, so the Jacobian is read whole
with G + 9 products (column compression, as `_blockjac.FrameSchur` does for board poses): one tangent per
shared column, one per pose component moving that component of every frame at once, one per point
coordinate moving every point at once. The normal equations are

    [A  B] [x_a]   [g_a]        A: shared + poses (n_a = G + 6 V, block-arrow), C: (P, 3, 3) block diagonal,
    [B' C] [x_p] = [g_p],       B: (n_a, 3 P), each point's columns dense over the frames that see it,

and the step solves the reduced system S x_a = g_a - B C^-1 g_p with S = A - B C^-1 B' (dense Cholesky,
n_a x n_a), then x_p = C^-1 (g_p - B' x_a). B is held dense: n_a x 3 P floats (30 frames x 1,500 points:
7 MB; 100 frames: 22 MB), so this suits sequences up to a few hundred frames; work grows as n_a^2 P.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np


def scene_basis(n_shared, n_frames, n_points):
    """(G + 9, n) tangents that read the bundle adjustment's Jacobian whole (see the module docstring)."""
    G, V, P = n_shared, n_frames, n_points
    basis = np.zeros((G + 9, G + 6 * V + 3 * P))
    basis[:G, :G] = np.eye(G)
    basis[G : G + 6, G : G + 6 * V] = np.tile(np.eye(6), V)
    basis[G + 6 :, G + 6 * V :] = np.tile(np.eye(3), P)
    return basis


def _segment_outer(a, b, seg, n):
    """sum over observations i in segment s of a_i^T b_i, a (N, 2, ka) and b (N, 2, kb) an observation's two
    rows: (n, ka, kb)."""
    return jax.ops.segment_sum(jnp.einsum("nri,nrj->nij", a, b), seg, num_segments=n)


def pairs(Jc, frame, point):
    """The rows grouped by observation: Jc (rows, k) -> (rows / 2, 2, k), and each observation's frame and
    point (rows / 2,). Every observation (and every pair of prior rows) is two consecutive rows with one
    frame and one point, so the normal equations' sums run over half as many segments."""
    return Jc.reshape(-1, 2, Jc.shape[1]), frame[::2], point[::2]


def normal_system(Jc, frame, point, G, V, P, dg2, dp2, dx2):
    """The blocks of J^T J + D^2 from the compressed Jacobian Jc (rows, G + 9): A (n_a, n_a), B (n_a, 3 P) and
    the point blocks C (P, 3, 3); frame, point (rows,) each row's indices (in pairs: `pairs`); dg2 (G,),
    dp2 (V, 6), dx2 (P, 3) the squared damping diagonal."""
    J2, frame, point = pairs(Jc, frame, point)
    Jg, Jp, Jx = J2[..., :G], J2[..., G : G + 6], J2[..., G + 6 :]
    n_a = G + 6 * V
    A = jnp.zeros((n_a, n_a), Jc.dtype)
    Jg_rows = Jc[:, :G]
    A = A.at[:G, :G].set(Jg_rows.T @ Jg_rows + jnp.diag(dg2))
    Agp = _segment_outer(Jg, Jp, frame, V)  # (V, G, 6)
    Agp = jnp.transpose(Agp, (1, 0, 2)).reshape(G, 6 * V)
    A = A.at[:G, G:].set(Agp).at[G:, :G].set(Agp.T)
    U = _segment_outer(Jp, Jp, frame, V) + jax.vmap(jnp.diag)(dp2)  # (V, 6, 6)
    A = A.at[G:, G:].set(_block_diagonal(U))
    C = _segment_outer(Jx, Jx, point, P) + jax.vmap(jnp.diag)(dx2)
    Bg = jnp.transpose(_segment_outer(Jg, Jx, point, P), (1, 0, 2)).reshape(G, 3 * P)
    Bf = _segment_outer(Jp, Jx, frame * P + point, V * P).reshape(V, P, 6, 3)
    Bf = jnp.transpose(Bf, (0, 2, 1, 3)).reshape(6 * V, 3 * P)
    return A, jnp.concatenate([Bg, Bf]), C


def _block_diagonal(U):
    """(V, k, k) blocks -> the (V k, V k) block-diagonal matrix."""
    V, k, _ = U.shape
    eye = jnp.eye(V, dtype=U.dtype)
    return jnp.einsum("vw,vij->viwj", eye, U).reshape(V * k, V * k)


def reduce_points(A, B, C):
    """S = A - B C^-1 B' and the factors the step reuses: (S, Lc (P, 3, 3) Cholesky of C, B C^-1 (n_a, 3 P))."""
    n_a, P = A.shape[0], C.shape[0]
    Lc = jnp.linalg.cholesky(C)
    Ci = jax.vmap(lambda L: jax.scipy.linalg.cho_solve((L, True), jnp.eye(3, dtype=C.dtype)))(Lc)
    BCi = jnp.einsum("apk,pkl->apl", B.reshape(n_a, P, 3), Ci).reshape(n_a, 3 * P)
    return A - BCi @ B.T, Lc, BCi


class PointSchur(lx.AbstractLinearSolver):
    """Lineax solver for the damped step of `scene_residuals` (see the module docstring). The operator is the
    one Optimistix's Levenberg-Marquardt builds, y -> (J y, D y) (a plain J is taken too); frame and point give
    each residual row's frame and point index (traced, so one compiled solver serves every data set of a
    padded shape)."""

    frame: jax.Array
    point: jax.Array
    n_shared: int = eqx.field(static=True)
    n_frames: int = eqx.field(static=True)
    n_points: int = eqx.field(static=True)

    @staticmethod
    def _parts(out):
        return out if isinstance(out, tuple) else (out, None)

    def init(self, operator, options):
        del options
        G, V, P = self.n_shared, self.n_frames, self.n_points
        basis = jnp.asarray(scene_basis(G, V, P))
        Jb, Db = self._parts(jax.vmap(operator.mv)(basis))
        Jc = Jb.T
        if Db is None:
            dg2, dp2, dx2 = jnp.zeros(G), jnp.zeros((V, 6)), jnp.zeros((P, 3))
        else:  # the damping rows: a diagonal, read off the same products
            dg2 = jnp.diagonal(Db[:G, :G]) ** 2
            dp2 = jnp.einsum("kvk->vk", Db[G : G + 6, G : G + 6 * V].reshape(6, V, 6)) ** 2
            dx2 = jnp.einsum("kpk->pk", Db[G + 6 :, G + 6 * V :].reshape(3, P, 3)) ** 2
        A, B, C = normal_system(Jc, self.frame, self.point, G, V, P, dg2, dp2, dx2)
        S, Lc, BCi = reduce_points(A, B, C)
        Ls = jnp.linalg.cholesky(S)
        return Jc, jnp.sqrt(dg2), jnp.sqrt(dp2), jnp.sqrt(dx2), Lc, B, BCi, Ls

    def compute(self, state, vector, options):
        del options
        Jc, dg, dp, dx, Lc, B, BCi, Ls = state
        G, V, P = self.n_shared, self.n_frames, self.n_points
        res, z = self._parts(vector)
        J2, frame, point = pairs(Jc, self.frame, self.point)
        r2 = res.reshape(-1, 2)
        gg = Jc[:, :G].T @ res
        gp = jax.ops.segment_sum(jnp.einsum("nrk,nr->nk", J2[..., G : G + 6], r2), frame, num_segments=V)
        gx = jax.ops.segment_sum(jnp.einsum("nrk,nr->nk", J2[..., G + 6 :], r2), point, num_segments=P)
        if z is not None:  # A^T b for b = (residual, z): the damping rows add D z
            gg = gg + dg * z[:G]
            gp = gp + dp * z[G : G + 6 * V].reshape(V, 6)
            gx = gx + dx * z[G + 6 * V :].reshape(P, 3)
        ga = jnp.concatenate([gg, gp.reshape(-1)])
        xa = jax.scipy.linalg.cho_solve((Ls, True), ga - BCi @ gx.reshape(-1))
        rx = gx - (B.T @ xa).reshape(P, 3)
        xx = jax.vmap(lambda L, b: jax.scipy.linalg.cho_solve((L, True), b))(Lc, rx)
        x = jnp.concatenate([xa, xx.reshape(-1)])
        ok = jnp.all(jnp.isfinite(x))
        return x, lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular), {}

    def transpose(self, state, options):
        raise NotImplementedError("PointSchur solves the damped LM step only (nothing differentiates it)")

    def conj(self, state, options):
        raise NotImplementedError("PointSchur solves the damped LM step only (nothing differentiates it)")

    def assume_full_rank(self):
        return True
