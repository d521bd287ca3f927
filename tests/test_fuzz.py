"""Property-based robustness of case input (hypothesis).

Whatever the case file or ``--set`` override -- random bytes, random text, a built-in case with
keys deleted, added, retyped or rows swapped -- validation ends in a :class:`Case` or a
:class:`CaseError` whose every line names a key path, and the command line in exit code 0, 2
(a message naming the key, nothing written) or 3 (a numerical blow-up, with a message): never
a traceback, a crash or a hang.

Bounded so that the file runs in well under a minute on two cores; ``MSPH_FUZZ_SCALE=10``
multiplies every example count for a longer hunt. Valid mutants are only run when they are
small (a few hundred particles, a few dozen steps).
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import re
import tempfile
import time
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import note as _note
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from msph import case as casemod
from msph.case import errors
from msph.app import cli

SCALE = float(os.environ.get("MSPH_FUZZ_SCALE", "1"))
settings.register_profile(
    # derandomize: the same examples on every CI run (main stays green); MSPH_FUZZ_SCALE
    # and a random seed (HYPOTHESIS_SEED unset, derandomize off) for exploratory runs
    "msph-fuzz", deadline=None, print_blob=True, database=None,  # failures print their blob
    derandomize=os.environ.get("MSPH_FUZZ_RANDOM", "") == "",
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                           HealthCheck.data_too_large, HealthCheck.filter_too_much])
FUZZ = settings.get_profile("msph-fuzz")


def note(text: str) -> None:
    """hypothesis.note, also callable from the plain tests."""
    if currently_in_test_context():
        _note(text)


def examples(n: int) -> int:
    return max(1, int(n * SCALE))


# ----------------------------------------------------------------------------------------------
# the cases mutated: built-in cases made tiny (a valid mutant runs in a fraction of a second)

#: gfrp-laser-small on 4 x 4 x 4 particles (spacing 3.3 mm: the beam radius must exceed it),
#: 5 steps.
TINY_GFRP = ["geometry.counts=[4,4,4]", "laser.radius=4e-3", "time.end=0.01",
             "output.interval=0.004"]
#: tacot-tc1 (1-D, prescribed surface temperature) on 21 particles, 5 steps.
TINY_TACOT = ["geometry.spacing=2.5e-3", "time.end=0.01"]


def _tiny(name, overrides):
    raw, _ = casemod.load_raw(name)
    casemod.apply_overrides(raw, overrides)
    return raw


def _inline_material(raw):
    raw = copy.deepcopy(raw)
    with open(casemod.material_presets()[raw["material"]], "rb") as f:
        raw["material"] = tomllib.load(f)
    return raw


def _two_d(raw):
    """gfrp-laser-small as a 2-D section (x, z) on 6 x 6 particles: a pulsed beam given by its
    peak intensity, convective sides, a prescribed-temperature back face, Heun steps."""
    raw = copy.deepcopy(raw)
    raw["name"] = "gfrp-2d"
    raw["geometry"] = {"dim": 2, "lengths": [0.01, 0.01], "counts": [6, 6], "h_over_dx": 1.2,
                       "kernel": "cubic_spline"}
    raw["laser"] = {"profile": "gaussian", "radius": 4e-3, "peak_intensity": 2e5,
                    "temporal": "pulsed", "repetition_rate": 500.0, "pulse_length": 1e-3}
    raw["probes"] = {"surface": [0.005, 0.0], "back": [0.005, 0.01]}
    raw["boundary"] = {"front": {"type": "flux", "radiation": True},
                       "sides": {"type": "flux", "h_conv": 10.0},
                       "back": {"type": "temperature", "temperature": 298.0}}
    raw["time"]["scheme"] = "heun"
    return raw


def _layered(raw):
    """tacot-tc1 on 21 particles as a stack: a gfrp_epoxy coating (a preset string, 10 mm)
    on the TACOT (40 mm) behind a contact conductance, at its own initial temperature."""
    raw = copy.deepcopy(raw)
    raw["name"] = "tacot-layers"
    raw["layers"] = [{"thickness": 0.01, "material": "gfrp_epoxy"},
                     {"thickness": 0.04, "contact_conductance": 1e4, "initial_temperature": 320.0}]
    return raw


def _graded(raw):
    """The layered tacot-tc1 with graded spacing: 1.25 mm planes through the coating, then 12
    spacings growing by 2 through the TACOT behind the contact (21 particles)."""
    raw = _layered(raw)
    raw["name"] = "tacot-graded"
    raw["layers"][0]["spacing"] = 1.25e-3
    raw["layers"][1].update(cells=12, grading=2.0)
    return raw


BASES = {
    "gfrp-preset": _tiny("gfrp-laser-small", TINY_GFRP),
    "gfrp-inline": _inline_material(_tiny("gfrp-laser-small", TINY_GFRP)),
    "gfrp-preset-table": {**_tiny("gfrp-laser-small", TINY_GFRP),
                          "material": {"preset": "gfrp_epoxy", "virgin": {"emissivity": 0.8}}},
    "gfrp-2d": _two_d(_tiny("gfrp-laser-small", TINY_GFRP)),
    "tacot-preset": _tiny("tacot-tc1", TINY_TACOT),
    "tacot-inline": _inline_material(_tiny("tacot-tc1", TINY_TACOT)),
    "tacot-layers": _layered(_tiny("tacot-tc1", TINY_TACOT)),
    "tacot-graded": _graded(_tiny("tacot-tc1", TINY_TACOT)),
}


def test_bases_are_valid_and_tiny():
    for name, raw in BASES.items():
        c = casemod.validate(raw, name)
        assert c.memory_estimate()[0] <= 100 and c.time.end / c.time.dt <= 5


def models():
    seen, todo = set(), [casemod.Case]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        for f in m.model_fields.values():
            kind, arg = errors._unwrap(f.annotation)
            while kind in ("list", "dict"):
                kind, arg = errors._unwrap(arg)
            if kind == "model":
                todo.append(arg)
    return seen


#: every key some table of a case may have: an 'unknown' key is none of these
ALL_FIELDS = {name for m in models() for name in m.model_fields} | {"preset"}


def model_at(path):
    """The pydantic model of the table at ``path`` of a case (None: not a model, e.g. probes
    or a value inside a union)."""
    kind, arg = "model", casemod.Case
    for p in path:
        if kind == "model":
            f = arg.model_fields.get(p) if isinstance(p, str) else None
            if f is None:
                return None
            kind, arg = errors._unwrap(f.annotation)
        elif kind in ("list", "dict"):
            kind, arg = errors._unwrap(arg)
        else:
            return None
    return arg if kind == "model" else None


# ----------------------------------------------------------------------------------------------
# writing a raw case back as TOML (no TOML writer among the dependencies)

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def toml_str(s: str) -> str:
    # JSON string escapes are TOML basic-string escapes; TOML also wants DEL escaped
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_key(k: str) -> str:
    return k if _BARE.fullmatch(k) else toml_str(k)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_dump(raw: dict) -> str:
    text = "".join(f"{toml_key(k)} = {toml_value(v)}\n" for k, v in raw.items())
    assert json.dumps(tomllib.loads(text)) == json.dumps(raw), "test's TOML writer"
    return text


# ----------------------------------------------------------------------------------------------
# checking outcomes

FILE_LEVEL = ("malformed TOML:", "cannot read:", "no such case file or built-in case")


def split_head(line: str) -> tuple[str, str]:
    """'key.path: message' -> (key path, message); a quoted key may hold ': '."""
    quote = None
    i = 0
    while i < len(line):
        c = line[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 1
            elif c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif line.startswith(": ", i):
            return line[:i], line[i + 2:]
        i += 1
    return line, ""


def names_key(line: str, raw=None) -> bool:
    """True if a problem line starts with a key path of the case (or is a file-level problem,
    or names a --set item)."""
    if line.startswith(FILE_LEVEL) or line.startswith("--set "):
        return True
    head, msg = split_head(line)
    if not msg:
        return False
    try:
        first = next(iter(tomllib.loads(f"{head} = 1")))
    except (tomllib.TOMLDecodeError, StopIteration):
        return False
    return first in casemod.Case.model_fields or (isinstance(raw, dict) and first in raw)


def assert_case_error(exc: casemod.CaseError, raw=None):
    assert exc.problems, "a CaseError lists its problems"
    for p in exc.problems:
        assert isinstance(p, str) and p.strip()
        assert names_key(p, raw), f"problem line names no key path: {p!r}"


def validate_outcome(raw):
    """validate(raw): a Case, or a CaseError naming key paths (returned)."""
    try:
        return casemod.validate(raw, "fuzz")
    except casemod.CaseError as exc:
        note(f"problems: {exc.problems}")
        assert_case_error(exc, raw)
        return exc


def raw_of(data: bytes):
    """The table a case file holds (None if it is not TOML)."""
    try:
        return tomllib.loads(data.decode())
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        return None


def cheap(c: casemod.Case, run: bool = False) -> bool:
    """Small enough to set up (and run) within the bounds of this file."""
    n = c.memory_estimate()[0]
    steps = c.time.end / c.time.dt
    return n <= 300 and (not run or steps <= 40)


@contextlib.contextmanager
def in_tmpdir():
    old = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="msph-fuzz-") as d:
        os.chdir(d)
        try:
            yield Path(d)
        finally:
            os.chdir(old)


def msph(capsys, *argv):
    """cli.main(argv) -> (rc, stdout, stderr); an argparse exit counts as its exit code."""
    capsys.readouterr()
    try:
        rc = cli.main(list(argv))
    except SystemExit as exc:  # argparse: usage error, exit 2, message on stderr
        rc = exc.code
    out, err = capsys.readouterr()
    note(f"rc {rc}\nstdout {out}\nstderr {err}")
    if currently_in_test_context():
        event(f"{argv[0]} exit {rc}")
    return rc, out, err


def assert_cli_outcome(rc, out, err, raw=None):
    assert "Traceback" not in err
    lines = err.splitlines()
    if rc == 0:
        return
    assert rc in (2, 3), f"exit code {rc}"
    assert lines, "a failure prints a message"
    if rc == 3:
        assert lines[0].startswith("error:") and ("blow-up" in err or "ablated" in err), err
        return
    if lines[0].startswith("usage:"):  # argparse
        assert any(line.startswith("msph") and "error:" in line for line in lines), err
        return
    assert lines[0].startswith("error:"), err
    if "problem(s):" in lines[0]:
        problems = [line[2:] for line in lines[1:] if line.startswith("  ")]
        assert problems, err
        for p in problems:
            assert names_key(p, raw), f"problem line names no key path: {p!r}"
    else:  # an OperatorError: the Taylor systems of the particle cloud
        assert "MSPH Taylor system" in err and "geometry.h_over_dx" in err, err


# ----------------------------------------------------------------------------------------------
# strategies

NUMBERS = st.one_of(
    st.floats(),
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from([0, -1, -1.0, 0.0, -0.0, 1e-300, 5e-324, 1e300, 1.7e308, math.nan,
                     math.inf, -math.inf, 10**12, 2**31, 2**63 - 1, 1, 2, 3, 4]),
)
WEIRD_KEYS = ["float", "int", "str", "bool", "list[float]", "a b", "a.b", "x: y", "ü", "0",
              "[0]", "", "-", "function-after[x]", 'q"uote', "new\nline"]
KEYS = st.one_of(
    st.from_regex(r"[a-z_][a-z0-9_]{0,10}", fullmatch=True),
    st.text(max_size=8),
    st.sampled_from(WEIRD_KEYS),
).filter(lambda k: k not in ALL_FIELDS)
SCALARS = st.one_of(
    NUMBERS, st.booleans(), st.text(max_size=12),
    st.sampled_from(["", "nan", "1.0", "true", "gfrp_epoxy", "tacot", "gaussian", "flux",
                     "temperature", "cubic_spline", "heun", "volume"]),
)
ROWS = st.lists(st.lists(NUMBERS, min_size=0, max_size=3), max_size=4)
VALUES = st.one_of(
    SCALARS, ROWS,
    st.builds(list), st.builds(dict),  # fresh objects: a shared {} would end up inside itself
    st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                  st.dictionaries(KEYS, inner, max_size=3)),
                 max_leaves=6),
)


def paths(node, prefix=()):
    """(path, value) of every key and list item below ``node``."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append((prefix + (k,), v))
        out += paths(v, prefix + (k,))
    return out


