"""float64 guard: every public entry point of the package goes through here."""

import jax

jax.config.update("jax_enable_x64", True)


def require_x64() -> None:
    """Raise if a caller switched float64 off after import.

    The irregularities this package resolves are 1e-9 and below; float32 cannot carry them.
    """
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError(
            "rzeppa_jax needs float64: jax_enable_x64 was turned off after import. "
            "Call jax.config.update('jax_enable_x64', True) before using rzeppa_jax."
        )
