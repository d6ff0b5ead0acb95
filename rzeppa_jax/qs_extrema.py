"""The extrema of a batch's irregularity between its sample angles (issue 18's second defect).

Where a ball nearly unloads, its Hertz springs' stiffness vanishes and the irregularity has
spikes and plateaus a tenth of a degree wide, with walls a few hundredths of a degree steep
(measured on the worst joint of the inclination population at 32,768 angles): 128 equal
angles miss them.  Measured on 31 joints of that population (every groove of both rings
U[-0.5, 0.5] deg, 15 deg) against a sweep at 2,048 angles, the peak-to-peak at 128 angles was
6.0 % low on average and 30 % at worst (``experiments/dense_angles.py``).  The true extremum
lay, on 24 of the 31 joints, within the two sample intervals beside the sampled extremum, and
on the others beside another local extremum of the samples, at most the third largest and at
most 0.11 of the peak-to-peak below the sampled one: so the few largest local maxima and
smallest local minima are swept again, finely, from the sweep's own roots: one sample
interval beside each (the one whose hidden area is larger: the twist's change over it, known
exactly from the roots, against a cubic through the rates around it; measured on the same
joints, as good as both intervals: mean 0.05 % against 0.04 %), as many as the sweep has
chains, each in as many steps as a chain has angles, so that the refinement is the sweep's own
compiled continuation run once more (``qs_batched._continue``, in ``qs_sweep.revolution``'s
loop over its phases: one copy of the program, not two; compile is most of a chunk
program's cost).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from .kinematics import TWIST, Model
from .qs_batched import _angle_order
from .qs_sweep import revolution
from .state import STATE_SCALE


def _regions(r, z, v, chains: int, steps: int, margin):
    """The refinement's lanes (joints, chains) from a sweep's r, z, z' (joints, n, ...) in
    angle order: each lane's grid over its sample interval [theta_k, theta_(k+1)] in
    ``steps`` steps, the roots and rates at theta_k, and which lanes run; the first
    chains - chains // 2 lanes look for maxima, the others for minima."""
    n = r.shape[1]
    dtheta = 2.0 * math.pi / n
    phi = STATE_SCALE * z[..., TWIST]
    # the hidden area of each interval: the twist's change over it (exact, from the roots)
    # against a cubic through the four rates around it (exact for a cubic r)
    mean = (jnp.roll(phi, -1, axis=1) - phi) / dtheta
    cubic = (13.0 * (r + jnp.roll(r, -1, axis=1)) - jnp.roll(r, 1, axis=1)
             - jnp.roll(r, -2, axis=1)) / 24.0
    hidden = mean - cubic
    reach = margin * (jnp.max(r, axis=1, keepdims=True) - jnp.min(r, axis=1, keepdims=True))
    take = lambda y, k: jnp.take_along_axis(y, k, axis=1)  # noqa: E731

    def side(x, h, count):  # the count largest local maxima of x, an interval beside each
        peak = (x >= jnp.roll(x, 1, axis=1)) & (x >= jnp.roll(x, -1, axis=1))
        value, i = jax.lax.top_k(jnp.where(peak, x, -jnp.inf), count)
        left = (i - 1) % n
        k = jnp.where(take(h, i) >= take(h, left), i, left)
        return k, value >= jnp.max(x, axis=1, keepdims=True) - reach

    k_hi, on_hi = side(r, hidden, chains - chains // 2)
    k_lo, on_lo = side(-r, -hidden, chains // 2)
    k = jnp.concatenate([k_hi, k_lo], axis=1)
    theta = (k * dtheta)[..., None] + (dtheta / steps) * jnp.arange(steps + 1)
    return (theta, take(z, k[..., None]), take(v, k[..., None]),
            jnp.concatenate([on_hi, on_lo], axis=1))


def sweep_extrema(models: Model, settings, atol):
    """``qs_sweep.sweep`` and the extrema between its angles: (r (joints, n), ok, hi, lo,
    refined ok (joints,), the Newton passes of the sweep (its rounds summed) and of the
    refinement).

    The sweep is ``qs_sweep.revolution``'s (each chain continued one angle further, to the
    next chain's first, so that the sweep and the refinement have one shape, and where the
    contact model asks, each chain's start checked against it; r and ok are those of the
    sweep's own angles, as ``sweep``'s).  The refinement sweeps one sample interval beside
    each of the largest local maxima and smallest local minima of each joint's r
    (``_regions``; one lane per chain), those within ``settings.refine_margin`` of the sampled
    peak-to-peak of the sampled extreme, in as many steps as a chain has angles, continued
    from the sweep's root at the interval's first angle by the sweep's own Newton passes.
    Where the coarse step and the fine ones follow the same branch, the refined values at the
    interval's ends are the sweep's own, and between them those of a sweep at n / chains times
    as many angles. A refined step that did not converge, and the rest of its interval, are
    left out: hi and lo are then still at least the samples' extrema, and the joint is
    flagged in the refined ok only."""
    c = settings.chains
    steps = settings.samples_per_revolution // c
    out, ok, passes, fine = revolution(
        models, settings, atol,
        refine=lambda r, z, v: _regions(r, z, v, c, steps, settings.refine_margin))
    r = _angle_order(out[0][:-1])
    fine_r, fine_passes, fine_ok, active = fine[0], fine[1], fine[-2], fine[-1]
    held = fine_ok & active  # (steps + 1, joints, chains)
    is_hi = jnp.arange(c) < c - c // 2
    hi = jnp.maximum(jnp.max(r, axis=1),
                     jnp.max(jnp.where(held & is_hi, fine_r, -jnp.inf), axis=(0, 2)))
    lo = jnp.minimum(jnp.min(r, axis=1),
                     jnp.min(jnp.where(held & ~is_hi, fine_r, jnp.inf), axis=(0, 2)))
    return r, ok, hi, lo, jnp.all(fine_ok[-1], axis=-1), (passes, fine_passes)
