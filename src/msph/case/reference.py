"""The case-file reference (``docs/case-reference.md``), generated from the schema of
:mod:`msph.case`.

Walks the pydantic models from :class:`msph.case.Case` (``model_fields``: annotations,
descriptions, defaults, constraints, ``Literal`` choices, nested models) and renders one
Markdown section per TOML table with a row per key. Descriptions end with ``, unit`` (or
``: unit``); the unit column is read from there and the description is shown as written.
The output is deterministic (no paths, no dates), so a test compares it with the file::

    python -m msph.case.reference                                  # print it
    python -m msph.case.reference --write docs/case-reference.md   # regenerate the file
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import annotated_types as at
from pydantic import BaseModel

from .. import case as casemod

__all__ = ["case_reference", "sections", "unit_of", "main"]

WRITE_HINT = "python -m msph.case.reference --write docs/case-reference.md"

# Cross-key rules enforced by the models' validators (they cannot be read from the
# annotations); shown under the section of their model.
RULES: dict[type, list[str]] = {
    casemod.Case: [
        "probe positions need one coordinate per dimension and must lie inside the body",
        "`time.dt` must not exceed `time.end`",
        "with a `[laser]`: `material.virgin.absorptance` and `material.char.absorptance` are "
        "needed (and `extinction` with `laser.absorption = \"volume\"`); `laser.power` only in "
        "3-D (else `laser.peak_intensity`); `laser.centre` has d - 1 coordinates on the front "
        "face; `laser.radius` at least the particle spacing and at most 100 times the body's width",
        "a moving beam (`laser.velocity` with d - 1 components, or `laser.path` rows "
        "[t, d - 1 coordinates]) needs a 2-D or 3-D body and a gaussian or top-hat profile, and "
        "its centre must stay on the front face while the beam is on (from `laser.on` to "
        "`laser.off` or `time.end`); a path starts at its first point (no `laser.centre`); "
        "`laser.incidence` > 0 only with `laser.absorption = \"surface\"`",
        "with `[ablation]`: `ablation.temperature` above `initial_temperature`, and a front face "
        "that is not of type `temperature`",
    ],
    casemod.LayerSpec: [
        "the layers' thicknesses add up to the body's depth (`geometry.lengths`, last entry); every "
        "interface (between plies too) lies on a particle plane: each layer and each ply is a whole "
        "number of spacings along z thick",
        "the first layer has no `contact_conductance` (it applies to the interface in front of a "
        "layer); `layup` or `ply_angle_deg`, not both",
        "principal axes turn only about z, by any angle (a quasi-isotropic `layup = \"[0/45/90/-45]s\"` "
        "is valid; a beam kept on a lateral face of a body with plies turned against it is warned "
        "about: such a face is not a symmetry plane); `eta = 0` in every layer of a body of several "
        "layers",
        "with a `[laser]` each layer's material needs `absorptance` (and `extinction` for volume "
        "absorption); `ablation.temperature` above every layer's `initial_temperature`",
    ],
    casemod.GeometrySpec: [
        "`lengths` has `dim` entries; give exactly one of `spacing` or `counts` (`dim` entries, "
        "each >= 2); each length is a whole multiple of the spacing",
        "the spacings may differ per axis, but the interior stencil (h = `h_over_dx` times the "
        "largest spacing) may have at most 20,000 points: keep them within a factor of about 10",
    ],
    casemod.MaterialSpec: [
        "`char.density` <= `virgin.density`; the reactions' `drho` add up to "
        "`virgin.density - char.density` (no reactions if they are equal)",
        "both phases use `k`, or both use `k_principal`",
        "`eta != 0` needs `gas.molar_mass`; `rotation` must be orthonormal",
    ],
    casemod.PhaseSpec: [
        "give exactly one of `k` or `k_principal`",
        "`cp`, `k`, `k_principal`, `extinction` > 0; `emissivity`, `absorptance` in [0, 1]",
    ],
    casemod.GasSpec: ["give exactly one of `h` (a table) or `cp`"],
    casemod.FaceBC: [
        "`type = \"temperature\"` needs `temperature` (> 0) and takes no `flux`, `h_conv` or "
        "`radiation`; `temperature` is only for that type",
        "`type = \"adiabatic\"` takes no `flux`, `h_conv` or `radiation` (use `type = \"flux\"`)",
    ],
    casemod.BoundarySpec: [
        "`x_min`, `x_max` exist in 2-D and 3-D, `y_min`, `y_max` in 3-D; a 1-D body has no "
        "`sides`",
    ],
    casemod.LaserSpec: [
        "give exactly one of `power` or `peak_intensity`; a `uniform` beam takes "
        "`peak_intensity`, the others need `radius`",
        "`pulsed` needs `repetition_rate` and `pulse_length` (at most one period); `table` "
        "needs `table` (factors >= 0); `off` after `on`",
    ],
}

# Keys that are not model fields: the material preset (resolved before validation).
PRESET_NOTE = (
    "`material` may instead be the name of a preset, `material = \"gfrp_epoxy\"`, or a table "
    "with `preset = \"NAME\"` whose other keys override the preset's (merged table by table), "
    "e.g. `[material]` `preset = \"tacot\"` with `[material.virgin]` `emissivity = 0.85`.")

_SCALARS = {float: "number", int: "integer", str: "string", bool: "boolean"}
_PLURAL = {"number": "numbers", "integer": "integers", "string": "strings", "boolean": "booleans"}
_UNIT_WORDS = {"K", "s", "m", "kg", "W", "J", "mol", "Hz", "Pa", "N", "degrees"}


# ---------------------------------------------------------------------------------------------
# reading the schema


@dataclass
class Row:
    key: str
    type: str
    unit: str
    default: str
    constraints: str
    description: str


@dataclass
class Section:
    paths: list[str]  # TOML table headers, e.g. ["[material.virgin]", "[material.char]"]
    model: type | None
    doc: str = ""
    rules: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    rows: list[Row] = field(default_factory=list)

    @property
    def title(self) -> str:
        return ", ".join(f"`{p}`" for p in self.paths) if self.paths else "Top level"


def _strip(tp):
    """Annotated[X, ...] -> X."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _union_args(tp):
    tp = _strip(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(tp) if a is not type(None)]
    return [tp]


