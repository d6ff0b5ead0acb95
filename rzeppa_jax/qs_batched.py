"""The quasi-static sweep of a whole batch of joints with the batch inside the loops.

``quasistatic._sweep`` solves one joint: optimistix root finds (a trust region from the ideal
kinematics, then Newton along a continuation) inside a scan over the angles, vmapped over
chains, and Monte Carlo vmaps that again over its samples.  Every vmap of a while loop makes
JAX re-trace and re-batch the loop's body (a fixed point over which carried values are
batched), and optimistix's loops carry a lot: tracing that program took 62 s of the Monte
Carlo chunk's 80-150 s of compile (measured), and a persistent compilation cache cannot keep
a trace.

Here the loops are written once, over the batch: one scan over the angles of a chain, and in
each step one while loop whose body evaluates the residual and its Jacobian for every joint
and chain at once (``jax.vmap`` of loop-free functions only, which is cheap to trace) and
takes a damped-Newton step per joint.  The same loop serves the start (from the ideal
kinematics, where a Hertz spring's stiffness vanishes and plain Newton may diverge:
Levenberg-Marquardt directions, mu0 = ``START_DAMPING``, with backtracking) and the
continuation (from the first-order predictor z + z' dtheta: plain Newton, every finite step
taken, as the per-joint engine iterates; see ``_solve_angle`` for why).  Where plain Newton
fails along the continuation (it may, where a ball unloads and the path turns sharply), that
chain of that joint tries again from its last root in half the angle step, down to
2^-``MAX_HALVINGS`` of it, growing the step again after each success: measured on 160 joints
of the inclination population (15 deg), failures before the fallback 6 -> 2.  The lanes
(joint, chain) of a batch iterate in lockstep (a lane that has converged is held) while more
than a quarter of them run, and the slow ones left then in a compacted batch of that quarter
(``_solve_angle``); each joint reports whether every angle converged.

The equations are the package's own (``quasistatic.residual``): the same roots as the
per-joint engine, to its tolerance.  z' comes from the implicit function theorem with the
Jacobian of the last iterate, as there.  Each pass's G and G_z come from the settings
(``QuasiStaticSettings._value_and_state_jacobian``: per-ball derivatives where the contact
model has them, else ``jax.jacfwd`` of the residual), at a fixed angle: the kinematic
reference is computed once per solve, and G_theta once at its last iterate.  The revolution
built on this continuation (each chain's start, and its check; the sweep) is ``qs_sweep``'s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .kinematics import TWIST, Model
from .state import STATE_SCALE

# Levenberg-Marquardt damping at the first pass, relative to diag(J^T J) (Marquardt's
# scaling): a cautious start from the ideal kinematics, Newton's step along the continuation
START_DAMPING = 1e-3
NEWTON_DAMPING = 1e-12
# the damping once no length down to MIN_LENGTH lowers |G| (from Newton's 1e-12, growing
# by 4x alone would take some 20 such rounds to damp anything)
REJECT_DAMPING = 1e-4
# Along the continuation every pass is plain Newton (see _solve_angle): measured on 160-joint
# populations, 15 deg, failures before the fallback, flatness / inclination: 3 / 5 with plain
# Newton throughout, 5 / - with backtracking after 16 plain passes, and 19 of 400 flatness
# joints with gain-ratio Levenberg-Marquardt steps from the first.
# the backtracking: the shortest fraction of a step tried, and Armijo's sufficient decrease
MIN_LENGTH = 0.1
# a failed continuation step is tried again in halves, down to 2^-MAX_HALVINGS of it
MAX_HALVINGS = 4
ARMIJO = 1e-4
# Newton's iteration also ends where the error bound of a contraction falls below this
# fraction of the tolerance (``_solve_angle``)
CONTRACTION = 0.1
# the lanes of a batch iterate together while more than this fraction of them still run,
# the rest gathered into a batch that small (``_solve_angle``)
COMPACT = 0.25
# and the few slowest of those (a ball unloading: Newton converges slowly where a spring's
# stiffness vanishes, 10-75 passes) in a batch smaller still (measured: 1.35x on the
# inclination population, 1.05x on the paper's tolerances; docs/performance.md)
NARROW = 1.0 / 32.0


def value_and_jacobian(residual, z, theta, model):
    """G(z), G_z and G_theta for one joint at one angle, in one forward-mode pass (the
    angle one more tangent: the path rate z' needs G_theta at the root, and one copy of the
    residual's code in the program compiles faster than two)."""
    n = z.shape[-1]

    def g(x):
        val = residual(x[:n], x[n], model)
        return val, val

    jac, val = jax.jacfwd(g, has_aux=True)(jnp.concatenate([z, theta[None]]))
    return val, jac


def value_and_state_jacobian(residual, z, theta, model, kin):
    """G(z) and G_z of ``residual`` (differentiated whole, ``jax.jacfwd``) for one joint at a
    fixed angle, the kinematic reference ``kin`` at that angle given."""

    def g(x):
        val = residual(x, theta, model, kin=kin)
        return val, val

    return jax.jacfwd(g, has_aux=True)(z)[::-1]


def normal_equations(g, jac, mu):
    """Levenberg-Marquardt's system (J^T J + mu D, J^T G) over the leading (lane) axes, D =
    diag(J^T J) (Marquardt's scaling) floored at 1e-12 of its largest entry: positive
    definite for any finite J and mu > 0, so ``spd_solve`` applies."""
    jt = jnp.swapaxes(jac, -1, -2)
    a = jt @ jac
    grad = jnp.einsum("...ij,...j->...i", jt, g)
    diag = jnp.diagonal(a, axis1=-2, axis2=-1)
    scale = diag + 1e-12 * jnp.max(diag, axis=-1, keepdims=True) + 1e-300
    return a + (mu[..., None] * scale)[..., None] * jnp.eye(a.shape[-1]), grad


def spd_solve(a, b):
    """x = a^-1 b for symmetric positive definite a (..., n, n) and b (..., n), by Cholesky's
    factorisation written out over the n columns (n static), every operation vectorised over
    the leading axes: at 128 lanes of 15 x 15 measured 0.12-0.19 ms against 0.26-0.37 ms for
    ``jnp.linalg.solve`` (LAPACK's LU, one call per matrix).  No pivoting: a positive definite
    matrix needs none (Cholesky is backward stable on it)."""
    n = a.shape[-1]
    low = [[None] * n for _ in range(n)]  # the strict lower triangle (the diagonal is 1 / inv)
    inv = [None] * n
    for j in range(n):
        d = a[..., j, j] - sum(low[j][k] ** 2 for k in range(j))
        inv[j] = 1.0 / jnp.sqrt(d)
        for i in range(j + 1, n):
            low[i][j] = (a[..., i, j] - sum(low[i][k] * low[j][k] for k in range(j))) * inv[j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[..., i] - sum(low[i][k] * y[k] for k in range(i))) * inv[i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) * inv[i]
    return jnp.stack(x, axis=-1)


def pivoted_solve(a, b):
    """x = a^-1 b for a general a (..., n, n) and b (..., n), by Gaussian elimination with
    partial pivoting (LAPACK getrf's algorithm, unblocked) written out over the n columns, every
    operation vectorised over the leading axes.  Not LAPACK: jaxlib 0.10.2's batched LAPACK
    kernels split a batch over the thread pool they run on and wait for it, so two of them at
    the same time (two chunks run by two threads) deadlock (experiments/lapack_deadlock.py);
    the sweep has none, so that chunks can run side by side."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    for j in range(n):
        p = j + jnp.argmax(jnp.abs(a[..., j:, j]), axis=-1)
        perm = jnp.where(rows == j, p[..., None], jnp.where(rows == p[..., None], j, rows))
        a = jnp.take_along_axis(a, perm[..., :, None], axis=-2)
        b = jnp.take_along_axis(b, perm, axis=-1)
        f = a[..., j + 1:, j] / a[..., j, j][..., None]
        a = a.at[..., j + 1:, :].add(-f[..., :, None] * a[..., j, None, :])
        b = b.at[..., j + 1:].add(-f * b[..., j, None])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (b[..., i] - sum(a[..., i, k] * x[k] for k in range(i + 1, n))) / a[..., i, i]
    return jnp.stack(x, axis=-1)


def _over_batch(fn):
    """fn(z, theta, model) of one joint and angle -> over joints (axis 0: z, theta, model)
    and chains (axis 1: z, theta): every lane (joint, chain) at its own angle."""
    over_chains = jax.vmap(fn, in_axes=(0, 0, None))
    return jax.vmap(over_chains, in_axes=(0, 0, 0))


class _PassState(NamedTuple):
    """Newton's state per lane, over any leading lane axes: the iterate, G and G_z there,
    the damping, the step length to try, converged, the passes run, the last full step's
    size in tolerances (inf after any other)."""

    z: jax.Array
    g: jax.Array
    jac: jax.Array
    mu: jax.Array
    length: jax.Array
    done: jax.Array
    lane: jax.Array
    last: jax.Array


def _live(s, max_steps):
    """The lanes of a pass state still iterating: not converged, passes left."""
    return ~s.done & (s.lane <= max_steps)


def _pass(evaluate, plain, max_steps, rtol, atol, solve=spd_solve, cap=None):
    """One Newton pass of ``_solve_angle`` over a state's lanes (any leading shape), G and
    G_z from ``evaluate``, the normal equations by ``solve``, steps shortened to at most
    ``cap`` in any coordinate (``SolverHints.max_newton_step``); lanes not live are held."""
    def newton_pass(s):
        z, g, jac, mu, length, done, lane, last = s
        running = _live(s, max_steps)
        primed = lane > 0  # a lane's first pass is no step
        step = -solve(*normal_equations(g, jac, mu))
        if cap is not None:
            step = step * jnp.minimum(1.0, cap / jnp.max(jnp.abs(step), axis=-1, keepdims=True))
        step = jnp.where(primed[..., None], step, 0.0)
        zt = z + length[..., None] * step
        gt, jact = evaluate(zt)
        finite = jnp.all(jnp.isfinite(gt), axis=-1) & jnp.all(jnp.isfinite(zt), axis=-1)
        armijo = (jnp.sum(gt**2, axis=-1)
                  <= (1.0 - ARMIJO * length) * jnp.sum(g**2, axis=-1))
        accept = (finite & (armijo | plain) & running) | (~primed & running)
        # Newton's test (optimistix's Cauchy termination): a small step and a small
        # change of the residual; a proposed full step already below tolerance ends it
        # too (at the round-off floor of G no step lowers it).  Or, after two full
        # steps, the error bound of a contraction (Hairer and Wanner's test for the
        # simplified Newton iteration of implicit Runge-Kutta methods): the last step
        # shrank the one before by rate < 1/2, so what remains of the error is at most
        # rate / (1 - rate) of it; below CONTRACTION of the tolerance, and G itself
        # below atol, the iterate is the root: quadratic convergence put the step after
        # a step of size tol near tol^2, a pass that only confirmed it
        size_z = jnp.max(jnp.abs(step) / (atol + rtol * jnp.abs(z)), axis=-1)
        small_g = jnp.max(jnp.abs(gt - g) / (atol + rtol * jnp.abs(g)), axis=-1) < 1
        full = accept & (length == 1.0) & primed
        rate = size_z / last
        contracted = (full & (rate < 0.5) & (rate / (1.0 - rate) * size_z < CONTRACTION)
                      & (jnp.max(jnp.abs(gt), axis=-1) < atol))
        converged = (primed & running
                     & (((size_z < 1) & ((accept & small_g) | ~accept)) | contracted))
        keep = lambda new, old: jnp.where(  # noqa: E731
            accept.reshape(accept.shape + (1,) * (new.ndim - accept.ndim)), new, old)
        held = ~primed | ~running
        shorter = length / 2.0
        give_up = ~accept & (shorter < MIN_LENGTH)
        mu = jnp.where(held, mu, jnp.where(
            full, mu / 3.0, jnp.where(give_up, jnp.maximum(4.0 * mu, REJECT_DAMPING), mu)))
        length = jnp.where(held | accept | give_up, 1.0, shorter)
        last = jnp.where(full, size_z, jnp.where(running & primed, jnp.inf, last))
        return _PassState(keep(zt, z), keep(gt, g), keep(jact, jac), mu, length,
                          done | converged, lane + running.astype(jnp.int32), last)
    return newton_pass


def _rounds(evaluate, lanes, st_f, sizes, plain, max_steps, rtol, atol, cap=None):
    """The live lanes of a flat pass state ``st_f`` (lanes, ...), ``sizes[0]`` at a time (the
    live ones first, the batch filled with held lanes), each batch iterated until at most
    ``sizes[1]`` of its lanes run (none, at the last size), those then iterated the same way
    at the next size, and put back; G and G_z from ``evaluate(zt, *lane inputs)`` with the
    per-lane inputs ``lanes`` (a pytree, leading axis the lanes).  Returns the state and the
    passes run at each size."""
    small, rest = sizes[0], sizes[1:]
    stop = rest[0] if rest else 0

    def round_(c):
        st_f, passes = c
        pick = jnp.argsort(~_live(st_f, max_steps), stable=True)[:small]
        args = jax.tree.map(lambda x: x[pick], lanes)
        # the normal equations by the sweep's pivoted_solve, not a second written-out Cholesky
        # (which cost 1.5-2 s of compile, 2026-12-22) nor LAPACK (no LAPACK in the sweep)
        one_pass = _pass(lambda zt: evaluate(zt, *args), plain, max_steps, rtol, atol,
                         pivoted_solve, cap)
        sub, k = jax.lax.while_loop(lambda c: jnp.sum(_live(c[0], max_steps)) > stop,
                                    lambda c: (one_pass(c[0]), c[1] + 1),
                                    (jax.tree.map(lambda x: x[pick], st_f),
                                     jnp.zeros((), jnp.int32)))
        ks = (k,)
        if rest:
            sub, more = _rounds(evaluate, args, sub, rest, plain, max_steps, rtol, atol, cap)
            ks = ks + more
        return (jax.tree.map(lambda x, y: x.at[pick].set(y), st_f, sub),
                tuple(p + q for p, q in zip(passes, ks)))

    return jax.lax.while_loop(lambda c: jnp.any(_live(c[0], max_steps)), round_,
                              (st_f, (jnp.zeros((), jnp.int32),) * len(sizes)))


def _compacted(settings, models, theta, data, state, sizes, plain, max_steps, rtol, atol):
    """``_solve_angle``'s second phase: the lanes of ``state`` (joints, chains, ...) still
    live, in batches of ``sizes`` (``_rounds``); returns the state and the passes run at
    each size."""
    shape = state.z.shape[:2]
    size = shape[0] * shape[1]
    flat = lambda x: x.reshape((size,) + x.shape[2:])  # noqa: E731
    # each lane's joint index, its model gathered for the lanes a round picks only
    lanes = (flat(theta), jnp.arange(size) // shape[1], jax.tree.map(flat, data))
    per_lane = jax.vmap(settings._value_and_state_jacobian, in_axes=(0, 0, 0, 0))

    def evaluate(zt, th, joint, d):
        return per_lane(zt, th, jax.tree.map(lambda x: x[joint], models), d)
    st_f, passes = _rounds(evaluate, lanes, jax.tree.map(flat, state), sizes, plain,
                           max_steps, rtol, atol, models.contact.hints.max_newton_step)
    return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), st_f), passes


def _solve_angle(settings, models, theta, z, mu0, plain, active, max_steps, rtol, atol):
    """Damped Newton (Levenberg-Marquardt direction, backtracking) from z (joints, chains, n)
    at each lane's angle theta (joints, chains), the lanes where ``active`` is false held as
    converged; returns (z, [G_z | G_theta], converged, passes, lane passes) (each lane's
    first pass only evaluates G and its Jacobian at z; passes: (the batch's full-width
    passes, the two compacted batches' passes, below); lane passes: each lane's own, those
    it ran before it converged, (joints, chains); a lane runs at most ``max_steps`` + 1 passes).

    Each pass solves (J^T J + mu D) d = -J^T G (D = diag J^T J; mu ~ 0 is Newton's step) and
    evaluates G and its Jacobian at z + length d: accepted if Armijo's test holds (|G|^2
    lowered by 1e-4 length of itself), else the next pass tries half the length, and after
    ``MIN_LENGTH`` the damping grows instead.  mu shrinks after a full step.  With ``plain``
    every finite step is accepted: plain Newton, as the per-joint engine
    iterates along the continuation, which crosses the shallow false minima of |G|^2 that a
    ball-cage spring near zero load leaves (its stiffness goes as the square root of the
    deflection: a damped search stalled in one 0.4 urad from the root at |G| = 1e-4 N m,
    measured); the damped search is the start's, from the ideal kinematics.  One evaluation
    of G and G_z per pass (``settings._value_and_state_jacobian``), the only copy of the
    residual's code in the loop; what does not depend on z (``settings._angle_data``: the
    kinematic reference, the per-ball constants) is computed once before it, and G_theta
    once after it, at the last iterate (``settings._angle_rate``).

    The lanes iterate together while more than ``COMPACT`` of them (a fraction) still run;
    then the ones left are gathered into a batch that small and iterated there while more
    than ``NARROW`` of the whole batch run, and the last few in a batch of that many, until
    each converges or spends its passes (more rounds if more were left), so that the few
    slow lanes of a batch (where a ball unloads) no longer hold every lane's arithmetic."""
    data = jax.vmap(jax.vmap(settings._angle_data, in_axes=(None, 0)))(models, theta)
    shape, n = z.shape[:2], z.shape[-1]
    sizes = compact_sizes(shape[0] * shape[1])
    small = sizes[0]
    state = _PassState(z, jnp.zeros_like(z), jnp.broadcast_to(jnp.eye(n), shape + (n, n)),
                       jnp.full(shape, mu0), jnp.ones(shape), ~active,
                       jnp.zeros(shape, jnp.int32), jnp.full(shape, jnp.inf))

    evaluate = jax.vmap(jax.vmap(settings._value_and_state_jacobian, in_axes=(0, 0, None, 0)))
    one_pass = _pass(lambda zt: evaluate(zt, theta, models, data), plain, max_steps, rtol, atol,
                     cap=models.contact.hints.max_newton_step)
    state, full_passes = jax.lax.while_loop(  # the whole batch while many lanes run
        lambda c: jnp.sum(_live(c[0], max_steps)) > small, lambda c: (one_pass(c[0]), c[1] + 1),
        (state, jnp.zeros((), jnp.int32)))
    state, compact_passes = _compacted(settings, models, theta, data, state, sizes, plain,
                                       max_steps, rtol, atol)
    g_theta = _over_batch(settings._angle_rate)(state.z, theta, models)
    return (state.z, jnp.concatenate([state.jac, g_theta[..., None]], axis=-1), state.done,
            (full_passes,) + compact_passes, state.lane)


class Passes(NamedTuple):
    """Newton passes of a sweep at each step of its chains (one pass: G and G_z of every
    lane it holds, then a linear solve per lane), with its halved retries.  ``lockstep``
    (n / chains,): the passes over the whole batch (every lane computed, the converged ones
    held); ``compact`` and ``narrow`` (n / chains,): the passes over the compacted batches
    of ``compact_sizes(joints * chains)`` lanes (``_solve_angle``); ``lanes`` (n / chains,
    joints, chains): the passes each lane ran before it converged.  The lanes computed,
    ``lockstep.sum() * joints * chains + compact.sum() * sizes[0] + narrow.sum() *
    sizes[1]``, over ``lanes.sum()`` is the work the batch spends on lanes that wait
    (``experiments/flops.py``)."""

    lockstep: jax.Array
    compact: jax.Array
    narrow: jax.Array
    lanes: jax.Array


def compact_size(lanes: int) -> int:
    """The compacted batch's lanes, for a batch of ``lanes`` (``_solve_angle``)."""
    return max(1, int(COMPACT * lanes))


def compact_sizes(lanes: int) -> tuple[int, int]:
    """The two compacted batches' lanes, for a batch of ``lanes`` (``_solve_angle``)."""
    return compact_size(lanes), max(1, int(NARROW * lanes))


def angles(settings):
    """The sweep's input angles, (chains, n / chains): chain c runs over consecutive ones."""
    n, c = settings.samples_per_revolution, settings.chains
    return (2.0 * math.pi / n) * jnp.arange(n).reshape(c, n // c)


def _continue(models: Model, settings, atol, theta, dtheta, z, v, start=True,
              roots: bool = False, path: bool = False, active=None):
    """The continuation of ``qs_sweep.sweep`` over lanes (joints, chains): lane (i, c)
    through the angles ``theta[..., c, :]`` (shape (chains, steps) shared by the joints, or (joints,
    chains, steps)), equally spaced by ``dtheta``, from z (joints, chains, 15) with the path
    rate v there.  ``start`` (a bool, traced or not): z is a start guess at the first angle,
    solved there by the damped search (``START_DAMPING``, the start's budget); else z is
    already the root at the first angle and v its path rate, and the first step confirms it
    (``qs_extrema``).  Returns whether each lane converged at every angle (joints, chains)
    and the scan's outputs at each angle: (r, ``Passes``) (+ (z, [G_z | G_theta]) with
    ``roots``, + (z, z') with ``path``), and last, whether each lane has converged at every
    angle up to that one.  ``active`` (joints, chains), if given: the lanes to run; the
    others are held where they start (no pass computes them once the compacted batch holds
    the live lanes)."""
    hints = models.contact.hints
    # the start's budget: the per-joint engine's trust region and Newton together
    first_steps = settings.max_steps * (hints.trust_region_steps + 1)
    lanes = z.shape[:2]

    def step(carry, j):
        z, v, ok = carry
        first = (j == 0) & start
        mu0 = jnp.where(first, START_DAMPING, NEWTON_DAMPING)
        cap = jnp.where(first, first_steps, settings.max_steps)
        # the interval from the last angle to this one (none at the start); a lane whose
        # solve fails tries again from its last root in half the step, down to 2^-MAX_HALVINGS
        # of it, and grows the step again after a success
        theta0 = theta[..., jnp.maximum(j - 1, 0)]
        span = jnp.where(j == 0, 0.0, dtheta)
        top = jnp.where(first, 0, MAX_HALVINGS)

        def sub_cond(s):
            return jnp.any(s[2] < 1.0)

        def sub_body(s):
            z, v, pos, level, ok, its, lane_its = s[:7]
            active = pos < 1.0
            target = jnp.minimum(pos + 0.5 ** level, 1.0)
            # the first-order predictor (v = 0 at the start); a second-order one, z'' from
            # the last two rates, overshot where a ball unloads (measured: lockstep 14-16
            # iterations at a third of the steps, against 7)
            guess = z + v * ((target - pos) * span)[..., None]
            # the grid angle itself at the end of the interval (not theta0 + span: round-off)
            at = jnp.where(target == 1.0, theta[..., j], theta0 + target * span)
            # a retry's budget is a quarter of the step's: it starts from a root, half as far;
            # a lane that cannot converge holds the compacted batch meanwhile
            fresh = jnp.any(active & (level == 0))
            budget = jnp.where(fresh, cap, max(settings.max_steps // 4, 2))
            z1, jac, done, it, lane = _solve_angle(settings, models, at, guess, mu0, ~first,
                                                   active, budget, settings.rtol, atol)
            v1 = -pivoted_solve(jac[..., :-1], jac[..., -1])
            good = active & done & jnp.all(jnp.isfinite(v1), axis=-1)
            give_up = active & ~good & (level >= top)
            moved = good | give_up  # a lane that gives up ends the interval, flagged
            out = (jnp.where(moved[..., None], z1, z), jnp.where(moved[..., None], v1, v),
                   jnp.where(good, target, jnp.where(give_up, 1.0, pos)),
                   jnp.where(good, jnp.maximum(level - 1, 0), level + (active & ~good)),
                   ok & ~give_up, tuple(a + b for a, b in zip(its, it)), lane_its + lane)
            if roots:  # the Jacobian at the root, for the gradient (rates_at_roots)
                out = out + (jnp.where(moved[..., None, None], jac, s[7]),)
            return out

        pos = jnp.zeros(lanes) if active is None else jnp.where(active, 0.0, 1.0)
        init = (z, v, pos, jnp.zeros(lanes, jnp.int32), ok,
                (jnp.zeros((), jnp.int32),) * 3, jnp.zeros(lanes, jnp.int32))
        if roots:
            init = init + (jnp.zeros(z.shape + (z.shape[-1] + 1,)),)
        s = jax.lax.while_loop(sub_cond, sub_body, init)
        z1, v1, ok = s[0], s[1], s[4]
        out = (STATE_SCALE * v1[..., TWIST], Passes(*s[5], s[6]))
        if roots:
            out = out + (z1, s[7])
        elif path:
            out = out + (z1, v1)
        return (z1, v1, ok), out + (ok,)

    init = (z, v, jnp.ones(lanes, bool))
    (_, _, ok), out = jax.lax.scan(step, init, jnp.arange(theta.shape[-1]))
    return ok, out


def _angle_order(x):
    """A scan output (angles per chain, joints, chains, ...) -> (joints, n, ...) in the order
    of the angles (``angles``: chain-major)."""
    x = jnp.moveaxis(x, 0, 2)
    return x.reshape(x.shape[:1] + (x.shape[1] * x.shape[2],) + x.shape[3:])
