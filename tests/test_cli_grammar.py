"""One grammar for the CLI (issue 24 item 3): walks every command's --help (the `records`
sub-commands and the top level included) and checks the rules of rkbcal/cli/grammar.py.

No simulation: the deprecated aliases are tried with bad values (exit code 2 before any run) or on
`ccd --results`, which analyses a table."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from rkbcal.cli import main
from rkbcal.cli.grammar import fraction_to_percent, percent_to_fraction
from rkbcal.testing import SyntheticBackend

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
TABLE6 = ROOT / "tests" / "data" / "paper" / "table6.csv"
LAB = ROOT / "cases" / "lab-example"


def invoke(*args, **kw):
    return CliRunner().invoke(main, [str(a) for a in args], prog_name="rkbcal", **kw)


def _commands() -> list[tuple[tuple[str, ...], click.Command]]:
    ctx = click.Context(main, info_name="rkbcal")
    found: list[tuple[tuple[str, ...], click.Command]] = [((), main)]

    def walk(group: click.Group, path: tuple[str, ...]) -> None:
        for name in group.list_commands(ctx):
            cmd = group.get_command(ctx, name)
            assert cmd is not None, name
            found.append(((*path, name), cmd))
            if isinstance(cmd, click.Group):
                walk(cmd, (*path, name))

    walk(main, ())
    return found


COMMANDS = _commands()
IDS = [" ".join(path) or "rkbcal" for path, _ in COMMANDS]
LEAVES = [(path, cmd) for path, cmd in COMMANDS if not isinstance(cmd, click.Group)]
LEAF_IDS = [" ".join(path) for path, _ in LEAVES]


def visible_options(cmd: click.Command) -> list[click.Option]:
    return [p for p in cmd.params if isinstance(p, click.Option) and not p.hidden]


def help_of(path) -> str:
    res = invoke(*path, "--help", terminal_width=200)
    assert res.exit_code == 0, res.output
    return res.output


def test_every_command_is_walked():
    names = set(IDS)
    assert {"rkbcal", "records", "records save", "records restore", "completion"} <= names
    assert {"check", "run", "angle", "screen", "ascent", "ccd", "optimize", "validate", "lab", "study"} <= names
    assert {"report", "full-run", "calibrate", "noise"} <= names


@pytest.mark.parametrize("path", [p for p, _ in COMMANDS], ids=IDS)
def test_h_is_help(path):
    short, long = invoke(*path, "-h"), invoke(*path, "--help")
    assert short.exit_code == 0 and long.exit_code == 0, (short.output, long.output)
    assert short.output == long.output and "Usage: rkbcal" in short.output
    assert "-h, --help" in short.output


@pytest.mark.parametrize("path,cmd", COMMANDS, ids=IDS)
def test_every_option_has_help_text(path, cmd):
    for p in visible_options(cmd):
        assert p.help and p.help.strip(), f"{' '.join(path)} {p.opts[0]} has no help text"


def _examples(path) -> list[str]:
    text = help_of(path)
    paragraphs = [p for p in re.split(r"\n\s*\n", text.strip()) if p.strip()]
    last = paragraphs[-1].strip().splitlines()
    assert last[0].strip() == "Examples:", f"the help of {' '.join(path) or 'rkbcal'} does not end with Examples:"
    return [line.strip() for line in last[1:] if line.strip()]


@pytest.mark.parametrize("path", [p for p, _ in COMMANDS], ids=IDS)
def test_help_ends_with_one_or_two_examples_that_parse(path):
    lines = _examples(path)
    assert 1 <= len(lines) <= 2, lines
    for line in lines:
        assert "rkbcal" in line, line
        # each `rkbcal ...` of the line is a command line this CLI parses, in the current spelling
        for part in re.split(r"&&|\$\(|\)|>|\|", line.split("#")[0]):
            words = shlex.split(part.replace('"', " "))
            if not words or words[0] != "rkbcal":
                continue
            _parses(words[1:], line)


def _parses(words: list[str], line: str) -> None:
    ctx = click.Context(main, info_name="rkbcal", resilient_parsing=True)
    cmd: click.Command = main
    while isinstance(cmd, click.Group):
        name = words.pop(0)
        sub = cmd.get_command(ctx, name)
        assert sub is not None, (name, line)
        cmd = sub
        ctx = click.Context(cmd, info_name=name, parent=ctx, resilient_parsing=True)
    names = {o for p in cmd.params if isinstance(p, click.Option) for o in p.opts + p.secondary_opts}
    for w in words:
        if w.startswith("--"):
            assert w.split("=")[0] in names, f"{w} in the example {line!r} is not an option of {cmd.name}"
    cmd.parse_args(ctx, list(words))  # unknown options or extra arguments raise


# Every option name and what it means, with a pattern its help must match on every command that has
# it: one name, one meaning (and unit). A new option needs a row here.
MEANINGS: dict[str, tuple[str, str]] = {
    "--workdir": ("the work directory W", r"[Ww]ork directory"),
    "--set": ("NAME=VALUE: a factor (or a case field) of the point simulated", r"factor"),
    "--seed": ("the seed of one simulation", r"[Ss]eed of the simulation"),
    "--first-seed": ("the first simulation seed of a point", r"first seed"),
    "--design-seed": ("seed of calibrate's design and GP (no simulation)", r"first design"),
    "--optimizer-seeds": ("runs of each optimiser, optimiser seeds 0..N-1", r"optimiser"),
    "--repeats": ("simulations per point, each with its own seed", r"Simulations (per|at)"),
    "--validate-repeats": ("simulations at full-run's recommended point", r"Simulations at"),
    "--target-se": ("standard error of a point's mean, deg", r"standard error.*DEG"),
    "--target": ("the target repose angle, deg", r"\bdeg\b"),
    "--tolerance-deg": ("an angle tolerance, deg", r"\bdeg\b"),
    "--tolerance-percent": ("relative error to reach, percent of the target", r"percent"),
    "--margin": ("equivalence margin, percent of the target", r"percent"),
    "--noise-sd": ("per-run sd of the angle, deg", r"sd of the angle, deg"),
    "--alpha": ("a significance level", r"[Ss]ignificance level"),
    "--response": ("a response of the case's experiment, by name", r"response to analyse, by name"),
    "--center-points": ("centre points of the stage's design", r"Centre (points|runs)"),
    "--factors": ("factors (symbols or names) the stage works on", r"[Ff]actors"),
    "--results": ("a results CSV analysed instead of simulating", r"instead of simulating"),
    "--extra-results": ("a results CSV used in addition to the stage's runs", r"in addition to"),
    "--results-convention": ("what D and G of a results CSV mean", r"rolling-friction"),
    "--step": ("coded move of the ascent's base factor per step", r"Coded move"),
    "--steps": ("points on the ascent path", r"Points on the (ascent )?path"),
    "--direction": ("ascent or descent", r"toward"),
    "--jobs": ("simulations run concurrently", r"concurrently"),
    "--mpi": ("MPI ranks per simulation", r"MPI ranks"),
    "--timeout": ("wall-clock limit per run, s", r"per run, s"),
    "--quiet": ("no progress on stderr", r"No progress"),
    "--retries": ("retries of a failed run", r"Retries of a failed run"),
    "--retry-failed": ("rerun a failed cached job", r"Rerun a job"),
    "--backend": ("where runs execute", r"Where runs execute"),
    "--partition": ("SLURM partition", r"SLURM"),
    "--time-limit": ("SLURM time limit", r"SLURM"),
    "--mem": ("SLURM memory", r"SLURM"),
    "--sbatch-args": ("more sbatch options", r"sbatch"),
    "--json": ("the result as JSON on stdout", r"JSON"),
    "--out": ("where the output goes", r"Output"),
    "--boundary": ("a traced boundary CSV", r"boundary"),
    "--floor": ("floor height, m", r", m\b"),
    "--views": ("side views over 180 deg", r"views"),
    "--section": ("section views through the apex", r"[Ss]ection"),
    "--spread": ("suggested levels: mean -/+ SPREAD sd", r"SPREAD sd"),
    "--measurand": ("which fit of a flank is the reading", r"fit"),
    "--point": ("which optimum validate simulates", r"row of optimize/summary.csv"),
    "--no-render": ("do not draw the pile", r"Do not draw"),
    "--no-plot": ("do not draw the noise figure", r"Do not draw"),
    "--iterations": ("iterations of an optimiser run", r"Iterations"),
    "--population": ("population of an optimiser run", r"per optimiser run"),
    "--region": ("where the optimisers search", r"factorial"),
    "--space": ("coordinates of the swarms", r"Coordinates"),
    "--speeds": ("lift speeds, m/s", r"m/s"),
    "--moment-dump-interval": ("seconds between dumps", r"Seconds"),
    "--fixed-moment": ("end of the moment run, s", r", s\b"),
    "--speed-rule": ("how the lift speed is chosen", r"fastest speed"),
    "--budget": ("most DEM runs of calibrate", r"DEM runs"),
    "--batch": ("runs chosen per round", r"per round"),
    "--initial": ("size of the first design", r"first space-filling design"),
    "--scale": ("log or linear search scale", r"log scale"),
    "--lab": ("lab readings to analyse first", r"lab readings"),
    "--preset": ("full-run's sizes", r"paper"),
    "--version": ("the version", r"version"),
    "--help": ("this help", r"Show this message"),
}

# the spellings that had two meanings: gone from every --help (kept only as hidden aliases)
RETIRED = ("--case", "--seeds", "--tolerance")


@pytest.mark.parametrize("path,cmd", COMMANDS, ids=IDS)
def test_no_option_name_has_two_meanings(path, cmd):
    for p in visible_options(cmd):
        for name in p.opts + p.secondary_opts:
            if not name.startswith("--"):
                assert name == "-h", name  # the only short option
                continue
            assert name not in RETIRED, f"{' '.join(path)} {name}"
            assert name in MEANINGS, f"{' '.join(path)} {name}: add it to MEANINGS (one name, one meaning)"
            assert re.search(MEANINGS[name][1], p.help or ""), (
                f"{' '.join(path)} {name}: its help {p.help!r} does not say {MEANINGS[name][0]!r}"
            )


def test_the_seed_is_the_simulations_only_on_run():
    having = {" ".join(path) for path, cmd in LEAVES if any("--seed" in p.opts for p in visible_options(cmd))}
    assert having == {"run"}


# commands that find the case in the work directory (W/case.toml) take it optionally
CASE_OPTIONAL = {"screen", "ascent", "ccd", "optimize", "validate", "calibrate", "noise", "measure"}
CASE_REQUIRED = {"check", "run", "study", "full-run"}


@pytest.mark.parametrize("path,cmd", LEAVES, ids=LEAF_IDS)
def test_the_case_is_the_argument_CASE(path, cmd):
    name = " ".join(path)
    cases = [p for p in cmd.params if p.name == "case_path"]
    if name not in CASE_OPTIONAL | CASE_REQUIRED:
        assert not cases, name
        return
    assert len(cases) == 1 and isinstance(cases[0], click.Argument), name
    assert cases[0].required == (name in CASE_REQUIRED)
    usage = help_of(path).splitlines()[0]
    assert usage.endswith("[CASE]" if name in CASE_OPTIONAL else "CASE"), usage


@pytest.mark.parametrize("path,cmd", LEAVES, ids=LEAF_IDS)
def test_json_on_every_command_that_prints_a_result(path, cmd):
    if path == ("completion",):  # prints a script, not a result
        return
    assert any(p.name == "as_json" and "--json" in p.opts for p in cmd.params), " ".join(path)


# --------------------------------------------------------------------------- deprecated aliases


def _one_note_one_error(res, old, new, *words):
    assert res.exit_code == 2, (res.exit_code, res.output, res.stderr)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 2, lines
    note, error = lines
    assert note.startswith("rkbcal: warning: ") and f" {old} is deprecated" in note and note.endswith(new), note
    assert error.startswith("rkbcal: error: ") and "Traceback" not in res.output
    for w in words:
        assert w in error, (w, error)


@pytest.mark.parametrize(
    "args,old,new,words",
    [
        (["calibrate", SMOKE, "--seed", "200000"], "--seed", "--design-seed", ("'--design-seed'", "100000")),
        (["calibrate", SMOKE, "--tolerance", "1.5"], "--tolerance", "--tolerance-percent", ("'--tolerance-percent'",)),
        (["calibrate", SMOKE, "--results", "{tmp}"], "--results", "--extra-results", ("'--extra-results'",)),
        (["noise", SMOKE, "--seeds", "1"], "--seeds", "--repeats", ("'--repeats'", "2<=x")),
        (["optimize", "--seeds", "0"], "--seeds", "--optimizer-seeds", ("'--optimizer-seeds'", "1<=x")),
        (["study", SMOKE, "--tolerance=91"], "--tolerance", "--tolerance-deg", ("'--tolerance-deg'", "90")),
        (["ascent", "--case", "{tmp}"], "--case", "the argument CASE", ("CASE", "is a directory")),
        (["ccd", "--case", "{tmp}"], "--case", "the argument CASE", ("CASE", "is a directory")),
        (["optimize", "--case", "{tmp}"], "--case", "the argument CASE", ("CASE", "is a directory")),
        (["validate", "--case", "{tmp}"], "--case", "the argument CASE", ("CASE", "is a directory")),
        (["calibrate", "--case", "{tmp}"], "--case", "the argument CASE", ("CASE", "is a directory")),
        (["calibrate", SMOKE, "--case", RKB], "--case", "the argument CASE", ("differ", "as CASE")),
    ],
)
def test_a_deprecated_alias_still_works_and_says_so(tmp_path, args, old, new, words):
    w = tmp_path / "w"
    argv = [str(a).replace("{tmp}", str(tmp_path)) for a in args] + ["--workdir", w]
    _one_note_one_error(invoke(*argv), old, new, *words)
    assert not w.exists()  # stopped before anything was made
    command = args[0]
    shown = help_of((command,))
    assert not re.search(rf"^\s+{re.escape(old)}\b(?!-)", shown, re.M), f"{old} shows in `{command} --help`"


def test_the_case_alias_gives_what_the_argument_gives(tmp_path):
    new = invoke("ccd", RKB, "--workdir", tmp_path / "a", "--results", TABLE6, "--quiet")
    old = invoke("ccd", "--case", RKB, "--workdir", tmp_path / "b", "--results", TABLE6, "--quiet")
    assert new.exit_code == 0 and old.exit_code == 0, (new.stderr, old.stderr)
    assert old.stdout.replace(str(tmp_path / "b"), "W") == new.stdout.replace(str(tmp_path / "a"), "W")
    assert new.stderr == "" and old.stderr.count("\n") == 1 and "--case is deprecated" in old.stderr


def test_the_old_fraction_tolerance_is_the_same_number():
    for fraction in ("0.01", "0.02", "0.007", "0.05", "1e-3"):
        percent = float(fraction_to_percent(fraction))
        assert percent_to_fraction(percent) == float(fraction)
    cmd = main.get_command(click.Context(main), "calibrate")
    assert cmd is not None
    ctx = cmd.make_context("calibrate", ["--tolerance", "0.02"], resilient_parsing=True)
    assert ctx.params["tolerance"] == 2.0 and percent_to_fraction(ctx.params["tolerance"]) == 0.02


def test_a_value_that_looks_like_an_old_name_is_left_alone(tmp_path):
    cmd = main.get_command(click.Context(main), "calibrate")
    assert cmd is not None
    ctx = cmd.make_context("calibrate", ["--factors", "--seed", "--design-seed", "3"], resilient_parsing=True)
    assert ctx.params["factors"] == "--seed" and ctx.params["seed"] == 3


# --------------------------------------------------------------------------- --json


def test_json_prints_the_result_alone_on_stdout(tmp_path):
    res = invoke("check", SMOKE, "--json")
    assert res.exit_code == 0
    data = json.loads(res.stdout)
    assert data["name"] == "smoke" and data["valid"] is True and data["bean_count"] == 100

    w = tmp_path / "W"
    res = invoke("ccd", RKB, "--workdir", w, "--results", TABLE6, "--quiet", "--json")
    assert res.exit_code == 0, res.stderr
    data = json.loads(res.stdout)
    written = json.loads((w / "ccd" / "model.json").read_text())
    assert {k: v for k, v in data.items() if k not in ("notes", "files")} == written
    assert data["files"]["model"] == str(w / "ccd" / "model.json") and isinstance(data["notes"], list)

    res = invoke("optimize", "--workdir", w, "--optimizer-seeds", 1, "--iterations", 50, "--json")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["stage"] == "optimize"

    fake = SyntheticBackend(lambda point, seed: 23.0 + 0.2 * seed)
    res = invoke("validate", "--workdir", w, "--repeats", 2, "--no-render", "--quiet", "--json", obj={"backend": fake})
    assert res.exit_code == 0, res.stderr
    data = json.loads(res.stdout)
    assert data["files"]["report"] == str(w / "validate" / "validate.json") and fake.started == 2

    res = invoke("report", "--workdir", w, "--json")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["sections"]["ccd"] == "done"

    res = invoke("lab", LAB, "--out", tmp_path / "lab", "--json")
    assert res.exit_code == 0, res.stderr
    data = json.loads(res.stdout)
    assert data["n_readings"] > 0 and data["summary"] and "[lab]" in data["fragment"]

    res = invoke("records", "save", w, tmp_path / "saved", "--json")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["stage_files"] > 0


def test_json_of_the_simulating_stages(tmp_path):
    fake = SyntheticBackend(lambda point, seed: 25.0 + 0.3 * seed)
    w = tmp_path / "W"
    args = ("--workdir", w, "--jobs", 1, "--quiet", "--json")
    res = invoke("noise", SMOKE, "--repeats", 2, "--no-plot", *args, obj={"backend": fake})
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["n"] == 2
    res = invoke("calibrate", SMOKE, "--budget", 3, *args, obj={"backend": fake})
    assert res.exit_code == 0, res.stderr
    data = json.loads(res.stdout)  # the iteration lines went to stderr
    assert data == {**json.loads((w / "calibrate" / "calibrate.json").read_text()), "files": data["files"]}
    assert "iter" in res.stderr


# --------------------------------------------------------------------------- shell completion


def test_completion_script_and_completions():
    res = invoke("completion", "bash")
    assert res.exit_code == 0 and "_RKBCAL_COMPLETE" in res.stdout and "complete " in res.stdout

    def complete(words: str) -> list[str]:
        env = {"_RKBCAL_COMPLETE": "bash_complete", "COMP_WORDS": words, "COMP_CWORD": str(len(words.split()) - 1)}
        out = invoke(env=env)
        return [line.split(",", 1)[1] for line in out.stdout.splitlines()]

    assert "calibrate" in complete("rkbcal cal")
    assert complete("rkbcal calibrate --design") == ["--design-seed"]
    assert complete("rkbcal noise --se") == ["--set"]  # not the deprecated --seeds
    assert "save" in complete("rkbcal records s")