def node_at(raw, path):
    for p in path:
        raw = raw[p]
    return raw


#: the choices of every Literal key (a string leaf is swapped for one of them)
CHOICES = ["euler", "heun", "gaussian", "top_hat", "uniform", "surface", "volume", "continuous",
           "pulsed", "table", "adiabatic", "temperature", "flux", "cubic_spline", "wendland_c2",
           "quintic_spline", "gfrp_epoxy", "tacot"]
FACTORS = [0.5, 2.0, 0.9, 1.1, 10.0, 0.1, 1e3, 1e-3, 0.0, -1.0, 1e6]


def perturbed(draw, old):
    """A plausible value near ``old``: a number scaled, a choice swapped, a bool flipped."""
    if isinstance(old, bool):
        return not old
    if isinstance(old, int):
        return max(0, int(old * draw(st.sampled_from([0.5, 2, 1, 0, 3]))) + draw(st.integers(-1, 1)))
    if isinstance(old, float):
        return old * draw(st.sampled_from(FACTORS))
    if isinstance(old, str):
        return draw(st.sampled_from(CHOICES))
    return old


@st.composite
def mutants(draw):
    """(base name, mutated raw case, unknown keys added as [(table path, key)])."""
    name = draw(st.sampled_from(sorted(BASES)))
    raw = copy.deepcopy(BASES[name])
    added = []
    for kind in draw(st.lists(st.sampled_from(["delete", "unknown", "replace", "swap", "perturb"]),
                              min_size=1, max_size=3)):
        ps = paths(raw)
        if kind == "perturb":
            leaves = [(p, v) for p, v in ps if not isinstance(v, (dict, list))]
            path, old = draw(st.sampled_from(leaves))
            new = perturbed(draw, old)
            node_at(raw, path[:-1])[path[-1]] = new
            note(f"perturb {path}: {old!r} -> {new!r}")
        if kind == "delete" and ps:
            path, _ = draw(st.sampled_from(ps))
            del node_at(raw, path[:-1])[path[-1]]
            note(f"delete {path}")
        elif kind == "unknown":
            tables = [()] + [p for p, v in ps if isinstance(v, dict)]
            path = draw(st.sampled_from(tables))
            key = draw(KEYS)
            table = node_at(raw, path)
            if key not in table:
                table[key] = copy.deepcopy(draw(VALUES))
                added.append((path, key))
                note(f"add {path + (key,)} = {table[key]!r}")
        elif kind == "replace" and ps:
            path, old = draw(st.sampled_from(ps))
            new = copy.deepcopy(draw(VALUES))
            node_at(raw, path[:-1])[path[-1]] = new
            note(f"replace {path}: {old!r} -> {new!r}")
        elif kind == "swap":
            lists = [p for p, v in ps if isinstance(v, list) and len(v) >= 2]
            if lists:
                path = draw(st.sampled_from(lists))
                seq = node_at(raw, path)
                i = draw(st.integers(0, len(seq) - 1))
                j = draw(st.integers(0, len(seq) - 1))
                seq[i], seq[j] = seq[j], seq[i]
                note(f"swap {path}[{i}] <-> [{j}]")
    return name, raw, added


