"""The documentation's configuration reference (``config_template.reference()``, written into
docs/configuration.md when the site is built) against the loader's behaviour: every key the
loader accepts is listed, with a unit, the default the loader resolves, and the range it
enforces; no listed key is refused."""

from __future__ import annotations

import re

import pytest

from rzeppa_jax import config
from rzeppa_jax.config_template import reference, toml_value

ROW = re.compile(r"^\| `(?:\[(\w+)\.(\w+)\]|(\w+))` \| (.*?) \| (.*?) \| (.*?) \| (.*) \|$")


def _rows():
    """(section, key, unit, default, allowed) as the page prints them."""
    section, rows = None, []
    for line in reference().splitlines():
        m = re.match(r"^## `\[(\w+)\]`$", line)
        if m:
            section = m.group(1)
            continue
        m = ROW.match(line)
        if m:
            key = m.group(2) or m.group(3)
            assert m.group(1) in (None, section)
            rows.append((section, key, m.group(4), m.group(5), m.group(6).replace("\\|", "|")))
    return rows


ROWS = _rows()
LISTED = {(s, k) for s, k, *_ in ROWS}


def _base(section, key):
    """The smallest file that can hold the key (the clearance keys need their model)."""
    if section == "contact" and key != "model":
        return {"contact": {"model": "clearance"}}
    return {}


def _with(section, key, value):
    raw = _base(section, key)
    raw.setdefault(section, {})[key] = value
    return raw


def _default_of(section, key):
    return config.KEYS[(section, key)].default


def test_every_key_the_loader_accepts_is_listed_and_nothing_else():
    # the loader's acceptance, probed: every name of every section tried in every section;
    # the accepted ones must be exactly the listed ones
    names = {k for _, k in LISTED} | {s for s, _ in LISTED}
    for section in {s for s, _ in LISTED}:
        for name in names:
            raw = _with(section, name, _default_of(section, name)
                        if (section, name) in LISTED else 1.0)
            try:
                config.resolve(raw)
                accepted = True
            except config.ConfigError as e:
                accepted = "unknown key" not in str(e)
                assert (section, name) in LISTED or not accepted, str(e)
            assert accepted == ((section, name) in LISTED), (section, name)
    assert len(ROWS) == len(LISTED) == len(config.KEYS)  # one row per key, none twice


@pytest.mark.parametrize("section,key,unit,default,allowed", ROWS,
                         ids=[f"{s}.{k}" for s, k, *_ in ROWS])
def test_each_row_states_unit_default_and_range_as_the_loader_enforces(section, key, unit,
                                                                        default, allowed):
    # unit: the key's name carries it (the file's convention), or none ("-")
    suffix = key.rsplit("_", 1)[-1]
    expected = {"mm": "mm", "deg": "deg", "GPa": "GPa", "rpm": "rpm", "Nm": "N m",
                "m3": "kg/m^3", "m2": "kg m^2", "kg": "kg", "pct": "%"}.get(suffix, "-")
    assert unit == expected
    # default: what the loader resolves when the key is absent
    resolved = config.resolve(_base(section, key)).resolved[section][key]
    assert default == ("unset" if resolved is None else f"`{toml_value(resolved)}`")
    # allowed: the words of the loader's own refusal of a value of the wrong type
    wrong = "not-a-value" if not isinstance(resolved, str) else 3.5
    if key in config.ALLOCATION_TABLES:
        wrong = 3.5
    with pytest.raises(config.ConfigError) as e:
        config.resolve(_with(section, key, wrong))
    if key not in config.ALLOCATION_TABLES:
        assert str(e.value).endswith("allowed: " + allowed)
    # the range: just outside each stated bound refused, the bound itself as the bracket
    # says (the probes are relative steps of 1e-9, far below any physical meaning and far
    # above float64 rounding, so a bound printed wrong by any visible digit fails)
    m = re.search(r"([\[(])(-?[\d.e+]+), (-?[\d.e+]+)([\])])", allowed)
    if m:  # (articulation_deg's upper bound is 2 x groove_inclination_deg: in test_config)
        lo, hi = float(m.group(2)), float(m.group(3))
        eps = 1e-9 * max(1.0, abs(lo), abs(hi))

        def value(x):
            if section == "errors" or (section == "allocation" and key == "betas_deg"):
                return [x] * (6 if section == "errors" else 1)
            return x

        def ok(x):
            """Accepted, or refused by another rule than this range (a joint's fit, say)."""
            try:
                config.resolve(_with(section, key, value(x)))
                return True
            except config.ConfigError as err:
                assert "allowed: " in str(err)
                return not str(err).endswith("allowed: " + allowed)

        assert not ok(lo - eps) and not ok(hi + eps)
        assert ok(lo + eps) and ok(hi - eps)
        assert ok(lo) == (m.group(1) == "[")
        assert ok(hi) == (m.group(4) == "]")
    m = re.search(r"an integer >= (\d+)", allowed)
    if m:
        n = int(m.group(1))
        with pytest.raises(config.ConfigError):
            config.resolve(_with(section, key, n - 1))
        config.resolve(_with(section, key, n))
