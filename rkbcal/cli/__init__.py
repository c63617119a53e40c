"""The command line: a thin click layer, one module per command. Only the cli package prints or exits."""

from __future__ import annotations

import sys
from types import MappingProxyType

import click

from .. import __version__
from ..errors import InputError
from .grammar import Command, ExamplesLast

EXIT_BAD_INPUT = 2


# Stage commands live beside their stages and are imported on first use, so that
# `rkbcal run` does not pay for statsmodels and matplotlib at start-up.
LAZY_COMMANDS = MappingProxyType(
    {
        "check": "check",
        "run": "run",
        "angle": "angle",
        "measure": "angle",
        "records": "records",
        "screen": "screen",
        "ascent": "ascent",
        "ccd": "ccd",
        "optimize": "optimize",
        "validate": "validate",
        "lab": "lab",
        "study": "study",
        "report": "report",
        "full-run": "full_run",
        "calibrate": "calibrate",
        "noise": "noise",
        "completion": "completion",
    }
)


class OneLineUsageError(click.UsageError):
    """A click usage error (bad option value, missing argument, unknown option or command)
    shown as rkbcal shows bad input: one line ``rkbcal: error: ...``, exit code 2."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, exc: click.UsageError):
        super().__init__(exc.format_message(), exc.ctx)

    def show(self, file=None) -> None:
        ctx = self.ctx
        where = ctx.command_path.split(" ", 1)[1] + ": " if ctx is not None and " " in ctx.command_path else ""
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        message = " ".join(self.format_message().split())  # one line, whatever click wrapped
        click.echo(f"rkbcal: error: {where}{message}{hint}", err=True)


def _one_line(exc: click.UsageError) -> click.UsageError:
    if isinstance(exc, (OneLineUsageError, click.exceptions.NoArgsIsHelpError)):
        return exc  # `rkbcal` alone shows the help, as every click program does
    return OneLineUsageError(exc)


class _Group(ExamplesLast, click.Group):
    """Map rkbcal's InputError, and click's usage errors, to one line on stderr and exit code 2;
    load stage commands lazily."""

    command_class = Command

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._examples_last()

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as exc:  # `rkbcal --bogus`
            raise _one_line(exc) from None

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | {n for n in LAZY_COMMANDS if self._load(n)})

    def get_command(self, ctx, name):
        self._load(name)
        return super().get_command(ctx, name)

    lazy = True  # the top level loads the stage commands; a command group of its own does not

    def _load(self, name) -> bool:
        if name in self.commands:
            return True
        if not self.lazy or name not in LAZY_COMMANDS:
            return False
        import importlib

        module = f"{__package__}.{LAZY_COMMANDS[name]}"
        try:
            importlib.import_module(module).register(self)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            return False
        return name in self.commands

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except InputError as exc:
            click.echo(f"rkbcal: error: {' '.join(str(exc).split())}", err=True)
            ctx.exit(EXIT_BAD_INPUT)
        except OSError as exc:  # a path the system refuses (too long, not permitted, ...) where it is first used
            from ..util import os_error_input

            bad = os_error_input(exc)
            if bad is None:
                raise
            click.echo(f"rkbcal: error: {' '.join(str(bad).split())}", err=True)
            ctx.exit(EXIT_BAD_INPUT)
        except click.UsageError as exc:  # a sub-command's options and arguments
            raise _one_line(exc) from None


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rkbcal")
def main():
    """Calibrate DEM parameters of crop seeds against a measured angle of repose (LIGGGHTS, RCM).

    The case is the argument CASE of every command that takes one; the stages that find it in the work
    directory (W/case.toml) take it optionally. `rkbcal COMMAND -h` shows a command's options.
    `rkbcal completion bash` prints the shell completion script (README: Shell completion).

    \b
    Examples:
      rkbcal check cases/smoke.toml
      rkbcal screen cases/rkb.toml --workdir W && rkbcal ascent --workdir W
    """


class SubGroup(_Group):
    """A command group of its own (``rkbcal records``): one-line errors, no lazy loading."""

    lazy = False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