def _is_model(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _is_row(tp) -> bool:
    """An [x, value] pair: Annotated[list[float], min_length=2, max_length=2]."""
    if typing.get_origin(tp) is not typing.Annotated:
        return False
    base, *meta = typing.get_args(tp)
    lens = {type(m).__name__: m for info in meta for m in getattr(info, "metadata", [])}
    return (typing.get_origin(base) is list and typing.get_args(base) == (float,)
            and getattr(lens.get("MinLen"), "min_length", None) == 2
            and getattr(lens.get("MaxLen"), "max_length", None) == 2)


def _nested_model(tp):
    """(model, is_list) if the field holds a model (optionally) or a list of models."""
    for a in _union_args(tp):
        if _is_model(a):
            return a, False
        if typing.get_origin(a) is list and _is_model(_strip(typing.get_args(a)[0])):
            return _strip(typing.get_args(a)[0]), True
    return None, False


def type_text(tp, description: str = "") -> str:
    """A human-readable type: ``number or table [[T (K), value], ...]``."""
    x = "t (s)" if "t (s)" in description else "T (K)"  # time tables say so in their description

    def render(t) -> str:
        if typing.get_origin(t) is list and t is not list and _is_row(typing.get_args(t)[0]):
            return f"table [[{x}, value], ...]"
        t = _strip(t)
        origin = typing.get_origin(t)
        if origin in (typing.Union, types.UnionType):
            return " or ".join(render(a) for a in typing.get_args(t) if a is not type(None))
        if origin is typing.Literal:
            kinds = {type(v) for v in typing.get_args(t)}
            return "integer" if kinds == {int} else "string"
        if origin is list:
            item = typing.get_args(t)[0]
            if _is_row(item):
                return f"table [[{x}, value], ...]"
            if _is_model(_strip(item)):
                return "array of tables"
            inner = render(item)
            if inner in _PLURAL:
                return f"array of {_PLURAL[inner]}"
            if inner.startswith("array of "):
                return f"array of arrays of {inner.removeprefix('array of ')}"
            return f"array, each entry a {inner}"
        if origin is dict:
            return f"table of name = {render(typing.get_args(t)[1])}"
        if _is_model(t):
            return "table"
        return _SCALARS.get(t, getattr(t, "__name__", str(t)))

    return render(tp)


def _segments(text: str) -> list[str]:
    """Split at ", ", ": " and "; " outside brackets and parentheses."""
    out, depth, start = [], 0, 0
    for k, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        elif ch in ",:;" and depth == 0 and text[k + 1:k + 2] == " ":
            out.append(text[start:k])
            start = k + 2
    out.append(text[start:])
    return [s.strip() for s in out]


def _is_unit(s: str) -> bool:
    if s == "-":
        return True
    if not s or not re.fullmatch(r"[A-Za-z0-9^/() -]+", s):
        return False
    words = re.findall(r"[A-Za-z]+", s)
    return bool(words) and all(w in _UNIT_WORDS for w in words)


def unit_of(description: str) -> str:
    """The unit a description states (``density, kg/m^3`` -> ``kg/m^3``; ``-`` for a
    dimensionless number), or "" if none: the last segment (split at ", ", ": ", "; ") that is
    a unit once trailing remarks in parentheses are dropped, or a trailing ``[unit]``."""
    found = ""
    for seg in _segments(description or ""):
        bare = seg
        while re.search(r"\s*\([^()]*\)$", bare) and not _is_unit(bare):
            bare = re.sub(r"\s*\([^()]*\)$", "", bare)
        m = re.search(r"\[([^\[\]]+)\]$", bare)
        if _is_unit(bare):
            found = bare
        elif m and _is_unit(m.group(1)):
            found = m.group(1)
    return found


def _toml(v) -> str:
    if isinstance(v, BaseModel):
        items = ", ".join(f"{k} = {_toml(getattr(v, k))}" for k in type(v).model_fields
                          if k in v.model_fields_set)
        return "{ " + items + " }" if items else "{}"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }" if v else "{}"
    return repr(v)


