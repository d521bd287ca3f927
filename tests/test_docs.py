"""The documentation generated from code stays in step with it: docs/case-reference.md is
exactly what the schema of msph/case.py renders, and every key of the schema has a described
row in it."""

import subprocess
import sys
import typing
from pathlib import Path

from pydantic import BaseModel

from msph import case as casemod
from msph.reference import WRITE_HINT, case_reference, unit_of

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "case-reference.md"


def _models_in(tp):
    """Every pydantic model inside an annotation (unions, lists, Annotated, dict values)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    return [m for a in typing.get_args(tp) for m in _models_in(a)]


def _schema():
    """(model, TOML header of its table or None for the top level), each model once, depth
    first in field order (the order in which the reference names a shared model's section)."""
    out, seen = [], set()

    def visit(model, header, prefix):
        if model in seen:
            return
        seen.add(model)
        out.append((model, header))
        for name, info in model.model_fields.items():
            as_list = typing.get_origin(info.annotation) is list or any(
                typing.get_origin(a) is list and _models_in(a) for a in typing.get_args(info.annotation))
            for sub in _models_in(info.annotation):
                path = f"{prefix}{name}"
                visit(sub, f"[[{path}]]" if as_list else f"[{path}]", f"{path}.")

    visit(casemod.Case, None, "")
    return out


def _sections(text):
    """{heading line: body} of the '## ' sections."""
    out, head = {}, None
    for line in text.splitlines():
        if line.startswith("## "):
            head = line
            out[head] = []
        elif head is not None:
            out[head].append(line)
    return {h: "\n".join(b) for h, b in out.items()}


def test_case_reference_is_up_to_date():
    assert REFERENCE.exists(), f"docs/case-reference.md is missing: run `{WRITE_HINT}`"
    current = REFERENCE.read_text(encoding="utf-8")
    assert current == case_reference(), (
        f"docs/case-reference.md differs from the schema in msph/case.py: run `{WRITE_HINT}`")


def test_every_field_has_a_row():
    text = case_reference()
    sections = _sections(text)
    models = _schema()
    assert len(models) >= 12  # Case and its tables: the walk did reach the nested models
    missing = []
    for model, header in models:
        want = "## Top level" if header is None else f"`{header}`"
        found = [body for head, body in sections.items() if want in head]
        assert found, f"no section for {model.__name__} ({want}) in the case reference"
        for name in model.model_fields:
            if f"\n| `{name}` |" not in "\n" + found[0]:
                missing.append(f"{model.__name__}.{name} (section {want})")
    assert not missing, "fields without a row in the case reference: " + ", ".join(missing)
    # tables of free names (probes) have their own section
    assert "## `[probes]`" in text


def test_every_field_is_described():
    empty = [f"{model.__name__}.{name}" for model, _ in _schema()
             for name, info in model.model_fields.items() if not (info.description or "").strip()]
    assert not empty, "fields without a description in msph/case.py: " + ", ".join(empty)


def test_reference_names_presets_and_cases():
    text = case_reference()
    for name in [*casemod.material_presets(), *casemod.builtin_cases()]:
        assert f"| `{name}` |" in text
    assert str(ROOT) not in text  # deterministic: no paths of this machine


def test_unit_of_descriptions():
    assert unit_of("density, kg/m^3") == "kg/m^3"
    assert unit_of("total hemispherical emissivity, -") == "-"
    assert unit_of("pre-exponential factor, 1/s (K^-n/s if n != 0)") == "1/s"
    assert unit_of("prescribed temperature (type = temperature): K, or [[t (s), T (K)], ...]") == "K"
    assert unit_of("principal conductivities [k1, k2, k3], W/(m K): k1 along the fibres") == "W/(m K)"
    assert unit_of("kg/mol (needed only if eta != 0)") == "kg/mol"
    assert unit_of("name = position [m] (d coordinates)") == "m"
    assert unit_of("free text, sources") == ""
    assert unit_of("smoothing length / spacing") == ""


def test_reference_command(tmp_path):
    out = tmp_path / "ref.md"
    r = subprocess.run([sys.executable, "-m", "msph.reference", "--write", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert out.read_text(encoding="utf-8") == case_reference()


def test_relative_links_resolve():
    """Links between the README and docs/*.md point at files that exist."""
    import re

    bad = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            if target.startswith(("http://", "https://", "#", "mailto:")):
                continue
            path = target.split("#", 1)[0]
            if not (page.parent / path).exists():
                bad.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not bad, "broken links: " + ", ".join(bad)
