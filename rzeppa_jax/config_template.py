"""``rzeppa init-config``: a commented TOML template of every key with its unit, default and
what it accepts, written from ``config_keys.KEYS`` (the table the loader checks against)."""

from __future__ import annotations

from .config_keys import ALLOCATION_TABLES, SECTIONS, keys_of


def toml_value(v) -> str:
    """A default as TOML writes it (None: no value)."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{}"
    return repr(v)


def template() -> str:
    """A commented TOML template: per key, what it means, its unit and what it accepts, then
    the key at its default.  Keys commented out: those without a default, the clearance
    model's (the paper's springs refuse them), and the error lists (they would override a
    ``case``)."""
    lines = ["# rzeppa_jax study configuration (engineering units; SI inside).",
             "# Every key is optional; the values below are the defaults."]
    for section in SECTIONS:
        lines += ["", f"[{section}]"]
        tables = []
        for k in keys_of(section):
            name = k.name
            unit = "" if k.unit == "-" else f" [{k.unit}]"
            if name in ALLOCATION_TABLES:
                tables.append(k)
                continue
            off = (k.default is None or (section == "contact" and name != "model")
                   or (section == "errors" and name != "case"))
            value = toml_value(0.9 if name == "confidence" else k.default)
            lines += [f"# {k.doc}{unit}; allowed: {k.allowed}",
                      f"{'# ' if off else ''}{name} = {value}"]
        for k in tables:
            lines += ["", f"# [{section}.{k.name}]  {k.doc}; allowed: {k.allowed}"]
            lines.append(f"# cage_flatness_mm = {'{ a = 0.5, b = 0.1 }' if k.name == 'cost_coefficients' else '0.005'}")
    return "\n".join(lines) + "\n"


def reference() -> str:
    """The configuration reference (Markdown): one table per section, every key the loader
    accepts with its unit, default, what it accepts and what it means.  The documentation's
    "Configuration reference" page is this text, written when the site is built."""
    out = []
    for section in SECTIONS:
        out += [f"## `[{section}]`", "", "| key | unit | default | allowed | meaning |",
                "|---|---|---|---|---|"]
        for k in keys_of(section):
            key = f"`[{section}.{k.name}]`" if k.name in ALLOCATION_TABLES else f"`{k.name}`"
            default = "unset" if k.default is None else f"`{toml_value(k.default)}`"
            cells = [key, k.unit, default, k.allowed, k.doc]
            out.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        out.append("")
    return "\n".join(out)
