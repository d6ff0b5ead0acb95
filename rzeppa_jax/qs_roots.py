"""The irregularity of a joint at the batched sweep's roots, differentiable with respect to
the joint by the implicit function theorem (the allocation's gradient, issue 18): the roots z
and [G_z | G_theta] there come from ``qs_sweep.sweep(..., roots=True)``, forward only, and
these functions rebuild r from them with the roots' dependence on the errors held by
stop-gradients, so that reverse mode sees one Jacobian-vector product of the residual and two
linear solves per angle, no solver loop.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx

from .kinematics import TWIST, Model
from .qs_batched import pivoted_solve, value_and_jacobian
from .state import STATE_SCALE


class WrittenOutLU(lx.AbstractLinearSolver):
    """lineax's LU with ``qs_batched.pivoted_solve``'s written-out elimination instead of
    LAPACK's (whose kernels deadlock two at a time in jaxlib 0.10.2), for optimistix's solvers
    in a program whose chunks run side by side (``qs_sweep.nominal_starts``).  Square,
    nonsingular matrices of one array in and out (the quasi-static Jacobian)."""

    def init(self, operator, options):
        del options
        return operator.as_matrix()

    def compute(self, state, vector, options):
        del options
        return pivoted_solve(state, vector), lx.RESULTS.successful, {}

    def transpose(self, state, options):
        return state.T, options

    def conj(self, state, options):
        return state.conj(), options

    def assume_full_rank(self):
        return True


def pivoted_factor(a):
    """``qs_batched.pivoted_solve``'s elimination of a (..., n, n) alone, for right-hand sides
    that come one after another: (the factors, U above the diagonal and the multipliers below
    it, and each column's row permutation), for ``pivoted_lu_solve``."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    perms = []
    for j in range(n):
        p = j + jnp.argmax(jnp.abs(a[..., j:, j]), axis=-1)
        perm = jnp.where(rows == j, p[..., None], jnp.where(rows == p[..., None], j, rows))
        a = jnp.take_along_axis(a, perm[..., :, None], axis=-2)
        f = a[..., j + 1:, j] / a[..., j, j][..., None]
        a = a.at[..., j + 1:, j + 1:].add(-f[..., :, None] * a[..., j, None, j + 1:])
        a = a.at[..., j + 1:, j].set(f)
        perms.append(perm)
    return a, perms


def pivoted_lu_solve(factors, b):
    """x = a^-1 b (b (..., n)) from ``pivoted_factor(a)``: P a = L U (LAPACK's getrs: every
    row exchange first, since a later exchange also moved the earlier multipliers), then the
    two triangular solves."""
    lu, perms = factors
    n = lu.shape[-1]
    for perm in perms:
        b = jnp.take_along_axis(b, perm, axis=-1)
    y = [None] * n
    for i in range(n):
        y[i] = b[..., i] - sum(lu[..., i, k] * y[k] for k in range(i))
    b = jnp.stack(y, axis=-1)
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (b[..., i] - sum(lu[..., i, k] * x[k] for k in range(i + 1, n))) / lu[..., i, i]
    return jnp.stack(x, axis=-1)


def rates_at_roots(residual, model: Model, theta, z, jac):
    """The irregularity of one joint at its roots z (n, 15) at the angles theta (n,), with
    [G_z | G_theta] there (n, 15, 16) (``sweep(..., roots=True)``), differentiable with
    respect to ``model`` by the implicit function theorem and free of loops: the gradient
    program differentiates no solver.

    The value is the path rate's twist, r = s e^T v with v = -G_z^{-1} G_theta from the
    Jacobian given.  Its derivative: v solves H = G_z v + G_theta = 0, so dv = -G_z^{-1} dH
    (v held in H) and dr = -s lambda^T dH, lambda = G_z^{-T} e, where dH carries the model's
    own change and the root's, dz = -G_z^{-1} G_p dp.  Both come from one expression whose
    value is r and whose first derivative is exactly that: the root moved by the tangent of
    one Newton correction, z1 = z - G_z^{-1} (G - G held), H at z1 as one Jacobian-vector
    product of the residual along (v, 1), and r = s e^T (v - G_z^{-1} (H - H held)).  The
    reverse pass then costs one such product's and one residual's, against a dense
    Jacobian's 16 tangents before (measured in ``experiments/alloc_gradient.py``)."""
    def one(th, z0, j0):
        z0, j0 = jax.lax.stop_gradient((z0, j0))
        gz = j0[:, :-1]
        g = residual(z0, th, model)
        # the solves by the sweep's written-out elimination, not LAPACK: jaxlib 0.10.2's
        # batched LAPACK kernels wait on the thread pool they run on, and two at the same
        # time deadlock it (experiments/lapack_deadlock.py), so a program without them can
        # run two chunks side by side (distributed.chunk_threads)
        lu = pivoted_factor(gz)  # once: G_z is held
        v = -pivoted_lu_solve(lu, j0[:, -1])
        dz = pivoted_lu_solve(lu, g - jax.lax.stop_gradient(g))
        _, h = jax.jvp(lambda zz, tt: residual(zz, tt, model), (z0 - dz, th),
                       (v, jnp.ones_like(th)))
        dv = pivoted_lu_solve(lu, h - jax.lax.stop_gradient(h))
        return STATE_SCALE * (v[TWIST] - dv[TWIST])

    return jax.vmap(one)(theta, z, jac)


def rates_at_roots_dense(residual, model: Model, theta, z, jac):
    """``rates_at_roots`` as it was before 2026-12-22 (``QuasiStaticSettings.gradient`` =
    "dense", kept for the same-run comparison of ``experiments/bench_montecarlo.py``): the
    same value and first derivative, the rate evaluated from a dense [G_z | G_theta]
    (``value_and_jacobian``, 16 tangents) at the root moved by the tangent of one Newton
    correction, so that the reverse pass differentiates the whole Jacobian."""
    def one(th, z0, j0):
        z0, j0 = jax.lax.stop_gradient((z0, j0))
        g = residual(z0, th, model)
        z1 = z0 - jnp.linalg.solve(j0[:, :-1], g - jax.lax.stop_gradient(g))
        _, jac1 = value_and_jacobian(residual, z1, th, model)
        v = -jnp.linalg.solve(jac1[:, :-1], jac1[:, -1])
        return STATE_SCALE * v[TWIST]

    return jax.vmap(one)(theta, z, jac)
