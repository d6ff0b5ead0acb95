"""What one step of each differentiation mode costs on the equations of motion: the vector
field, its vector-Jacobian product (the reverse pass's), and its Jacobian-vector product
with one tangent and with 33 (forward sensitivities of the 30 errors and 3 design
parameters, ``jax.vmap`` over the tangents), with respect to the state and the errors.

    python experiments/field_products.py [--calls 1000] [--tangents 33]

Each product runs ``--calls`` times inside one compiled loop (each call's input depends on
the last output, so that XLA cannot hoist it), five loops, median; the command line's XLA
flags. The paper's flatness error, 15 deg, a random state of unit size.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rzeppa_jax import _xla  # noqa: F401  (the command line's XLA flags, before JAX starts)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import rzeppa_jax as rz  # noqa: E402
from rzeppa_jax.errors import errors_from_flat, errors_to_flat  # noqa: E402
from rzeppa_jax.kinematics import make_model  # noqa: E402
from rzeppa_jax.state import vector_field  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--tangents", type=int, default=33)
    args = ap.parse_args()
    params, beta, theta = rz.JointParams(), 15 * rz.DEG, jnp.asarray(0.3)
    x = errors_to_flat(rz.paper_flatness())
    rng = np.random.default_rng(0)
    y = jnp.asarray(rng.normal(size=30))
    dy = jnp.asarray(rng.normal(size=(args.tangents, 30)))
    dx = jnp.asarray(rng.normal(size=(args.tangents, 30)) * 1e-6)

    def f(yy, xx):
        return vector_field(theta, yy, make_model(params, errors_from_flat(xx), beta))

    def vjp(yy):
        out, pull = jax.vjp(f, yy, x)
        return out + pull(out)[0]

    def jvp_one(yy):
        out, tan = jax.jvp(f, (yy, x), (dy[0], dx[0]))
        return out + tan

    def jvp_many(yy):
        out, tan = jax.vmap(lambda a, b: jax.jvp(f, (yy, x), (a, b)), out_axes=(None, 0))(dy, dx)
        return out + tan.sum(0)

    products = {"vector field": lambda yy: f(yy, x), "vector-Jacobian product": vjp,
                "Jacobian-vector product, 1 tangent": jvp_one,
                f"Jacobian-vector product, {args.tangents} tangents (vmap)": jvp_many}
    base = None
    print("| product | us a call | x field |\n|---|---|---|")
    for name, g in products.items():
        prog = jax.jit(lambda: jax.lax.fori_loop(
            0, args.calls, lambda i, c: c + 1e-30 * g(y + 1e-30 * c), jnp.zeros(30)))
        jax.block_until_ready(prog())
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            jax.block_until_ready(prog())
            times.append(time.perf_counter() - t0)
        us = float(np.median(times)) / args.calls * 1e6
        base = us if base is None else base
        print(f"| {name} | {us:.1f} | {us / base:.1f} |", flush=True)


if __name__ == "__main__":
    main()
