"""docs/tutorial.md, followed as a new user would: its commands run in order in a scratch
directory (the runs shortened with --set time.end), and what they print or write checked
against what the text shows, so the tutorial cannot go stale unnoticed."""

import re
from pathlib import Path

import pytest
from run_cases import cli

import msph

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"
TEXT = TUTORIAL.read_text(encoding="utf-8")


def fenced(lang: str) -> list[str]:
    return [b.split("```", 1)[0] for b in TEXT.split(f"```{lang}\n")[1:]]


def mask(text: str) -> str:
    """Timings vary by machine: mask the numbers of the estimate line and run times."""
    text = re.sub(r"(estimate\s+).*", r"\1<timing>", text)
    text = re.sub(r"steps in [0-9.]+ s", "steps in <t> s", text)
    return text


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("tutorial")
    # the tutorial's my.toml (section 3) as the whole file it shows
    whole = [b for b in fenced("toml") if b.startswith("# A quick look at gfrp-laser")]
    (d / "my.toml").write_text(whole[0])
    return d


def test_cases_and_show_case(work):
    assert "msph cases" in "".join(fenced("bash"))
    r = cli("cases", cwd=work)
    assert r.returncode == 0
    block = TEXT.split("msph cases\n```\n", 1)[1].split("```\n", 1)[1].split("```", 1)[0]
    for line in block.splitlines():
        if line.strip():
            assert line.split()[0] in r.stdout, line
    # and the other way: every case the command lists is in the tutorial's copy of its output
    listed = {ln.split()[0] for ln in block.splitlines() if ln.strip()}
    for line in r.stdout.splitlines():
        if line.strip() and not line.endswith(":"):
            assert line.split()[0] in listed, f"msph cases lists {line.split()[0]!r}, the tutorial does not"
    r = cli("show-case", "gfrp-laser-small", cwd=work)
    assert r.returncode == 0 and msph.load_case("gfrp-laser-small").name in r.stdout


def test_check_prints_what_the_tutorial_shows(work):
    r = cli("check", "my.toml", "--threads", "1", cwd=work)
    assert r.returncode == 0, r.stderr
    block = TEXT.split("```bash\nmsph check my.toml\n```\n", 1)[1].split("```\n", 1)[1].split("```", 1)[0]
    assert mask(block).strip() == mask(r.stdout).strip()


def test_check_errors_are_the_ones_shown(work):
    r = cli("check", "my.toml", "--set", "laser.powr=5", cwd=work)
    assert r.returncode == 2 and "laser.powr: unknown key (got 5)" in r.stderr
    r = cli("check", "gfrp-laser-small", "--set", "time.dt=0.8", cwd=work)
    shown = re.search(r"time\.dt: 0\.8 s is unstable: stable dt <= ([0-9.]+) s", TEXT)
    assert r.returncode == 2 and shown is not None
    assert f"stable dt <= {shown.group(1)} s" in r.stderr and f"use time.dt <= {shown.group(1)}" in r.stderr


def test_run_restart_plot(work):
    """msph run (shortened), the summary line as shown, --restart on to a later end, msph plot
    with the files the tutorial lists."""
    r = cli("run", "my.toml", "--out", "runs/my", "--set", "time.end=0.1", "--no-progress", cwd=work)
    assert r.returncode == 0, r.stderr
    shown = re.search(r"gfrp-laser-small: 200 steps in [0-9.]+ s, worst energy error [+-][0-9.e+-]+ "
                      r"\(t = [0-9.]+ s\) -> runs/my", TEXT)
    assert shown is not None, "the tutorial shows the summary line of msph run"
    assert re.fullmatch(r"gfrp-laser-small: 20 steps in [0-9.]+ s, worst energy error [+-][0-9.]+e[+-][0-9]+ "
                        r"\(t = [0-9.]+ s\) -> runs/my\n", r.stdout), r.stdout
    r = cli("run", "--restart", "runs/my", "--set", "time.end=0.2", "--no-progress", cwd=work)
    assert r.returncode == 0, r.stderr
    assert "20 steps (from step 20 to 40)" in r.stdout
    r = cli("plot", "runs/my", cwd=work)
    assert r.returncode == 0, r.stderr
    listed = re.findall(r"^\| `([a-z_]+\.png)` \|", TEXT, flags=re.M)
    assert len(listed) >= 5
    for name in listed:
        assert (work / "runs" / "my" / "plots" / name).exists(), name


def test_the_sweep_runs_and_prints_a_trend(work, monkeypatch, capsys):
    """Section 10's sweep as printed in the tutorial (shortened to 0.5 s): its three lines, the
    crater growing with the power."""
    code = [b for b in fenced("python") if "for P in [5.0, 10.0, 20.0]" in b][0]
    code = code.replace('"time.end=1.0"', '"time.end=0.5"').replace("overwrite=True", 'overwrite=True, progress="off"')
    monkeypatch.chdir(work)
    exec(compile(code, "tutorial-sweep", "exec"), {})
    lines = [ln for ln in capsys.readouterr().out.splitlines() if " W  T_max" in ln]
    assert len(lines) == 3
    T = [float(re.search(r"T_max\s+([0-9.]+)", ln).group(1)) for ln in lines]
    assert T[0] < T[1] <= T[2]