def expected_unknown(raw, added):
    """'key.path: unknown key' lines that validate(raw) must report."""
    out = []
    mat = raw.get("material")
    bad_preset = isinstance(mat, dict) and "preset" in mat and not (
        isinstance(mat["preset"], str) and mat["preset"] in casemod.material_presets())
    for path, key in added:
        try:
            table = node_at(raw, path)
        except (KeyError, IndexError, TypeError):
            continue
        if not isinstance(table, dict) or key not in table or model_at(path) is None:
            continue
        if path[:1] == ("material",) and (bad_preset or not isinstance(mat, dict)):
            continue
        if path[:1] == ("layers",) and len(path) >= 3 and path[2] == "material":
            try:
                lm = node_at(raw, path[:3])
            except (KeyError, IndexError, TypeError):
                continue
            if not isinstance(lm, dict) or ("preset" in lm and not (
                    isinstance(lm["preset"], str) and lm["preset"] in casemod.material_presets())):
                continue
        out.append(f"{casemod.key_path(path + (key,))}: unknown key")
    return out


# ----------------------------------------------------------------------------------------------
# 1. random bytes and text as a case file


@settings(FUZZ, max_examples=examples(60))
@given(st.binary(max_size=300))
@example(b"")
@example(b"\xff\xfe\x00abc")
@example(b"v = " + b"[" * 600 + b"]" * 600)
@example(b"\x00")
def test_random_bytes_as_case_file(capsys, data):
    with in_tmpdir() as d:
        (d / "case.toml").write_bytes(data)
        rc, out, err = msph(capsys, "check", "case.toml")
        assert rc == 2, (rc, out, err)
        assert_cli_outcome(rc, out, err, raw_of(data))
        assert sorted(os.listdir(d)) == ["case.toml"]


