"""`rkbcal completion SHELL`: the shell completion script (click's own, for the `rkbcal` program)."""

from __future__ import annotations

import click

from .grammar import Command

SHELLS = ("bash", "zsh", "fish")


@click.command("completion", cls=Command)
@click.argument("shell", type=click.Choice(SHELLS))
def completion_cmd(shell):
    """Print the completion script of SHELL for the `rkbcal` command: commands, options, choices and
    file names complete on TAB. Load it from the shell's start-up file (bash needs 4.4 or newer); it is
    the script `_RKBCAL_COMPLETE=bash_source rkbcal` prints (zsh_source, fish_source).

    \b
    Examples:
      eval "$(rkbcal completion bash)"            # in ~/.bashrc
      rkbcal completion fish > ~/.config/fish/completions/rkbcal.fish
    """
    from click.shell_completion import get_completion_class

    root = click.get_current_context().find_root().command
    cls = get_completion_class(shell)
    assert cls is not None  # every shell of SHELLS is one of click's
    click.echo(cls(root, {}, "rkbcal", "_RKBCAL_COMPLETE").source())


def register(main) -> None:
    main.add_command(completion_cmd)
