"""Loading cases: TOML files and built-in cases (and the verification cases), material
presets, ``--set`` overrides, and validation into a :class:`~msph.case.Case` with every
problem reported."""


from __future__ import annotations

import copy
import re
import tomllib
from importlib import resources
from pathlib import Path

from pydantic import ValidationError

from .errors import CaseError, format_errors, key_path
from .schema import Case


def builtin_cases() -> dict[str, Path]:
    """{name: case file} of the built-in cases: ``data/cases/*.toml`` and the verification
    cases ``data/verification/<name>/case.toml`` (:mod:`msph.app.verification`)."""
    root = resources.files("msph") / "data" / "cases"
    out = {p.name.removesuffix(".toml"): Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}
    out.update(verification_cases())
    return out


def verification_cases() -> dict[str, Path]:
    """{name: case file} of the verification cases."""
    root = resources.files("msph") / "data" / "verification"
    return {p.name: Path(str(p)) / "case.toml" for p in root.iterdir() if (Path(str(p)) / "case.toml").is_file()}


def material_presets() -> dict[str, Path]:
    root = resources.files("msph") / "data" / "materials"
    return {p.name.removesuffix(".toml"): Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _resolve_material(raw: dict, problems: list[str], where: str = "", removed: list[str] | None = None) -> None:
    """A preset name (or a table with ``preset``) under ``raw["material"]`` replaced by the
    preset's table with the overrides merged in; every ``[[layers]]`` entry likewise. An
    unknown preset is a problem and its material is taken out (its key added to ``removed``)."""
    layers = raw.get("layers")
    if not where and isinstance(layers, list):
        for i, lay in enumerate(layers):
            if isinstance(lay, dict):
                _resolve_material(lay, problems, f"layers.{i}.", removed)
    mat = raw.get("material")
    preset = None
    if isinstance(mat, str):
        preset, over = mat, {}
    elif isinstance(mat, dict) and "preset" in mat:
        over = {k: v for k, v in mat.items() if k != "preset"}
        preset = mat["preset"]
    else:
        return
    presets = material_presets()
    if not isinstance(preset, str) or preset not in presets:
        problems.append(f"{where}material.preset: unknown material {preset!r} (presets: "
                        f"{', '.join(sorted(presets))})")
        raw.pop("material")
        if removed is not None:
            removed.append(f"{where}material")
        return
    with open(presets[preset], "rb") as f:
        raw["material"] = _deep_merge(tomllib.load(f), over)


def parse_value(text: str):
    """A --set value: a TOML value if it parses as one (number, bool, array, string in
    quotes), else the text itself."""
    try:
        parsed = tomllib.loads(f"v = {text}")
    except (tomllib.TOMLDecodeError, RecursionError):
        return text
    # 'v = 1\nw = 2' parses too: that is not one value
    return parsed["v"] if list(parsed) == ["v"] else text


def _key_parts(key: str) -> list[str] | None:
    """The names of a dotted --set key, quoted ones as TOML reads them (probes."x.5mm"); None
    if it is not a TOML key."""
    if '"' not in key and "'" not in key:
        return [p.strip() for p in key.split(".")]
    try:
        node = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        return None
    parts = []
    while isinstance(node, dict) and len(node) == 1:
        (name, node), = node.items()
        parts.append(name)
    return parts


def apply_overrides(raw: dict, overrides: list[str] | None) -> None:
    for item in overrides or []:
        if not isinstance(item, str) or "=" not in item:
            raise CaseError([f"--set {item!r}: expected KEY=VALUE (e.g. time.end=5)"], "command line")
        key, text = item.split("=", 1)
        parts = _key_parts(key)
        if not parts or not all(parts):
            raise CaseError([f"--set {item!r}: malformed key {key!r} (expected dotted names, "
                             f"e.g. time.end=5)"], "command line")
        node = raw
        for i, p in enumerate(parts):
            if isinstance(node, list):  # an entry of an array of tables: layers.1.thickness
                if not (p.isdigit() and int(p) < len(node)):
                    raise CaseError([f"--set {key_path(parts)}: {key_path(parts[:i])} has "
                                     f"{len(node)} entries (0 to {len(node) - 1}), not {p!r}"],
                                    "command line")
                p = int(p)
                if i == len(parts) - 1:
                    node[p] = parse_value(text.strip())
                    break
                node = node[p]
                continue
            if i == len(parts) - 1:
                node[p] = parse_value(text.strip())
                break
            if p == "material" and isinstance(node.get(p), str):
                node[p] = {"preset": node[p]}  # material = "preset": override its values
            cur = node.get(p, {})
            if not (isinstance(cur, dict) or (isinstance(cur, list) and all(isinstance(e, dict) for e in cur))):
                raise CaseError([f"--set {key_path(parts)}: {key_path(parts[:i + 1])} is "
                                 f"{cur!r}, not a table"], "command line")
            node = node.setdefault(p, {})


def load_raw(source: str | Path) -> tuple[dict, str]:
    """TOML text of a path or a built-in case name -> (dict, label); the label is the source
    as given (a path as the user typed it, or the built-in case's name), for messages."""
    src = str(source)
    cases = builtin_cases()
    path = Path(src)
    try:
        exists = path.exists()
    except (OSError, ValueError):  # a name no file can have (NUL, too long)
        exists = False
    if not exists and src in cases:
        path = cases[src]
    elif not exists:
        raise CaseError([f"no such case file or built-in case {src!r} (built-in: "
                         f"{', '.join(sorted(cases))})"], src)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f), src
    except tomllib.TOMLDecodeError as exc:
        # the offending line itself, so that the key (a duplicate one, say) is named
        line = ""
        m = re.search(r"at line (\d+)", str(exc))
        if m:
            try:
                text = Path(path).read_text(encoding="utf-8").splitlines()[int(m.group(1)) - 1].strip()
                line = f": {text[:120]!r}" if text else ""
            except (OSError, UnicodeDecodeError, IndexError):
                pass
        raise CaseError([f"malformed TOML: {exc}{line}"], src) from None
    except UnicodeDecodeError as exc:
        raise CaseError([f"malformed TOML: not UTF-8 text (byte {exc.object[exc.start:exc.start + 1]!r} "
                         f"at offset {exc.start})"], src) from None
    except RecursionError:
        raise CaseError(["malformed TOML: arrays or tables nested too deeply"], src) from None
    except OSError as exc:
        raise CaseError([f"cannot read: {exc.strerror}"], src) from None