TOML_BITS = ["[geometry]", "[material]", "[material.virgin]", "[[material.reactions]]", "[time]",
             "[laser]", "[boundary.front]", "[probes]", "dim = 3", "dim = 1", "lengths = [0.01]",
             "counts = [4, 4, 4]", "spacing = 1e-3", "dt = 0.002", "end = 0.01", "density = 1000.0",
             "cp = [[300, 900], [200, 1000]]", "k = nan", "k = inf", "material = \"tacot\"",
             "initial_temperature = 300", "type = \"flux\"", "flux = -1e300", "x.y.z = 1",
             "a = [", "]", "=", '"', "'''", "{", "}", "a = {b = 1}", "\t", " ", "#", "\\u0000"]


@settings(FUZZ, max_examples=examples(80))
@given(st.one_of(st.text(max_size=200),
                 st.lists(st.one_of(st.sampled_from(TOML_BITS), st.text(max_size=5)),
                          max_size=25).map("\n".join)))
@example("")
@example('material = "tacot"\n[geometry]\ndim = 1')
@example("[time]\ndt = nan\nend = inf")
def test_random_text_as_case_file(capsys, text):
    with in_tmpdir() as d:
        (d / "case.toml").write_text(text, encoding="utf-8")
        rc, out, err = msph(capsys, "check", "case.toml")
        assert rc == 2, (rc, out, err)
        assert_cli_outcome(rc, out, err, raw_of(text.encode()))
        assert sorted(os.listdir(d)) == ["case.toml"]


# ----------------------------------------------------------------------------------------------
# 2. mutations of the built-in cases


