"""The one grammar of rkbcal's commands (checked by tests/test_cli_grammar.py).

* The case is the argument ``CASE`` wherever a command takes one (the stages that read W/case.toml
  take it as an optional argument).
* An option name has one meaning everywhere; an old spelling renamed for that is a *deprecated
  alias*: it still works for one release, says so in one line on stderr, and is not in --help.
* ``-h`` is ``--help``; every option has help text; every help ends with an ``Examples:`` paragraph.
* ``--json``: the command's result as one JSON object on stdout instead of the text (progress,
  warnings and errors stay on stderr).

:class:`Command` is the click command class of every rkbcal command: it translates the deprecated
spellings before click parses the arguments, and shows the docstring's ``Examples:`` paragraph at the
end of the help (after the options).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from decimal import Decimal, InvalidOperation
from typing import Any

import click

#: the target of a deprecated alias of the case argument (``--case FILE``, formerly an option)
CASE = "CASE"

EXAMPLES = "Examples:"

# old spelling -> new spelling, or (new spelling, value conversion), or CASE
Renamed = Mapping[str, str | tuple[str, Callable[[str], str]]]


def split_examples(text: str | None) -> tuple[str | None, str | None]:
    """(help without its trailing ``\\b Examples:`` paragraph, that paragraph or None)."""
    if not text:
        return text, None
    marker = "\b\n" + EXAMPLES
    import inspect

    text = inspect.cleandoc(text)
    at = text.rfind(marker)
    if at < 0:
        return text, None
    return text[:at].rstrip(), text[at:]


class ExamplesLast:
    """Mixin: the docstring's last paragraph ``\\b Examples: ...`` is shown at the end of the help."""

    help: str | None
    epilog: str | None

    def _examples_last(self) -> None:
        self.help, examples = split_examples(self.help)
        if examples is not None and not self.epilog:
            self.epilog = examples


class Command(ExamplesLast, click.Command):
    """A command of rkbcal: deprecated option spellings (``renamed``) are translated to the new ones,
    with a one-line note on stderr, before click parses; ``--case FILE`` (where ``renamed`` maps it to
    :data:`CASE`) becomes the argument CASE."""

    def __init__(self, *args, renamed: Renamed | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.renamed = dict(renamed or {})
        self._examples_last()

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        case_given: list[str] = []
        if self.renamed:
            args = self._translate(ctx, list(args), case_given)
        rest = super().parse_args(ctx, args)
        if case_given:
            value = case_given[-1]
            given = ctx.params.get("case_path")
            if given is not None and str(given) != value:
                raise click.UsageError(f"CASE {given} and --case {value} differ; give the case once, as CASE", ctx)
            param = next(p for p in self.get_params(ctx) if p.name == "case_path")
            ctx.params["case_path"] = param.process_value(ctx, value)  # checked as CASE is
        return rest

    def _takes_value(self, ctx: click.Context) -> set[str]:
        return {
            name
            for p in self.get_params(ctx)
            if isinstance(p, click.Option) and not p.is_flag and not p.count
            for name in p.opts + p.secondary_opts
        }

    def _translate(self, ctx: click.Context, args: list[str], case_given: list[str]) -> list[str]:
        takes_value = self._takes_value(ctx)
        out: list[str] = []
        i = 0
        while i < len(args):
            token = args[i]
            i += 1
            if token == "--":
                out.append(token)
                out.extend(args[i:])
                break
            name, eq, value = token.partition("=")
            if name not in self.renamed:
                out.append(token)
                if token in takes_value and i < len(args):  # its value, whatever it looks like
                    out.append(args[i])
                    i += 1
                continue
            new = self.renamed[name]
            if not eq:
                if i >= len(args):
                    raise click.BadOptionUsage(name, f"Option '{name}' requires an argument.", ctx)
                value = args[i]
                i += 1
            if new == CASE:
                self._note(ctx, name, "the argument CASE")
                case_given.append(value)
                continue
            convert: Callable[[str], str] | None = None
            if isinstance(new, tuple):
                new, convert = new
            self._note(ctx, name, new)
            out += [new, convert(value) if convert is not None else value]
        return out

    def _note(self, ctx: click.Context, old: str, new: str) -> None:
        if ctx.resilient_parsing:  # shell completion
            return
        where = ctx.command_path[len(ctx.find_root().command_path) :].strip() or ctx.command_path
        click.echo(
            f"rkbcal: warning: {where} {old} is deprecated and goes in the next release; use {new}",
            err=True,
        )


def fraction_to_percent(value: str) -> str:
    """A deprecated fraction option's value (0.02) as the percent its new spelling takes ("2.00");
    anything that is not a number passes unchanged, for click to refuse under the new name."""
    try:
        return str(Decimal(value.strip()) * 100)
    except (InvalidOperation, ValueError):
        return value


def percent_to_fraction(percent: float) -> float:
    """2 (percent) -> 0.02, the float nearest to the decimal value given (0.7 -> 0.007, not
    0.006999999999999999)."""
    return float(Decimal(repr(float(percent))) / 100)


def case_argument(required: bool = False):
    """CASE, the case file: on every command that takes one. Optional where the stage reads W/case.toml."""
    return click.argument(
        "case_path", metavar="CASE" if required else "[CASE]", required=required, type=click.Path(dir_okay=False)
    )


json_option = click.option(
    "--json",
    "as_json",
    is_flag=True,
    help="Print the result as one JSON object on stdout instead of the text.",
)


def to_json(data: Any) -> str:
    """The one JSON form of a printed result: plain types (numpy, pandas rows and frames, paths),
    NaN and inf as null, sorted keys, indent 2."""
    from ..util import clean_json

    return json.dumps(clean_json(_plain(data)), indent=2, sort_keys=True, default=str, allow_nan=False)


def _plain(obj: Any) -> Any:
    import pandas as pd

    if isinstance(obj, pd.DataFrame):
        return obj.to_dict(orient="records")
    if isinstance(obj, pd.Series):
        return obj.to_dict()
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    from pathlib import PurePath

    if isinstance(obj, PurePath):
        return str(obj)
    return obj


def echo_json(data: Any) -> None:
    click.echo(to_json(data))


def echo_json_file(path, notes=(), files: Mapping | None = None) -> None:
    """A stage's JSON record (what it just wrote, e.g. W/screen/summary.json) on stdout, with the
    stage's ``notes`` and ``files`` (name -> path) where the record has none of its own."""
    from pathlib import Path

    data = json.loads(Path(path).read_text())
    if isinstance(data, dict):
        data.setdefault("notes", list(notes))
        if files is not None:
            data.setdefault("files", dict(files))
    echo_json(data)
