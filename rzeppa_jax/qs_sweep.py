"""One revolution of a batch of joints: each chain's start, the continuation over its angles
(``qs_batched._continue``), and the check of each chain's start against the chain before it.

The sweep runs its chains side by side, each from its own start at its first angle.  Where a
joint has more than one equilibrium at an angle (the clearance model: a ball loose in its
play), a start searched from the ideal kinematics may land on another equilibrium than the one
the joint reaches turning through the angles before it.  Measured (2026-12-24, a fresh joint
of the clearance allocation, P99 <= 0.1 % at 15 deg): a chain start at 270 deg read r =
16.7 % (the per-joint engine, at 128 and at 1,024 angles, a chain start in both) and 3.2 %
(the batched engine), where one chain turning through the whole revolution reads 0.08 %
(``tests/test_clearance.py``).  So, where the contact model asks
(``SolverHints.check_chain_starts``), each chain is continued one angle further, to the next
chain's first (the last chain to 2 pi, the first chain's start: the relative state is
periodic), and a chain whose start differs from the chain before it continued there (in the
twist or in r, past ``CHECK_TWIST`` or ``CHECK_RATE``), or whose start did not converge, is
run again from that continued root; as many rounds as the check finds such a chain, up to
``chains`` (a wrong equilibrium may hold several chains in a row: each round moves the
continued one on by at least one chain).  A joint whose chains still disagree is flagged (not
converged).  The rounds and the refinement of the extrema (``qs_extrema``) are one loop around
one copy of the continuation: compile is most of a chunk program's cost.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optimistix as optx

from .kinematics import TWIST, Model, make_model
from .qs_batched import Passes, _angle_order, _continue, angles, pivoted_solve
from .state import start_guess

# Two roots of one equilibrium differ by Newton's tolerance (atol + rtol |z|: at most 1e-5
# state units at |z| = 1e5, and a converged step leaves far less); two equilibria of a joint
# differ by elastic deflections of order 1..1e3 units: a twist 1e-3 units (1e-9 rad) apart is
# another equilibrium.  r = s z'_twist, z' from the Jacobian at the root: the same root gives
# the same r to round-off (~1e-12 relative, ~1e-15 absolute); 1e-9 is a millionth of the
# 0.1 % targets the tool allocates for.
CHECK_TWIST = 1e-3
CHECK_RATE = 1e-9
# the loop's phases
_SWEEP, _REPAIR, _REFINE, _DONE = 0, 1, 2, 3


def chain_starts(models: Model, settings, theta0):
    """Each chain's start at its first angle theta0, for ``_continue``: (z, z', started,
    damped): the nominal joint's roots where the contact model asks (``nominal_starts``;
    not damped: Newton from there), else its guess for the damped search (z' = 0, all
    started)."""
    if models.contact.hints.nominal_start:
        return (*nominal_starts(models, settings, theta0), False)
    z = jax.vmap(jax.vmap(start_guess, in_axes=(None, 0)), in_axes=(0, None))(models, theta0)
    return z, jnp.zeros_like(z), jnp.ones(z.shape[:2], bool), True


def nominal(models: Model) -> Model:
    """The batch's first joint with its errors set to zero: the nominal joint (a batch of a
    Monte Carlo or an allocation shares its params and articulation; a batch that mixes
    them starts every joint from its first joint's, and Newton has further to go: a lane
    that fails is handled as any start that fails, ``nominal_starts``)."""
    first = jax.tree.map(lambda x: x[0], models)
    return make_model(first.params, jax.tree.map(jnp.zeros_like, first.errors), first.beta)


def nominal_starts(models: Model, settings, theta0):
    """(z, z', found) (joints, chains, ...) at each chain's first angle ``theta0``, where the
    contact model asks (``SolverHints.nominal_start``): the nominal joint's roots there, by
    the per-joint engine's search (``settings._start_root``: trust region, then Newton; one
    lane a chain), for every joint, with z' = 0; the continuation's first step (not damped)
    then takes each joint to its own root by Newton's passes from it (plain, steps capped).
    From balls in their play (``state.start_guess``) the batched engine's damped search
    stalls (its Marquardt scaling, diag J^T J, is 1e-10 in a ball's soft directions: it
    passed the step test at |G| = 5e-4 to 0.5 N m, clearance model), and the trust region
    from there took 38-256 steps a lane (median 90, 16 joints of the paper's tolerances, 15
    deg; 128 lanes in lockstep with the slowest); Newton from the nominal roots took a
    median of 25 passes, 37 at the 90th percentile, the roots the same to 4e-6 units at the
    99th (2026-12-25).  A start that does not converge there fails the first angle: where
    the model asks (``check_chain_starts``) the chain runs again from the chain before it
    (``revolution``), else the joint is flagged."""
    ideal = nominal(jax.lax.stop_gradient(models))

    def one(th):
        z, result, _ = settings._start_root(ideal, th)  # no LAPACK
        return z, result == optx.RESULTS.successful

    z, found = jax.vmap(one)(theta0)
    lanes = (jax.tree.leaves(models)[0].shape[0], theta0.shape[0])
    z = jnp.broadcast_to(z, lanes + z.shape[-1:])
    return z, jnp.zeros_like(z), jnp.broadcast_to(found, lanes)


def grid(settings):
    """``angles`` with each chain continued one angle further, to the next chain's first
    (the last chain's to 2 pi): (chains, n / chains + 1)."""
    theta = angles(settings)
    return jnp.concatenate([theta, theta[:, -1:] + 2.0 * math.pi / theta.size], axis=1)


def _before(x):
    """Each chain's predecessor's value at its last angle (the last chain the first's):
    x (angles, joints, chains, ...) -> (joints, chains, ...)."""
    return jnp.roll(x[-1], 1, axis=1)


def disagreeing(r, z, ok, started):
    """The chains (joints, chains) whose start differs from the chain before continued to it
    (the last chain before the first), or was not found (``started``) or not confirmed, where
    that one converged all the way: r, z, ok the continuation's outputs over ``grid``
    (angles, joints, chains, ...)."""
    differs = ((jnp.abs(_before(z)[..., TWIST] - z[0][..., TWIST]) > CHECK_TWIST)
               | (jnp.abs(_before(r) - r[0]) > CHECK_RATE) | ~ok[0] | ~started)
    return _before(ok) & differs


def revolution(models: Model, settings, atol, roots: bool = False, refine=None):
    """The continuation over ``grid`` from ``chain_starts``; where the contact model asks
    (``SolverHints.check_chain_starts``), the chains that disagree with the one before run
    again from its root (``disagreeing``, up to ``chains`` rounds); and, with ``refine``, one
    more phase over the lanes ``refine(r, z, z')`` picks from the sweep's own angles (in angle
    order, (joints, n, ...)): (theta (joints, chains, steps + 1), z and z' at its first angle,
    the lanes to run; ``qs_extrema._regions``), in steps of 1 / steps of the sweep's.  Returns
    ``(sweep, ok, passes, fine)``: the sweep's outputs over ``grid`` (angles, joints, chains,
    ...: r, z and z' (z and [G_z | G_theta] with ``roots``), and whether each lane converged
    up to each angle), whether each joint converged at every angle of its own and its chains
    started and agree (joints,), the Newton passes of the sweep and its rounds
    (``qs_batched.Passes`` over the grid's angles, summed), and the refinement's outputs (r,
    ``Passes``, z, z', converged up to each angle; None without ``refine``)."""
    check = models.contact.hints.check_chain_starts
    theta = grid(settings)
    c, steps = theta.shape[0], theta.shape[1] - 1
    dtheta = 2.0 * math.pi / (c * steps)
    z, v, started, damped = chain_starts(models, settings, theta[:, 0])
    joints, n = z.shape[0], z.shape[-1]
    theta = jnp.broadcast_to(theta, (joints,) + theta.shape)
    everyone = jnp.ones((joints, c), bool)
    order = lambda x: _angle_order(x[:-1])  # noqa: E731

    def rate(x):  # z' at the last angle: carried, or from [G_z | G_theta]
        return -pivoted_solve(x[-1][..., :-1], x[-1][..., -1]) if roots else x[-1]

    def inputs(phase, out, redo):
        swept = (theta, dtheta, z, v, everyone)
        again = (theta, dtheta, _before(out[2]), jnp.roll(rate(out[3]), 1, axis=1), redo)
        if refine is None:
            return jax.tree.map(lambda a, b: jnp.where(phase == _SWEEP, a, b), swept, again)
        t, z0, v0, act = refine(order(out[0]), order(out[2]), order(out[3]))
        fine = (t, dtheta / steps, z0, v0, act)
        pick = lambda p, a, b: jax.tree.map(  # noqa: E731
            lambda x, y: jnp.where(phase == p, x, y), a, b)
        return pick(_SWEEP, swept, pick(_REPAIR, again, fine))

    def body(carry):
        phase, rounds, out, passes, agreed, redo, fine = carry
        th, h, z0, v0, act = inputs(phase, out, redo)
        _, new = _continue(models, settings, atol, th, h, z0, v0,
                           start=(phase == _SWEEP) & damped, roots=roots, path=not roots,
                           active=act)
        swept = phase <= _REPAIR
        lanes = act & swept

        def merge(a, b):
            return jnp.where(lanes.reshape((1,) + lanes.shape + (1,) * (a.ndim - 3)), a, b)
        out = tuple(o if i == 1 else merge(x, o) for i, (x, o) in enumerate(zip(new, out)))
        passes = jax.tree.map(lambda p, q: p + jnp.where(swept, q, 0), passes, new[1])
        agreed = jnp.where(phase == _SWEEP, started, agreed | lanes)
        if refine is not None:
            fine = jax.tree.map(lambda a, b: jnp.where(phase == _REFINE, a, b), new + (act,),
                                fine)
        if check:
            redo = jnp.where(swept, disagreeing(out[0], out[2], out[-1], agreed), redo)
        more = jnp.any(redo) & (rounds < c)
        nxt = jnp.where(swept & more, _REPAIR,
                        jnp.where(swept & (refine is not None), _REFINE, _DONE)).astype(jnp.int32)
        return (nxt, rounds + (phase == _REPAIR), out, passes, agreed, redo, fine)

    lane = (steps + 1, joints, c)
    counts = jnp.zeros(steps + 1, jnp.int32)
    zeros = (jnp.zeros(lane), Passes(counts, counts, counts, jnp.zeros(lane, jnp.int32)),
             jnp.zeros(lane + (n,)), jnp.zeros(lane + ((n, n + 1) if roots else (n,))),
             jnp.zeros(lane, bool))
    init = (jnp.int32(_SWEEP), jnp.int32(0), zeros, zeros[1], started,
            jnp.zeros_like(started), zeros + (everyone,) if refine is not None else ())
    _, _, out, passes, agreed, redo, fine = jax.lax.while_loop(
        lambda s: s[0] != _DONE, body, init)
    ok = jnp.all(out[-1][steps - 1] & agreed & ~redo, axis=-1)
    return out, ok, passes, (fine if refine is not None else None)


def sweep(models: Model, settings, atol, roots: bool = False, path: bool = False):
    """Equilibria at the n angles of one revolution for a batch of joints (``models``: a
    ``Model`` with a leading batch axis, e.g. ``jax.vmap(make_model)``; ``settings`` the
    ``QuasiStaticSettings``, whose functions give each pass its G and G_z; ``atol`` Newton's
    tolerance with the contact model's floor, ``quasistatic._newton_atol``): returns the
    irregularity (joints, n), whether every angle of each joint converged (joints,) and the
    Newton passes at each step of the chains (``Passes``: the whole batch's, the two compacted
    batches', and each lane's own; over n / chains + 1 steps, summed over the rounds, where
    the chain starts are checked); with ``roots``, also the roots z (joints, n, 15) and
    [G_z | G_theta] there (joints, n, 15, 16), in angle order, for ``rates_at_roots``; with
    ``path`` (and not ``roots``), the roots z and the path rates z' (joints, n, 15) each, in
    angle order (``qs_extrema``)."""
    if models.contact.hints.check_chain_starts:
        out, ok, its, _ = revolution(models, settings, atol, roots=roots)
        order = lambda x: _angle_order(x[:-1])  # noqa: E731
    else:
        theta = angles(settings)
        z, v, started, damped = chain_starts(models, settings, theta[:, 0])
        ok, out = _continue(models, settings, atol, theta, 2.0 * math.pi / theta.size, z, v,
                            start=damped, roots=roots, path=path)
        ok, its = jnp.all(ok & started, axis=-1), out[1]
        order = _angle_order
    r = order(out[0])
    if roots or path:
        return r, ok, its, order(out[2]), order(out[3])
    return r, ok, its


def single(model: Model, settings, atol):
    """One joint's revolution by the batched engine, as ``quasistatic._sweep`` returns it
    (``QuasiStaticSettings.solve``: a batch of one, its chains side by side): the angles
    (n,), the roots z and path rates z' (n, 15) in angle order, the result at each angle
    (the joint's: the engine flags a joint, not an angle) and the Newton passes its lanes
    ran."""
    models = jax.tree.map(lambda x: jnp.asarray(x)[None], model)
    _, ok, passes, z, zvel = sweep(models, settings, atol, path=True)
    theta = angles(settings).reshape(-1)
    code = optx.RESULTS.where(ok[0], optx.RESULTS.successful,
                              optx.RESULTS.nonlinear_max_steps_reached)
    code = jax.tree.map(lambda c: jnp.broadcast_to(c, theta.shape), code)
    return theta, z[0], zvel[0], code, jnp.sum(passes.lanes)


__all__ = ["chain_starts", "grid", "nominal", "nominal_starts", "revolution", "single",
           "sweep"]