@settings(FUZZ, max_examples=examples(250))
@given(mutants())
def test_mutated_case_validates_or_names_keys(mutant):
    _, raw, added = mutant
    outcome = validate_outcome(raw)
    if isinstance(outcome, casemod.CaseError):
        for line in expected_unknown(raw, added):
            assert any(p.startswith(line) for p in outcome.problems), (line, outcome.problems)
    else:
        assert not expected_unknown(raw, added)


@settings(FUZZ, max_examples=examples(60))
@given(mutants())
def test_mutated_case_check(capsys, mutant):
    _, raw, _ = mutant
    outcome = validate_outcome(raw)
    if isinstance(outcome, casemod.Case) and not cheap(outcome):
        event("valid, too big to check here")
        return
    with in_tmpdir() as d:
        (d / "case.toml").write_text(toml_dump(raw), encoding="utf-8")
        rc, out, err = msph(capsys, "check", "case.toml")
        assert_cli_outcome(rc, out, err, raw)
        if isinstance(outcome, casemod.CaseError):
            assert rc == 2
        if rc == 0:
            assert "valid" in out and "stable dt <=" in out
        assert sorted(os.listdir(d)) == ["case.toml"]  # check writes nothing


@settings(FUZZ, max_examples=examples(25))
@given(mutants())
def test_mutated_case_run(capsys, mutant):
    _, raw, _ = mutant
    outcome = validate_outcome(raw)
    if isinstance(outcome, casemod.Case) and not cheap(outcome, run=True):
        return
    with in_tmpdir() as d:
        (d / "case.toml").write_text(toml_dump(raw), encoding="utf-8")
        rc, out, err = msph(capsys, "run", "case.toml", "--out", "out", "--quiet")
        assert_cli_outcome(rc, out, err, raw)
        if rc == 2:
            assert sorted(os.listdir(d)) == ["case.toml"]  # nothing created
        elif rc == 0:
            assert {"run.json", "probes.csv", "history.csv"} <= set(os.listdir(d / "out"))
            assert json.loads((d / "out" / "run.json").read_text())["status"] == "completed"
        else:
            assert json.loads((d / "out" / "run.json").read_text())["status"].startswith("failed")


# ----------------------------------------------------------------------------------------------
# 3. --set overrides

SET_KEYS = st.one_of(
    st.sampled_from(sorted({".".join(map(str, p)) for base in BASES.values()
                            for p, _ in paths(base) if all(isinstance(x, str) for x in p)})),
    st.lists(st.from_regex(r"[a-z_]{1,8}", fullmatch=True), min_size=1, max_size=4).map(".".join),
    st.sampled_from(["", ".", "a..b", "time.", ".time", " time . dt ", "time.dt.x", "probes.a",
                     "material.virgin.cp", "material.virgin.density", "material.preset",
                     "geometry.counts", "geometry.spacing", "geometry.h_over_dx", "time.dt",
                     "time.end", "laser", "material", "boundary.front.type", "name"]),
    st.text(max_size=10),
)
SET_VALUES = st.one_of(
    st.sampled_from(["-1", "0", "nan", "inf", "-inf", "1e308", "1e-300", "[]", "{}", "[1,2",
                     "true", "'x'", '"x"', "", "[[1,2],[3,4]]", "[[2,1],[1,2]]", "[4,4,4]",
                     "[100000,100000,100000]", "[2,2,2]", "{preset = 'tacot'}", "'tacot'",
                     "1\nw = 2", "[" * 600 + "]" * 600, "0.002", "1e-9", "3.0", "3", "2"]),
    NUMBERS.map(toml_value),
    st.text(max_size=12),
)
def _leaves(name):
    raw = BASES["gfrp-preset" if name == "gfrp-laser-small" else "tacot-preset"]
    return [(".".join(p), v) for p, v in paths(raw)
            if all(isinstance(x, str) for x in p) and not isinstance(v, (dict, list))]


@st.composite
def plausible_set(draw, name):
    """--set KEY=VALUE of an existing key with a value near its own."""
    key, old = draw(st.sampled_from(_leaves(name)))
    return f"{key}={toml_value(perturbed(draw, old))}"


SET_ITEMS = st.one_of(
    st.tuples(SET_KEYS, SET_VALUES).map(lambda kv: f"{kv[0]}={kv[1]}"),
    st.text(max_size=10),  # mostly without '='
)


@settings(FUZZ, max_examples=examples(80))
@given(st.sampled_from(["gfrp-laser-small", "tacot-tc1"]).flatmap(lambda name: st.tuples(
    st.just(name), st.lists(st.one_of(SET_ITEMS, plausible_set(name)), min_size=1, max_size=3))))