def default_text(info) -> str:
    if info.is_required():
        return "required"
    if info.default_factory is not None:
        return f"`{_toml(info.default_factory())}`"
    if info.default is None:
        return "not set"
    return f"`{_toml(info.default)}`"


_BOUNDS = [(at.Gt, "gt", "> {}"), (at.Ge, "ge", "≥ {}"), (at.Lt, "lt", "< {}"),
           (at.Le, "le", "≤ {}")]


def constraints_text(info) -> str:
    parts = []
    meta = list(info.metadata)
    lo = next((m.min_length for m in meta if isinstance(m, at.MinLen)), None)
    hi = next((m.max_length for m in meta if isinstance(m, at.MaxLen)), None)
    for m in meta:
        for cls, attr, fmt in _BOUNDS:
            if isinstance(m, cls):
                parts.append(fmt.format(_num(getattr(m, attr))))
    if lo is not None and lo == hi:
        parts.append(f"{lo} entries")
    else:
        if lo is not None:
            parts.append(f"at least {lo} entries")
        if hi is not None:
            parts.append(f"at most {hi} entries")
    for a in _union_args(info.annotation):
        if typing.get_origin(a) is typing.Literal:
            parts.append("one of " + ", ".join(f"`{_toml(v)}`" for v in typing.get_args(a)))
    return "; ".join(parts)


def _num(v) -> str:
    return repr(v) if not isinstance(v, float) or v != int(v) else str(int(v))


def _slug(title: str) -> str:
    """GitHub's heading anchor."""
    s = re.sub(r"[^\w\- ]", "", title.lower())
    return s.replace(" ", "-")


def sections() -> list[Section]:
    """The sections of the reference, depth first from :class:`~msph.case.Case` in field order."""
    out: list[Section] = []

    def visit(model, paths: list[str], prefix: str):
        doc = (model.__dict__.get("__doc__") or "").strip()
        sec = Section(paths=paths, model=model, doc=" ".join(doc.split()),
                      rules=list(RULES.get(model, [])))
        out.append(sec)
        # sub-tables in field order; fields holding the same model share one section
        children: list[list] = []  # [model, field names, is_list] or [None, name, info]
        for name, info in model.model_fields.items():
            desc = info.description or ""
            ttext = type_text(info.annotation, desc)
            sub, as_list = _nested_model(info.annotation)
            if sub is not None:
                group = next((c for c in children if c[0] is sub and c[2] == as_list), None)
                if group is None:
                    children.append([sub, [name], as_list])
                else:
                    group[1].append(name)
                if sub is casemod.MaterialSpec and model is not casemod.Case:
                    # documented once, under [material] (a layer's material has the same keys)
                    children.pop()
                    ttext += ", the keys of {[material]}"
                else:
                    ttext += f", see {{[[{prefix}{name}]]}}" if as_list else f", see {{[{prefix}{name}]}}"
                if sub is casemod.MaterialSpec:
                    ttext += ", or string (a preset name)"
            elif typing.get_origin(_strip(info.annotation)) is dict:
                children.append([None, name, info])
                ttext += f", see {{[{prefix}{name}]}}"
            sec.rows.append(Row(name, ttext, unit_of(desc), default_text(info),
                                constraints_text(info), desc))
        if model is casemod.MaterialSpec:  # resolved before validation, not a model field
            presets = sorted(casemod.material_presets())
            sec.notes.append(PRESET_NOTE)
            sec.rows.insert(0, Row("preset", "string", "", "not set",
                                   "one of " + ", ".join(f'`"{p}"`' for p in presets),
                                   "material preset whose values the other keys override"))
        for sub, names, extra in children:
            if sub is None:  # a table of free names (probes)
                info = extra
                value = typing.get_args(_strip(info.annotation))[1]
                s = Section(paths=[f"[{prefix}{names}]"], model=None,
                            doc="Any number of entries `NAME = ...` (the names are free).")
                s.rows.append(Row("NAME", type_text(value, info.description),
                                  unit_of(info.description), "", "", info.description))
                out.append(s)
                continue
            sub_paths = [f"[[{prefix}{n}]]" if extra else f"[{prefix}{n}]" for n in names]
            # a grouped section's sub-tables are named after its first table
            visit(sub, sub_paths, f"{prefix}{names[0]}.")

    visit(casemod.Case, [], "")
    return out


