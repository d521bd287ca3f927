"""The documentation generated from code stays in step with it: docs/case-reference.md is
exactly what the schema of msph/case/schema.py renders, and every key of the schema has a described
row in it."""

import re
import subprocess
import sys
import typing
from pathlib import Path

from pydantic import BaseModel

from msph import case as casemod
from msph.case.reference import WRITE_HINT, case_reference, unit_of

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
        f"docs/case-reference.md differs from the schema in msph/case/schema.py: run `{WRITE_HINT}`")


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
    assert not empty, "fields without a description in msph/case/schema.py: " + ", ".join(empty)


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
    r = subprocess.run([sys.executable, "-m", "msph.case.reference", "--write", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert out.read_text(encoding="utf-8") == case_reference()


def _anchors(page) -> set[str]:
    """The anchors GitHub gives a page's headings: the text lowercased, every character but
    letters, digits, spaces, hyphens and underscores dropped, spaces made hyphens (a repeated
    heading gets -1, -2, ...)."""
    import re

    seen: dict[str, int] = {}
    out = set()
    in_code = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            in_code = not in_code
        m = None if in_code else re.match(r"#{1,6} (.*)", line)
        if not m:
            continue
        slug = "".join(ch for ch in m.group(1).strip().lower() if ch.isalnum() or ch in " -_").replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_relative_links_resolve():
    """Links between the README and docs/*.md point at files that exist, and at headings that
    exist in them (#anchor)."""
    import re

    bad = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            path, _, anchor = target.partition("#")
            dest = page if not path else page.parent / path
            if not dest.exists():
                bad.append(f"{page.relative_to(ROOT)} -> {target}")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{page.relative_to(ROOT)} -> {target} (no such heading)")
    assert not bad, "broken links: " + ", ".join(bad)


TUTORIAL = ROOT / "docs" / "tutorial.md"


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_tutorial_case_file_is_the_builtin_with_the_edits_it_names(tmp_path):
    """The whole my.toml of tutorial §3 is a valid case, it is gfrp-laser-small with exactly
    the edits the tutorial describes, and its output interval resolves the pulses (the
    case's own interval would not: that is the trap the tutorial explains)."""
    text = TUTORIAL.read_text(encoding="utf-8")
    blocks = [b.split("```", 1)[0] for b in text.split("```toml\n")[1:]]
    whole = [b for b in blocks if b.startswith("# A quick look at gfrp-laser")]
    assert len(whole) == 1, "tutorial §3 shows my.toml as a whole file"
    f = tmp_path / "my.toml"
    f.write_text(whole[0])
    mine = casemod.load(str(f))
    builtin = casemod.load("gfrp-laser-small")
    a, b = _flat(mine.model_dump()), _flat(builtin.model_dump())
    changed = {k for k in a.keys() | b.keys() if a.get(k) != b.get(k)}
    changed = {"boundary.back" if k.startswith("boundary.back.") else k for k in changed}
    assert changed == {
        "laser.radius", "laser.power", "laser.temporal", "laser.repetition_rate",
        "laser.pulse_length", "boundary.back", "probes.depth_0p5mm", "time.end",
        "output.interval", "material.virgin.absorptance"}, changed
    assert casemod.pulse_sampling_warnings(mine) == []
    assert casemod.pulse_sampling_warnings(casemod.load(str(f), ["output.interval=0.1"]))


def test_tutorial_material_trap_is_real(tmp_path):
    """What the tutorial warns about: the [material] table written where the line
    material = "gfrp_epoxy" was takes the next line into [material.virgin]."""
    import pytest

    src = casemod.builtin_cases()["gfrp-laser-small"].read_text()
    assert 'material = "gfrp_epoxy"\ninitial_temperature' in src
    f = tmp_path / "trap.toml"
    f.write_text(src.replace('material = "gfrp_epoxy"\n',
                             '[material]\npreset = "gfrp_epoxy"\n[material.virgin]\nabsorptance = 0.9\n'))
    with pytest.raises(casemod.CaseError) as exc:
        casemod.load(str(f))
    assert "material.virgin.initial_temperature: unknown key (got 298.0)" in exc.value.problems
    assert "material.virgin.initial_temperature: unknown key" in TUTORIAL.read_text(encoding="utf-8")


def test_history_columns_documented():
    """README and the tutorial name every column of history.csv, and no other."""
    import re

    from msph.solver import HISTORY_COLUMNS

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    part = readme[readme.index("- `history.csv`"):readme.index("- `run.json`")]
    named = re.findall(r"`([a-zA-Z_]+)`", part)
    assert [n for n in named if n != "history.csv"] == HISTORY_COLUMNS
    tut = TUTORIAL.read_text(encoding="utf-8")
    table = tut[tut.index("**`history.csv`**"):tut.index("**`run.json`**")]
    rows = re.findall(r"^\| `([a-zA-Z_]+)` \|", table, flags=re.M)
    assert rows == HISTORY_COLUMNS


def test_exit_codes_documented():
    """The exit codes msph returns, --stop-after's 4 included, in the README, the tutorial and
    msph --help."""
    from msph.app.cli import EPILOG

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    tut = TUTORIAL.read_text(encoding="utf-8")
    assert "4 stopped by `--stop-after`" in readme and "**4** stopped by `--stop-after`" in tut
    assert "4 stopped by --stop-after" in EPILOG
    for text in (readme, tut, EPILOG):
        for code in ("130", "143", "2 bad input", "3 numerical blow-up"):
            assert code in text.replace("**", ""), code


def test_every_code_name_in_equations_md_exists():
    """Every ``Class.member`` and ``module.member`` of msph named in docs/equations.md (the map
    from PHYSICS.md to the code) exists: a renamed method fails here, not in a reader's
    search. Class names are looked up in every msph module; module names are msph's
    modules (``laser`` is msph.physics.laser); other dotted names (case keys such as
    ``time.dt``, file names, scipy) are not code of msph and are skipped."""
    import importlib
    import inspect
    import pkgutil

    import msph

    modules = {}
    for info in pkgutil.walk_packages(msph.__path__, "msph."):
        if info.name.startswith("msph._"):
            continue
        modules[info.name] = importlib.import_module(info.name)
    short = {}  # a short name can be several modules (physics.ablation, solver.ablation)
    for name, m in modules.items():
        short.setdefault(name.rsplit(".", 1)[1], []).append(m)
    classes = {}
    for m in modules.values():
        for cname, obj in inspect.getmembers(m, inspect.isclass):
            if obj.__module__.startswith("msph"):
                classes.setdefault(cname, []).append(obj)
    text = (ROOT / "docs" / "equations.md").read_text()
    names = set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)\.([A-Za-z_][A-Za-z0-9_]*)`", text))
    def has(cls, attr):  # a class attribute, a dataclass field or an attribute set on self
        if hasattr(cls, attr) or attr in getattr(cls, "__annotations__", {}):
            return True
        try:
            return re.search(rf"\bself\.{attr}\b\s*(?::[^=]*)?=", inspect.getsource(cls)) is not None
        except (OSError, TypeError):
            return False

    def case_key(head, attr):  # a key of the case file, e.g. geometry.h_over_dx
        spec = casemod.Case.model_fields.get(head)
        model = typing.get_args(spec.annotation)[0] if spec and typing.get_args(spec.annotation) else (
            spec.annotation if spec else None)
        return isinstance(model, type) and issubclass(model, BaseModel) and attr in model.model_fields

    missing, checked = [], 0
    for head, attr in sorted(names):
        if attr in ("md", "py", "toml", "cpp", "hpp") or case_key(head, attr):
            continue
        if head in classes:
            checked += 1
            if not any(has(c, attr) for c in classes[head]):
                missing.append(f"{head}.{attr}")
        elif head in short:
            checked += 1
            if not any(hasattr(m, attr) for m in short[head]):
                missing.append(f"{head}.{attr}")
    assert checked > 40
    assert not missing, f"docs/equations.md names code that does not exist: {missing}"
