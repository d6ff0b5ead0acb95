"""Figures (matplotlib, Agg backend): the only module besides the CLI that draws."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import metrics  # noqa: E402
from .params import DEG  # noqa: E402


def revolution_figure(result, title: str, path):
    """Irregularity and in-plane bearing moments over the last measured revolution."""
    spr = result.samples_per_revolution
    theta = np.asarray(result.theta_in[-spr - 1 :])
    angle = (theta - theta[0]) / DEG
    r = np.asarray(result.irregularity[-spr - 1 :]) * 100.0
    inner, outer = (np.asarray(m[-spr - 1 :]) for m in metrics.inplane_moments(result))
    c2 = float(np.mean(np.asarray(result.obs.input_torque))) * np.tan(0.5 * float(result.beta))

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, constrained_layout=True)
    ax1.plot(angle, r, color="C0", lw=1.5)
    ax1.set_ylabel("speed irregularity  ω_o/ω_in − 1  [%]")
    ax1.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3), useMathText=True)
    ax1.grid(alpha=0.3)
    ax1.set_title(title)
    ax2.plot(angle, inner, color="C1", lw=1.5, label="inner ring")
    ax2.plot(angle, outer, color="C2", lw=1.5, ls="--", label="outer ring")
    ax2.axhline(c2, color="k", lw=0.8, ls=":", label=f"T tan(β/2) = {c2:.4g} N m (eq. 10)")
    ax2.set_ylabel("in-plane bearing moment [N m]")
    ax2.set_xlabel("input rotation [deg]")
    ax2.set_xlim(0, 360)
    ax2.set_xticks(np.arange(0, 361, 60))
    ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)