@example(("gfrp-laser-small", ["time.dt=-1"]))
@example(("gfrp-laser-small", ["foo"]))
@example(("gfrp-laser-small", ["a.b=c"]))
@example(("gfrp-laser-small", ["material.virgin.density=2000"]))
@example(("gfrp-laser-small", ["time.end=1\nw = 2"]))
@example(("tacot-tc1", ["material=[1]"]))
@example(("tacot-tc1", ["geometry.dim=true"]))
def test_set_overrides(capsys, name_items):
    """Random --set items, and existing keys set near their values, on the tiny built-ins."""
    name, items = name_items
    tiny = TINY_GFRP if name == "gfrp-laser-small" else TINY_TACOT
    raw = None
    try:
        outcome = casemod.load(name, tiny + items)
    except casemod.CaseError as exc:
        note(f"problems: {exc.problems}")
        raw = {item.split("=", 1)[0].split(".", 1)[0].strip(): None for item in items}
        assert_case_error(exc, raw)
        outcome = exc
    if isinstance(outcome, casemod.Case) and not cheap(outcome):
        return
    argv = ["check", name] + [f"--set={s}" for s in tiny + items]
    with in_tmpdir() as d:
        rc, out, err = msph(capsys, *argv)
        assert_cli_outcome(rc, out, err, raw)
        if isinstance(outcome, casemod.CaseError):
            assert rc == 2
        assert os.listdir(d) == []


# ----------------------------------------------------------------------------------------------
# 4. regressions found by the tests above


def problems_of(name="gfrp-laser-small", *items):
    tiny = TINY_GFRP if name == "gfrp-laser-small" else TINY_TACOT
    with pytest.raises(casemod.CaseError) as exc:
        casemod.load(name, tiny + list(items))
    assert_case_error(exc.value)
    return exc.value.problems


def test_not_utf8_is_malformed_toml(tmp_path):
    f = tmp_path / "case.toml"
    f.write_bytes(b'name = "\xff"\n')
    with pytest.raises(casemod.CaseError, match="malformed TOML: not UTF-8"):
        casemod.load(f)


def test_nested_too_deeply_is_malformed_toml(tmp_path):
    f = tmp_path / "case.toml"
    f.write_text("v = " + "[" * 2000 + "]" * 2000)
    with pytest.raises(casemod.CaseError, match="nested too deeply"):
        casemod.load(f)


@pytest.mark.parametrize("key, value", [("time.end", "inf"), ("time.dt", "nan"),
                                        ("initial_temperature", "inf"),
                                        ("material.virgin.cp", "[[298.0, nan], [600.0, 1.0]]"),
                                        ("boundary.front.flux", "-inf")])
def test_nan_and_inf_are_refused(key, value):
    p = problems_of("gfrp-laser-small", f"{key}={value}")
    assert any(line.startswith(key) and "finite" in line for line in p), p


def test_time_step_count_is_bounded():
    # end/dt overflowed to inf (OverflowError in the step count), or a run that never ends
    for items in (["time.dt=1e-300", "time.end=1e300"], ["time.dt=1e-12"]):
        p = problems_of("gfrp-laser-small", *items)
        assert any(line.startswith("time.dt: time.end / time.dt") for line in p), p


def test_giant_particle_counts_are_refused_before_allocating():
    t0 = time.perf_counter()
    for geometry, key in (({"counts": [100000, 100000, 100000]}, "geometry.counts"),
                          ({"counts": [1000, 1000, 1000]}, "geometry.counts"),
                          ({"spacing": 1e-300}, "geometry.spacing"),
                          ({"spacing": 1e-9}, "geometry.spacing"),
                          ({"spacing": [1e-3, 1e-3, 1e-12]}, "geometry.spacing"),
                          ({"spacing": 1e-300, "lengths": [1e300] * 3}, "geometry.spacing")):
        raw = copy.deepcopy(BASES["gfrp-preset"])
        del raw["geometry"]["counts"]
        raw["geometry"].update(geometry)
        with pytest.raises(casemod.CaseError) as exc:
            casemod.validate(raw)
        p = exc.value.problems
        assert any(line.startswith(key) and "limit" in line for line in p), p
    assert time.perf_counter() - t0 < 5


