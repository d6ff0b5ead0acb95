"""Traced programs stored on disk (``_stored``, jax.export): a stored program is loaded instead
of traced, gives the traced program's numbers to the bit, and is never used where its key
does not cover what fixed the trace.

Independent truth: the same function traced and compiled by jit in this process (``fn(*args)``);
the key's coverage is checked by changing one thing at a time.  The program is the joint's
kinematic model (``make_model``: an equinox Module in, one out, arrays and static fields in
both), which compiles in about a second.
"""

import shutil
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rzeppa_jax as rz
from rzeppa_jax import _stored
from rzeppa_jax.kinematics import make_model
from rzeppa_jax.params import PaperContact

PROGRAM = eqx.filter_jit(make_model)


def _args(beta_deg=15.0, errors=None, params=None):
    params = rz.JointParams() if params is None else params
    errors = rz.paper_flatness() if errors is None else errors
    f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    return jax.tree.map(f64, (params, errors, jnp.asarray(beta_deg * rz.DEG)))


def _bitwise_equal(a, b) -> bool:
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    return ta == tb and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) if eqx.is_array(x)
        else x == y for x, y in zip(la, lb))


def test_a_stored_program_is_loaded_with_other_numbers_and_gives_the_traced_numbers(tmp_path):
    """First call: traced and stored; a call with other numbers (another angle, other errors;
    same shapes) loads it without tracing and equals jit's own program to the bit (the same
    StableHLO compiled the same way: no tolerance)."""
    first = _stored.compiled(PROGRAM, _args(), directory=tmp_path)
    assert first.source == "stored"
    assert len(list(tmp_path.glob("*.jaxexport"))) == 1
    other = _args(10.0, rz.paper_groove_inclination())
    again = _stored.compiled(PROGRAM, other, directory=tmp_path)
    assert again.source == "loaded"
    for args, program in ((_args(), first), (other, again), (other, first)):
        assert _bitwise_equal(program(*args), PROGRAM(*args))
    assert type(again(*other)).__name__ == "Model"


def test_the_key_changes_with_what_fixes_the_trace_and_not_with_the_numbers():
    base = _stored.key(PROGRAM, _args())
    assert base is not None
    assert _stored.key(PROGRAM, _args(3.0, rz.paper_groove_radius())) == base  # numbers only
    # a static field (the cage's support: another program), a shape, a dtype
    assert _stored.key(PROGRAM, _args(params=rz.JointParams(
        cage_support=rz.CageSupport.BISECTOR))) != base
    params, errors, beta = _args()
    assert _stored.key(PROGRAM, (params, errors, beta[None])) != base
    assert _stored.key(PROGRAM, (params, errors, beta.astype(jnp.float32))) != base
    # another function of the package with the same arguments
    assert _stored.key(eqx.filter_jit(rz.simulate), _args()) != base


class _UsersContact(PaperContact):
    """A contact model defined outside the package: its source is not in the key."""


def test_what_the_key_cannot_see_is_traced_as_before(tmp_path):
    """A type or a function from outside the package (its code may change between runs
    without the key knowing), or a static value shown by its address: not stored."""
    foreign = _args(params=rz.JointParams(contact=_UsersContact()))
    assert _stored.key(PROGRAM, foreign) is None
    program = _stored.compiled(PROGRAM, foreign, directory=tmp_path)
    assert program.source == "traced" and not list(tmp_path.iterdir())
    assert _bitwise_equal(program(*foreign), PROGRAM(*foreign))
    assert _stored.key(eqx.filter_jit(lambda p, e, b: make_model(p, e, b)), _args()) is None
    assert _stored.key(PROGRAM, _args() + (object(),)) is None


def test_an_unreadable_stored_program_is_traced_again(tmp_path):
    """A cut or foreign file in the folder: a warning naming it, then the program traced and
    stored again (never a wrong program, never an error)."""
    _stored.compiled(PROGRAM, _args(), directory=tmp_path)
    (path,) = tmp_path.glob("*.jaxexport")
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.warns(UserWarning, match=path.name):
        program = _stored.compiled(PROGRAM, _args(), directory=tmp_path)
    assert program.source == "stored"
    assert _bitwise_equal(program(*_args()), PROGRAM(*_args()))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _stored.compiled(PROGRAM, _args(), directory=tmp_path).source == "loaded"


def test_the_code_stamp_changes_with_any_source_file(tmp_path):
    """The package's source is in every key: one changed byte in any module, a new module,
    gives another stamp (so a stored program of an older version is never loaded)."""
    root = tmp_path / "pkg"
    shutil.copytree(_stored.Path(_stored.__file__).parent, root,
                    ignore=shutil.ignore_patterns("__pycache__"))
    before = _stored.digest(root)
    assert before == _stored.code_stamp()
    target = root / "contact" / "clearance.py"
    target.write_text(target.read_text() + "\n# a comment\n")
    assert _stored.digest(root) != before
    target.write_text(target.read_text()[:-len("\n# a comment\n")])
    assert _stored.digest(root) == before
    (root / "new_module.py").write_text("x = 1\n")
    assert _stored.digest(root) != before


def test_inside_another_trace_the_function_is_traced_into_it():
    """Under jit, vmap or grad the arguments are tracers: no key, the outer trace holds the
    call (an exported program is not vmapped or differentiated here)."""
    seen, base = [], _args()

    def f(beta):
        args = base[:2] + (beta,)
        seen.append(_stored.key(PROGRAM, args))
        return PROGRAM(*args).beta

    assert float(jax.jit(f)(jnp.asarray(0.2))) == pytest.approx(0.2, rel=1e-15)
    assert seen == [None]


def test_a_folder_that_cannot_be_written_still_runs_the_program(tmp_path):
    """The store is an optimisation: a folder that cannot be written (here a file stands
    where the folder would be) gives a warning naming it and the traced program's numbers."""
    blocked = tmp_path / "not_a_folder"
    blocked.write_text("")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        program = _stored.compiled(PROGRAM, _args(), directory=blocked)
    assert [str(w.message)[:len("program not stored in")] for w in caught] == [
        "program not stored in"]  # one warning, naming the folder
    assert str(blocked) in str(caught[0].message)
    assert program.source == "traced"
    assert _bitwise_equal(program(*_args()), PROGRAM(*_args()))
    assert blocked.read_text() == ""  # and nothing written over what was there
