"""Every program storable in JAX's persistent compilation cache (issue 19, first bullet):
equinox's run-time checks poison with NaN instead of raising through a host callback, which
JAX cannot store.  Checked on a small program in a fresh process (its own cache folder, and
equinox's mode as the command line sets it), so the mechanism, not one of our programs, is
what the test pins: a later equinox that changes it fails here, not silently in a user's
minute of compile."""

import json
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import json, os, sys
    import rzeppa_jax as rz
    mode = rz.use_storable_checks()
    rz.enable_compile_cache(sys.argv[1])
    import equinox as eqx, jax, jax.numpy as jnp
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)

    def body(x, on_error):
        y = jnp.sin(x) + x ** 3
        return eqx.error_if(y, x < 0, "x must be >= 0", on_error=on_error)

    checked_nan = jax.jit(lambda x: body(x, "default"))  # what our programs get
    checked_raise = jax.jit(lambda x: body(x, "raise"))  # equinox's own default
    ok = float(checked_nan(1.0))
    bad = float(checked_nan(-1.0))
    ok_raise = float(checked_raise(2.0))
    files = os.listdir(sys.argv[1])
    print(json.dumps({"mode": mode, "ok": ok, "bad": bad, "ok_raise": ok_raise,
                      "files": files}))
""")


def test_checks_become_nan_and_the_program_is_stored(tmp_path):
    env = {k: v for k, v in __import__("os").environ.items() if k != "EQX_ON_ERROR"}
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "cache")], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["mode"] is True
    # a passing check leaves the value exact; a failing one poisons it (read after the call)
    assert abs(r["ok"] - (0.8414709848078965 + 1.0)) < 1e-15
    assert r["bad"] != r["bad"]  # NaN
    assert abs(r["ok_raise"] - (0.9092974268256817 + 8.0)) < 1e-14
    names = r["files"]
    # the NaN-mode program is on disk; the callback one is not (JAX cannot store it): the
    # two lambdas are jit_<lambda>, so count them: exactly one entry
    assert sum("lambda" in n for n in names) == 1, names


def test_an_explicit_equinox_setting_is_left_alone(monkeypatch):
    from rzeppa_jax._cache import use_storable_checks

    assert use_storable_checks({"EQX_ON_ERROR": "raise"}) is False
    assert use_storable_checks({"EQX_ON_ERROR": "nan"}) is True


def test_vector_field_is_traced_once_for_every_call_site(monkeypatch):
    """The dynamic vector field is one shared sub-program (``state._vector_field``): a
    program that evaluates it at several places traces its body once, and eager calls with
    other numbers (a Python float angle) reuse that trace.  Counted by how often the Python
    body runs, which happens only while tracing: without the shared sub-program it is one
    trace per call site (here 3), and a float angle taken as static retraces per value."""
    import jax
    import jax.numpy as jnp

    import rzeppa_jax as rz
    from rzeppa_jax import state
    from rzeppa_jax.kinematics import make_model

    calls = []
    inline = state._vector_field_inline
    monkeypatch.setattr(state, "_vector_field_inline",
                        lambda *a: calls.append(1) or inline(*a))
    model = make_model(rz.JointParams(), rz.paper_flatness(), 15 * rz.DEG)
    z = jnp.zeros(30)

    @jax.jit
    def three_sites(z):
        return (state.vector_field(0.1, z, model) + state.vector_field(0.2, z, model)
                + state.equilibrium_residual(z[:15], (model, 0.3)).sum())

    three_sites(z)
    # at most one trace for three call sites (none if an earlier test in this process traced
    # the same signature already; traced in place, it would be one per site, 3)
    traced = len(calls)
    assert traced <= 1
    state.vector_field(0.4, z, model)
    state.vector_field(0.5, z, model)
    # same signature (a float64 angle, the same shapes): the trace is reused, whatever angle
    assert len(calls) == traced


SHARED = textwrap.dedent("""
    import json, sys
    import numpy as np
    import rzeppa_jax as rz
    rz.enable_compile_cache(sys.argv[1])
    import jax, jax.numpy as jnp
    import jax.monitoring as mon
    events = []
    mon.register_event_listener(lambda e, **kw: events.append(e))

    def f(x):
        return jnp.sin(x) @ jnp.cos(x).T + x.sum()

    x = np.arange(12.0).reshape(3, 4)
    out = []
    for d in jax.devices():  # the same program for device 0, then for device 1
        before = len(events)
        y = jax.jit(f).lower(jax.device_put(x, d)).compile()(jax.device_put(x, d))
        out.append({"device": d.id, "on": [e.id for e in y.devices()],
                    "hit": "/jax/compilation_cache/cache_hits" in events[before:],
                    "y": np.asarray(y).tolist()})
    # the same program on a host with another processor: not the same key (a CPU program
    # uses the host's instruction set), so it compiles
    import rzeppa_jax._cache as cache
    cache._processor = lambda: "another processor"
    jax.clear_caches()  # to the persistent cache, not this process's memory of the program
    before = len(events)
    jax.jit(f).lower(jax.device_put(x, jax.devices()[0])).compile()
    other_processor_hit = "/jax/compilation_cache/cache_hits" in events[before:]
    # the stored trace's key (rzeppa_jax._stored): one for any one device, none across two
    from rzeppa_jax import _stored
    from rzeppa_jax.kinematics import make_model
    import equinox as eqx
    program = eqx.filter_jit(make_model)
    on = lambda d: jax.device_put((rz.JointParams(), rz.paper_flatness(), 0.26), d)
    d0, d1 = jax.devices()
    mixed = (on(d0)[0], on(d1)[1], on(d0)[2])
    keys = [_stored.key(program, on(d0)), _stored.key(program, on(d1)),
            _stored.key(program, mixed)]
    print(json.dumps({"runs": out, "ref": (np.sin(x) @ np.cos(x).T + x.sum()).tolist(),
                      "keys": keys, "other_processor_hit": other_processor_hit}))
""")


def test_a_cpu_program_compiled_for_one_device_loads_for_another(tmp_path):
    """Several processes share compiled programs on the CPU (``share_programs_across_
    processes``): a program compiled for device 0 is a cache hit for device 1 (process 1 of
    a two-process run has such a device) and runs there with the same numbers.  Two host
    devices in one fresh process stand for the two processes (their devices differ only in
    id, which is all the key looked at).  Without the shared key the second compile misses;
    with another processor (a host of another kind sharing the folder) it misses too.
    The stored trace (``_stored``) is keyed alike: the same key on either device, and none
    for arguments spread over both (a sharded program is not stored)."""
    import os

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env.pop("RZEPPA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", SHARED, str(tmp_path / "cache")], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    first, second = r["runs"]
    assert (first["device"], second["device"]) == (0, 1)
    assert second["on"] == [1]  # loaded for device 1 and run there, not on device 0
    assert (first["hit"], second["hit"]) == (False, True)
    # the same executable on both devices: the same bits; against numpy, round-off of a
    # 4-term dot product of O(1) terms plus a sum of 66 (a few ulp of ~70)
    assert second["y"] == first["y"]
    import numpy as np

    np.testing.assert_allclose(second["y"], r["ref"], rtol=1e-14)
    assert r["other_processor_hit"] is False  # another host's processor: compiled anew
    on_0, on_1, mixed = r["keys"]
    assert on_0 is not None and on_1 == on_0 and mixed is None