def test_memory_is_checked_when_run_not_when_validated(monkeypatch, tmp_path, capsys):
    """A case is valid whatever machine validates it; a serial run (and msph check) on a
    machine with too little memory refuses it before building anything, with the estimate
    (1500 B per particle + 150 MB: 1.65 GB for 10^6 particles), and --force runs anyway."""
    from msph.app import driver

    monkeypatch.setattr(casemod.checks, "physical_memory", lambda: 1_000_000_000)
    c = casemod.load("gfrp-laser-small", ["geometry.counts=[100,100,100]", "laser.radius=2e-3"])
    assert casemod.memory_problem(c).startswith("geometry: 1000000 particles need about 1.65 GB")
    built = []
    monkeypatch.setattr(driver, "Simulation", lambda *a, **k: built.append(1))
    with pytest.raises(casemod.CaseError) as exc:
        driver.run(c, out=tmp_path / "run", progress="off")
    (line,) = exc.value.problems
    assert "1.65 GB" in line and "this machine's 1 GB" in line and "geometry.counts" in line
    assert not built and not (tmp_path / "run").exists()
    with pytest.raises(Exception):  # --force: built (the stand-in Simulation then fails)
        driver.run(c, out=tmp_path / "forced", progress="off", force=True)
    assert built
    from msph.app.cli import main

    big = ["--set", "geometry.counts=[100,100,100]", "--set", "laser.radius=2e-3"]
    assert main(["check", "gfrp-laser-small", *big]) == 2
    assert "1.65 GB of memory" in capsys.readouterr().err
    monkeypatch.setattr(casemod.checks, "physical_memory", lambda: None)  # unknown: no refusal
    assert casemod.memory_problem(c) is None


def test_too_few_particles_for_the_taylor_system():
    p = problems_of("gfrp-laser-small", "geometry.counts=[2,2,2]", "laser.radius=1e-2")
    assert p == ["geometry.counts: 2 x 2 x 2 = 8 particles are too few for a 3-D MSPH system "
                 "(10 unknowns)"]


def test_tiny_smoothing_length_is_refused():
    # the core's cell grid tried to allocate (L/h)^3 cells: ValueError from C++
    p = problems_of("gfrp-laser-small", "geometry.h_over_dx=1e-9")
    assert p[0].startswith("geometry.h_over_dx: Input should be greater than or equal to 0.5")


def test_types_are_not_coerced():
    assert problems_of("gfrp-laser-small", "geometry.dim=true") == [
        "geometry.dim: must be an integer, not a boolean (got true)"]
    p = problems_of("gfrp-laser-small", "material.virgin.cp=true")
    assert p == ["material.virgin.cp: must be a number or a table of [x, value] rows (got true)"]
    p = problems_of("gfrp-laser-small", "material.virgin.cp=[[298, true], [600, 1.0]]")
    assert p == ["material.virgin.cp.0.1: Input should be a valid number (got true)"]
    p = problems_of("gfrp-laser-small", "time.end='5'")
    assert p == ['time.end: Input should be a valid number (got "5")']
    p = problems_of("gfrp-laser-small", "geometry.counts=[4.0, 4, 4]")
    assert p[0].startswith("geometry.counts.0: Input should be a valid integer")
    p = problems_of("gfrp-laser-small", "boundary.front.radiation=1")
    assert p[0].startswith("boundary.front.radiation: Input should be a valid boolean")


def test_key_named_like_a_type_keeps_its_name():
    # pydantic's union labels ('float', 'int', ...) were filtered out of the key path
    assert problems_of("gfrp-laser-small", "geometry.int=1") == ["geometry.int: unknown key (got 1)"]
    p = problems_of("gfrp-laser-small", "probes.float='x'")
    assert p == ['probes.float: Input should be a valid list (got "x")']
    raw = copy.deepcopy(BASES["gfrp-inline"])
    raw["material"]["virgin"]["cp"] = {"float": 1.0}
    with pytest.raises(casemod.CaseError) as exc:
        casemod.validate(raw)
    assert exc.value.problems == ["material.virgin.cp: must be a number or a table of [x, value] "
                                  "rows"]
    raw = copy.deepcopy(BASES["gfrp-inline"])
    raw["geometry"]["a b"] = 1
    with pytest.raises(casemod.CaseError) as exc:
        casemod.validate(raw)
    assert exc.value.problems == ['geometry."a b": unknown key (got 1)']


def test_material_preset_that_is_not_a_name():
    p = problems_of("gfrp-laser-small", "material={preset=[1]}")  # TypeError: unhashable
    assert p[0].startswith("material.preset: unknown material [1]")


def test_set_overrides_a_preset_material():
    c = casemod.load("gfrp-laser-small", TINY_GFRP + ["material.virgin.emissivity=0.5"])
    assert c.material.virgin.emissivity == 0.5 and c.material.name == "gfrp_epoxy"
    p = problems_of("gfrp-laser-small", "material.virgin.density=2000")
    assert p[0].startswith("material.reactions: drho adds up to 459")


def test_set_value_is_one_toml_value():
    # 'v = 1\nw = 2' parsed as TOML gave 1, silently dropping the rest
    p = problems_of("gfrp-laser-small", "time.end=1\nw = 2")
    assert p[0].startswith("time.end: Input should be a valid number")
    p = problems_of("gfrp-laser-small", "time.end=" + "[" * 2000 + "]" * 2000)  # RecursionError
    assert p[0].startswith("time.end: Input should be a valid number")