def validate(raw: dict, label: str | None = None) -> Case:
    """A raw case (as read from TOML) -> :class:`Case`; :class:`CaseError` lists every problem,
    labelled ``label`` (the case file or built-in name it came from; default: its name)."""
    if label is None:
        name = raw.get("name") if isinstance(raw, dict) else None
        label = name if isinstance(name, str) and name.strip() else "case"
    if not isinstance(raw, dict):
        raise CaseError([f"(top level): a case is a table of keys, got {type(raw).__name__}"], label)
    problems: list[str] = []
    raw = copy.deepcopy(raw)
    removed: list[str] = []
    _resolve_material(raw, problems, removed=removed)
    try:
        case = Case.model_validate(raw)
    except ValidationError as exc:
        # a material taken out for its unknown preset (reported above) is not 'required' too
        problems.extend(p for p in format_errors(exc) if not any(p.startswith(f"{k}: Field required") for k in removed))
        raise CaseError(problems, label) from None
    if problems:
        raise CaseError(problems, label)
    case._source = label
    return case


def load(source: str | Path, overrides: list[str] | None = None) -> Case:
    """Load and validate a case (a path or a built-in name), with dotted-key overrides
    (``["time.end=5"]``). Raises :class:`CaseError` listing every problem, labelled with
    ``source`` as given."""
    raw, label = load_raw(source)
    try:
        apply_overrides(raw, overrides)
    except CaseError as exc:
        exc.source = label
        raise
    return validate(raw, label)
