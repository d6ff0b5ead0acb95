"""Irregularity metrics and order spectra over whole revolutions (pure, differentiable).

Signals are sampled uniformly in the input angle over ``n_rev`` whole revolutions; the
result arrays of ``simulate`` include both ends, so the last sample (= the first, one period
later) is dropped before a DFT.  Rotation order k (k cycles per input revolution) is DFT bin
k * n_rev, so an order spectrum is exact for every order below the Nyquist order.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .geometry import E_Z, rot_y

E_X = np.array([1.0, 0.0, 0.0])  # numpy: no JAX computation at import


def _periodic(signal):
    return signal[:-1]


def order_components(signal, samples_per_revolution: int, max_order: int = 12):
    """Complex amplitude c_k of each rotation order k = 0..max_order.

    signal(theta) ~ c_0 + sum_k Re(c_k exp(i k theta)); |c_k| is the amplitude of order k.
    ``signal`` holds n_rev * samples_per_revolution + 1 samples (both ends).  The complex
    components are smooth functions of the inputs (use them for gradients at zero error, where
    the amplitudes |c_k| are not differentiable).
    """
    x = _periodic(signal)
    n = x.shape[0]
    n_rev = n // samples_per_revolution
    if n_rev * samples_per_revolution != n:
        raise ValueError(
            f"signal of {n + 1} samples does not span whole revolutions of "
            f"{samples_per_revolution} samples"
        )
    if max_order >= samples_per_revolution // 2:
        raise ValueError(
            f"max_order = {max_order} needs more than {2 * max_order} samples per revolution"
        )
    spec = jnp.fft.rfft(x) / n
    c = spec[jnp.arange(max_order + 1) * n_rev]
    return c.at[1:].multiply(2.0)


def order_amplitudes(signal, samples_per_revolution: int, max_order: int = 12):
    """Amplitude |c_k| of each rotation order k = 0..max_order (order 0: the mean)."""
    c = order_components(signal, samples_per_revolution, max_order)
    return jnp.abs(c)


def peak_to_peak(signal):
    x = _periodic(signal)
    return jnp.max(x) - jnp.min(x)


def smooth_peak_to_peak(signal, width):
    """Differentiable peak-to-peak: soft max minus soft min (log-sum-exp at scale ``width``).

    Exceeds the true peak-to-peak by at most 2 * width * log(n); choose ``width`` a small
    fraction of the expected ripple.
    """
    x = _periodic(signal) / width
    return width * (jax_logsumexp(x) + jax_logsumexp(-x))


def jax_logsumexp(x):
    m = jnp.max(x)
    return m + jnp.log(jnp.sum(jnp.exp(x - m)))


def safe_sqrt(x):
    """sqrt with a finite (zero) derivative at 0 (the double-where idiom): the RMS of an
    exactly constant signal (beta = 0) has no direction to grow in, and a term of zero weight
    must not turn a gradient into 0 * inf = NaN."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def rms(signal):
    """Root mean square about the mean over whole revolutions (zero-safe: a finite
    derivative also for an exactly constant signal)."""
    x = _periodic(signal)
    return safe_sqrt(jnp.mean((x - jnp.mean(x)) ** 2))


def mean_square(signal):
    """Mean of the squared signal over whole revolutions (smooth everywhere, also at zero)."""
    return jnp.mean(_periodic(signal) ** 2)


def mean(signal):
    """Mean over whole revolutions (signal: time on axis 0)."""
    return jnp.mean(_periodic(signal), axis=0)


def _safe_abs(c):
    """|c| with a finite (zero) derivative where c = 0: a metric of zero weight, or an order
    the errors do not excite, must not turn a gradient into 0 * inf = NaN."""
    nz = c != 0
    return jnp.where(nz, jnp.abs(jnp.where(nz, c, 1.0)), 0.0)


def _order(k):
    return lambda r, spr: _safe_abs(order_components(r, spr, k)[k])


# The one definition of each named irregularity metric of one revolution of r (n + 1
# samples, both ends; dimensionless): Monte Carlo, allocation and the command line's choices
# all read this table.
NAMED = {
    "peak_to_peak": lambda r, spr: peak_to_peak(r),
    "rms": lambda r, spr: rms(r),
    "mean_square": lambda r, spr: mean_square(r),
    "max_abs": lambda r, spr: jnp.max(jnp.abs(_periodic(r))),
    "order_1": _order(1),
    "order_2": _order(2),
}


def metric_vector(r, samples_per_revolution: int, names):
    """The named metrics ``names`` (keys of ``NAMED``) of r, stacked in that order."""
    return jnp.stack([NAMED[k](r, samples_per_revolution) for k in names])


def inplane_moments(result):
    """Bearing moments on each ring in the plane of the two axes, perpendicular to the ring's
    own axis: inner M . e_x, outer M . R_y(beta) e_x.  Global statics makes their means
    T tan(beta/2) (eq. 10)."""
    inner = result.obs.inner_bearing_moment @ E_X
    outer = result.obs.outer_bearing_moment @ (rot_y(result.beta) @ E_X)
    return inner, outer


def secondary_torque(input_torque, beta):
    """C_2 = C_in tan(beta / 2), eq. (10)."""
    return input_torque * jnp.tan(0.5 * beta)


def energy_balance(result):
    """Mean powers over the measured revolutions: (input - output, dissipation, dE/dt) [W].

    Over a steady revolution input - output = dissipation + (E_end - E_start) / duration.
    The work integrals are accumulated by the integrator itself (adaptive quadrature of the
    power flows, see ``simulate.augmented_vector_field``); E is kinetic + potential energy
    evaluated from the state at both ends.
    """
    duration = result.t[-1] - result.t[0]
    net = (result.net_work[-1] - result.net_work[0]) / duration
    diss = (result.dissipated_energy[-1] - result.dissipated_energy[0]) / duration
    de = (result.obs.energy[-1] - result.obs.energy[0]) / duration
    return net, diss, de


__all__ = [
    "order_components",
    "order_amplitudes",
    "peak_to_peak",
    "smooth_peak_to_peak",
    "rms",
    "safe_sqrt",
    "mean_square",
    "mean",
    "inplane_moments",
    "secondary_torque",
    "energy_balance",
    "E_Z",
]
