"""Bad input never gives a traceback or a NaN (issues 8, 20): property-based configs thrown at
the CLI's entry point.  Every refusal exits 2 with one line that names the key (or section), the
value as written and what is allowed (a range, a list, or a suggestion for a misspelt key)."""

import contextlib
import io
import json
import math
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from rzeppa_jax import cli, config  # noqa: E402


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):  # an inline table
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def _toml(raw: dict) -> str:
    lines = []
    for section, body in raw.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


SCALARS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**12, max_value=10**12),
    st.booleans(),
    st.text(alphabet="abcxyz_ -.0123456789", max_size=8),
)
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=8))
KNOWN = [(s, k) for s, keys in config.SECTIONS.items() for k in sorted(keys)
         if k not in config.ALLOCATION_TABLES]


@st.composite
def configs(draw):
    """1-3 entries: known keys with arbitrary values, plus sometimes a misspelt key or
    section (one letter dropped), which must be rejected with a suggestion."""
    raw = {}
    for _ in range(draw(st.integers(1, 3))):
        section, key = draw(st.sampled_from(KNOWN))
        if draw(st.integers(0, 9)) == 0 and len(key) > 3:
            i = draw(st.integers(0, len(key) - 1))
            key = key[:i] + key[i + 1:]
        raw.setdefault(section, {})[key] = draw(VALUES)
    return raw


def _value_shown(value, msg: str) -> bool:
    """The offending value appears as written (repr of the TOML value, or of one of its
    entries where a single entry of a list is the bad one)."""
    def forms(v):
        out = {repr(v)}
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out |= {repr(float(v))}
        return out

    cands = set(forms(value))
    if isinstance(value, list):
        for x in value:
            cands |= forms(x)
    return any(c in msg for c in cands)


def _check_refusal(raw: dict, code: int, err: str, out: str):
    """What every refusal must say: exit 2, one line, the key (or section), the value as
    written, and what is allowed (a range or a list after "allowed", or "did you mean" for a
    misspelt key)."""
    assert code == 2, (code, err)
    assert err.startswith("rzeppa: error: ") and err.count("\n") == 0, err
    assert "Traceback" not in err and out == "", err
    known = {s: config.SECTIONS.get(s, set()) for s in raw}
    misspelt = [f"[{s}]" for s in raw if s not in config.SECTIONS] + [
        k for s, body in raw.items() for k in body if k not in known[s]]
    if any(m in err for m in misspelt):  # an unknown key: named, with a suggestion
        assert "did you mean '" in err or "; allowed: " in err, err
        return
    named = [(k, v) for body in raw.values() for k, v in body.items() if k in err]
    assert named, err  # names a key of the file
    assert any(_value_shown(v, err) for _, v in named), err  # and its value as written
    assert "allowed" in err, err  # and what is allowed


# Every example runs the CLI's entry point in-process (`rzeppa check FILE`: the loader and the
# checks the commands make before they compute, nothing run); 1000 take ~10 s.  The explicit
# examples are bugs found by earlier random runs: a list given for a named option raised
# TypeError (hashing), a too-small sample count said neither "allowed" nor the bound, range
# errors showed the value rounded (1.23456789 as 1.23457) or not at all.
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(raw=configs())
@example(raw={"errors": {"case": []}})
@example(raw={"solver": {"integrator": ["kvaerno5"]}})
@example(raw={"tolerances": {"distribution": {"a": 1}}})
@example(raw={"allocation": {"fields": [["cage_flatness_mm"]]}})
@example(raw={"solver": {"samples_per_revolution": 0}})
@example(raw={"contact": {"conformity": 0.0}})  # a clearance key without the clearance model
@example(raw={"joint": {"torque_Nm": 1.23456789e9}})
@example(raw={"allocation": {"target_pct": -1.0}})
@example(raw={"allocation": {"samples": 8, "confidence": 0.95}})
@example(raw={"allocation": {"betas_deg": [5.0, 25.0]}})
def test_cli_refuses_bad_configs_with_one_line_naming_key_value_and_allowed(raw,
                                                                          tmp_path_factory):
    path = Path(tmp_path_factory.mktemp("cfg")) / "study.toml"
    path.write_text(_toml(raw))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["check", str(path)])
    if code != 0:
        _check_refusal(raw, code, err.getvalue().strip(), out.getvalue())
        return
    # accepted: the resolved study on stdout, every number finite (no NaN reaches a result)
    resolved = json.loads(out.getvalue())
    for section in ("joint", "errors", "tolerances", "allocation"):
        for k, v in resolved[section].items():
            for x in (v if isinstance(v, list) else [v]):
                if isinstance(x, float):
                    assert math.isfinite(x), (section, k, x)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(section_key=st.sampled_from([("joint", "torque_Nm"), ("joint", "articulation_deg"),
                                    ("errors", "cage_flatness_mm"), ("solver", "rtol"),
                                    ("tolerances", "inner_groove_radius_mm")]),
       value=st.one_of(st.just(float("nan")), st.just(-1e9), st.just("x"), st.just([1, 2])))
def test_cli_exits_2_with_one_line_on_bad_config(section_key, value, tmp_path_factory):
    section, key = section_key
    d = Path(tmp_path_factory.mktemp("cli"))
    (d / "bad.toml").write_text(_toml({section: {key: value}}))
    for command in (["simulate"], ["montecarlo"], ["sensitivity"], ["allocate"]):
        buf = io.StringIO()
        with contextlib.redirect_stderr(buf):
            code = cli.main(command + ["--config", str(d / "bad.toml"), "--out", str(d / "o"),
                                       "--quiet"])
        err = buf.getvalue().strip()
        assert code == 2, (command, err)
        assert err.count("\n") == 0 and key in err, err
        assert "Traceback" not in err