def test_ragged_rotation_matrix():
    p = problems_of("gfrp-laser-small", "material.rotation=[[1,0],[0,1,0],[0,0,1]]")
    assert p == ["material.rotation: must be a 3x3 matrix (3 rows of 3), got "
                 "[[1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]"]


def test_names_with_control_characters():
    p = problems_of("gfrp-laser-small", 'name="a\\u0000b"')
    assert p[0].startswith("name: must not contain control characters")
    p = problems_of("gfrp-laser-small", 'output.directory=""')
    assert p[0].startswith("output.directory: must not be empty")


def test_whole_body_ablated_is_a_blow_up_not_a_traceback(capsys, tmp_path):
    # every particle ablated in one step: IndexError in the columns, then in the history
    argv = [f"--set={s}" for s in TINY_GFRP + ["boundary.front.flux=1e300"]]
    # (1e300 W/m^2 first drives T out of the physical range: that blow-up is reported first)
    said = ("every particle has ablated", "numerical blow-up")
    rc, _, err = msph(capsys, "check", "gfrp-laser-small", *argv)
    assert rc == 3 and any(s in err for s in said) and "Traceback" not in err
    rc, _, err = msph(capsys, "run", "gfrp-laser-small", "--out", str(tmp_path / "o"), *argv)
    assert rc == 3 and any(s in err for s in said) and "Traceback" not in err
    assert json.loads((tmp_path / "o" / "run.json").read_text())["status"].startswith("failed")


def test_run_directory_that_cannot_be_made(capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    argv = [f"--set={s}" for s in TINY_GFRP]
    for out, why in ((tmp_path / "file", "is not a directory"),
                     (tmp_path / "file" / "sub", "cannot create")):
        rc, _, err = msph(capsys, "run", "gfrp-laser-small", "--out", str(out), *argv)
        assert rc == 2 and "output.directory:" in err and why in err, err
    assert os.listdir(tmp_path) == ["file"]


def test_operator_error_names_the_geometry_keys(capsys, tmp_path):
    argv = [f"--set={s}" for s in TINY_GFRP + ["geometry.h_over_dx=0.6"]]
    rc, _, err = msph(capsys, "run", "gfrp-laser-small", "--out", str(tmp_path / "o"), *argv)
    assert rc == 2 and "geometry.h_over_dx" in err and "too few neighbours" in err
    assert not (tmp_path / "o").exists()


def test_key_path_quotes_keys_as_toml_does():
    assert casemod.key_path(["probes", "a b", 0]) == 'probes."a b".0'
    assert casemod.key_path(["material", "virgin", "cp", 1, 0]) == "material.virgin.cp.1.0"
    for parts in (["x", "a.b"], ["x", ""], ["x", 'q"uote'], ["x", "new\nline"]):
        assert tomllib.loads(f"{casemod.key_path(parts)} = 1") == {parts[0]: {parts[1]: 1}}


def test_spacing_out_of_range():
    # a subnormal length gave a zero spacing: ZeroDivisionError in the memory estimate
    for lengths in ([5e-324, 0.01, 0.01], [1e-12, 0.01, 0.01]):
        raw = copy.deepcopy(BASES["gfrp-preset"])
        raw["geometry"]["lengths"] = lengths
        with pytest.raises(casemod.CaseError) as exc:
            casemod.validate(raw)
        assert exc.value.problems[0].startswith("geometry.counts: a particle spacing of "), exc.value.problems
        assert "spacings must lie between 1e-09 and 1000 m" in exc.value.problems[0]


def test_temperatures_beyond_the_range_are_refused():
    # a table temperature of 1e300 K: OverflowError in the radiation linearisation (T^3)
    p = problems_of("gfrp-laser-small", "material.virgin.cp=[[298.0, 950.0], [1e300, 1400.0]]")
    assert p == ["material.virgin.cp: table temperatures (first column) must not exceed 100000 K, "
                 "got 1e+300"]
    for key in ("initial_temperature", "ablation.temperature", "time.stability_T_max",
                "boundary.front.T_inf"):
        p = problems_of("gfrp-laser-small", f"{key}=1e6")
        assert p[0].startswith(f"{key}: Input should be less than or equal to 100000"), p


def test_huge_conductivity_is_an_unstable_time_step(capsys, tmp_path):
    # |lambda|^2 overflowed in the stable-step formula: OverflowError
    raw = copy.deepcopy(BASES["gfrp-inline"])
    raw["material"]["virgin"]["k_principal"][0] = 1e300
    (tmp_path / "case.toml").write_text(toml_dump(raw))
    rc, _, err = msph(capsys, "run", str(tmp_path / "case.toml"), "--out", str(tmp_path / "o"))
    assert rc == 2 and "time.dt: 0.005 s is unstable" in err, err  # the case's dt
    assert not (tmp_path / "o").exists()
