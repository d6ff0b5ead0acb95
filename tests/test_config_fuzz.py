"""Bad input never gives a traceback or a NaN (issue 8): property-based configs thrown at the
loader and the CLI.  Every rejection must be a ConfigError whose message is one line and names
the key (or section) and the value, and says what is allowed; the CLI turns it into exit 2."""

import contextlib
import io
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


# 1000 examples take ~3 s.  The explicit examples are bugs found by earlier random runs: a
# list given for a named option raised TypeError (hashing), a too-small sample count said
# neither "allowed" nor the bound
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(raw=configs())
@example(raw={"errors": {"case": []}})
@example(raw={"solver": {"integrator": ["kvaerno5"]}})
@example(raw={"tolerances": {"distribution": {"a": 1}}})
@example(raw={"allocation": {"fields": [["cage_flatness_mm"]]}})
@example(raw={"solver": {"samples_per_revolution": 0}})
@example(raw={"contact": {"conformity": 0.0}})  # a clearance key without the clearance model
def test_loader_rejects_bad_configs_with_one_line_naming_the_key(raw, tmp_path_factory):
    path = Path(tmp_path_factory.mktemp("cfg")) / "study.toml"
    path.write_text(_toml(raw))
    try:
        study = config.load(path)
    except config.ConfigError as e:
        msg = str(e)
        assert "\n" not in msg
        # the key as written, or its parameter name without the unit suffix
        named = [k for body in raw.values() for k in body
                 if k in msg or k.rsplit("_", 1)[0] in msg] + [s for s in raw if f"[{s}]" in msg]
        assert named, msg  # names the key or section
        assert any(w in msg for w in ("allowed", "expected", "did you mean", "must")), msg
        return
    # accepted: every resolved number is finite (no NaN slips through to a result)
    for section in ("joint", "errors", "tolerances"):
        for k, v in study.resolved[section].items():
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
