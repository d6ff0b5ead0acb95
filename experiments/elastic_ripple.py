"""Elastic irregularity of the ideal joint (orders 6, 12) and its noise floor, by beta.

    python experiments/elastic_ripple.py
"""

import numpy as np

import rzeppa_jax as rz
from rzeppa_jax import metrics


def main():
    print("beta_deg  order6       order12      max_non6     max_above24  steps")
    for beta in (5.0, 10.0, 15.0):
        res = rz.simulate(rz.JointParams(), rz.Errors(), beta * rz.DEG)
        a = np.asarray(metrics.order_amplitudes(res.irregularity, res.samples_per_revolution, 60))
        non6 = [k for k in range(1, 61) if k % 6]
        print(f"{beta:8g}  {a[6]:.4e}  {a[12]:.4e}  {a[non6].max():.2e}     {a[25:].max():.2e}"
              f"     {int(res.num_steps)}")


if __name__ == "__main__":
    main()