def _md(text: str) -> str:
    return text.replace("|", "\\|").replace("<", "&lt;").replace("\n", " ")


def _link_targets(text: str, titles: dict[str, str]) -> str:
    """{[path]} -> a Markdown link to the section holding that table."""
    def repl(m):
        path = m.group(1)
        title = titles.get(path)
        return f"[`{path}`](#{_slug(title)})" if title else f"`{path}`"
    return re.sub(r"\{(\[\[?[^{}]+\]\]?)\}", repl, text)


def _described(paths: dict) -> list[tuple[str, str]]:
    rows = []
    for name in sorted(paths):
        try:
            with open(paths[name], "rb") as f:
                desc = tomllib.load(f).get("description", "")
        except (OSError, tomllib.TOMLDecodeError):  # pragma: no cover - shipped files parse
            desc = ""
        rows.append((name, desc))
    return rows


def case_reference() -> str:
    """The whole reference as Markdown (deterministic)."""
    secs = sections()
    titles = {p: s.title for s in secs for p in s.paths}
    lines = [
        "<!-- Generated from the schema in src/msph/case/schema.py by `" + WRITE_HINT + "`;",
        "     do not edit by hand (tests/test_docs.py checks that it is up to date). -->",
        "",
        "# Case-file reference",
        "",
        "A case is a TOML file (or a built-in case name) validated against the schema in "
        "`msph/case/schema.py`: unknown keys are refused, every problem is reported on its own line "
        "with its dotted key path (`msph check CASE`), and nothing is written.",
        "",
        "- Units are SI throughout: m, s, K, kg, W, J. The *unit* column is the one the "
        "description states; `-` is dimensionless.",
        "- *required* keys have no default. *not set* means the key is optional and absent by "
        "default; the description says what then applies.",
        "- A *table [[T (K), value], ...]* is an array of at least two `[x, value]` rows with x "
        "strictly increasing, interpolated linearly and held constant beyond its ends; x is the "
        "temperature T in K, or the time t in s where the type says *t (s)*.",
        "- Any key can be overridden from the command line by its dotted path, the value read as "
        "TOML: `msph run CASE --set time.end=5 --set \"boundary.front.flux=[[0, 1e5], [1, 0]]\"`.",
        "- The `front` face is z- (the irradiated one, depth z = 0), `back` is z+; "
        "1-D bodies are [z], 2-D [x, z], 3-D [x, y, z].",
        "",
        "Sections:",
        "",
    ]
    for s in secs:
        lines.append(f"- [{s.title}](#{_slug(s.title)})")
    lines += ["- [Material presets](#material-presets)", "- [Built-in cases](#built-in-cases)", ""]
    for s in secs:
        lines += [f"## {s.title}", ""]
        if s.doc:
            lines += [s.doc, ""]
        for note in s.notes:
            lines += [note, ""]
        lines += ["| key | type | unit | default | constraints | description |",
                  "|---|---|---|---|---|---|"]
        for r in s.rows:
            cells = [f"`{r.key}`", _link_targets(_md(r.type), titles), _md(r.unit) or "",
                     _md(r.default), _md(r.constraints), _md(r.description)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if s.rules:
            lines += ["Rules across keys:", ""]
            lines += [f"- {rule}" for rule in s.rules]
            lines.append("")
    lines += ["## Material presets", "",
              "Files in `src/msph/data/materials/`; use one with `material = \"NAME\"`.", "",
              "| name | description |", "|---|---|"]
    lines += [f"| `{n}` | {_md(d)} |" for n, d in _described(casemod.material_presets())]
    lines += ["", "## Built-in cases", "",
              "Files in `src/msph/data/cases/`: `msph run NAME`, `msph show-case NAME > my.toml` "
              "to copy one.", "", "| name | description |", "|---|---|"]
    lines += [f"| `{n}` | {_md(d)} |" for n, d in _described(casemod.builtin_cases())]
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m msph.case.reference",
                                description="Print (or write) the case-file reference.")
    p.add_argument("--write", metavar="PATH", help="write it to PATH (docs/case-reference.md)")
    args = p.parse_args(argv)
    text = case_reference()
    if args.write:
        Path(args.write).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
