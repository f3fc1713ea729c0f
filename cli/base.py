"""The click classes every tcsr command is built from.

They keep the look of the argparse parser the script had before: a lower-case
"usage:" line, help for positional arguments, options in titled sections,
commands listed in the order they were added, and options that take several
values (`--encoder-widths 16 32`), which click has no notion of.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import click

# What argparse takes for a negative number rather than for an option.
_NEGATIVE_NUMBER = re.compile(r"^-\d+$|^-\d*\.\d+$")

OPTIONS = "options"


class Formatter(click.HelpFormatter):
    """click's help formatter with argparse's "usage: " prefix."""

    def write_usage(self, prog: str, args: str = "", prefix: str | None = None) -> None:
        super().write_usage(prog, args, "usage: " if prefix is None else prefix)


class Context(click.Context):
    formatter_class = Formatter


class Argument(click.Argument):
    """A positional argument with a help text, listed under "positional arguments"."""

    def __init__(self, param_decls: Sequence[str], *, help: str = "", **attrs: Any) -> None:
        super().__init__(param_decls, **attrs)
        self.help = help


class Option(click.Option):
    """An option listed under its own section of the help.

    variadic: the option takes every following word up to the next option, joined
    by spaces into one value (argparse's nargs="+").
    extra_rows: (title, rows) of a further help section shown with this option.
    """

    def __init__(self, param_decls: Sequence[str], *, section: str = OPTIONS,
                 variadic: bool = False,
                 extra_rows: tuple[str, list[tuple[str, str]]] | None = None,
                 **attrs: Any) -> None:
        super().__init__(param_decls, **attrs)
        self.section = section
        self.variadic = variadic
        self.extra_rows = extra_rows


def join_variadic(args: Sequence[str], flags: set[str]) -> list[str]:
    """args with the words after each flag in `flags` joined into one value.

    A word starting with "-" ends the run unless it is a negative number.
    """
    out: list[str] = []
    i = 0
    while i < len(args):
        arg = args[i]
        out.append(arg)
        i += 1
        if arg == "--":
            out.extend(args[i:])
            break
        if arg in flags:
            words = []
            while i < len(args) and (not args[i].startswith("-")
                                     or _NEGATIVE_NUMBER.match(args[i])):
                words.append(args[i])
                i += 1
            if words:
                out.append(" ".join(words))
    return out


class Command(click.Command):
    """A command whose help lists arguments and sectioned options."""

    context_class = Context

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        flags = {opt for p in self.params if getattr(p, "variadic", False) for opt in p.opts}
        return super().parse_args(ctx, join_variadic(args, flags) if flags else args)

    def format_help(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        self.format_usage(ctx, formatter)
        self.format_help_text(ctx, formatter)
        arguments = [(p.human_readable_name, p.help) for p in self.get_params(ctx)
                     if isinstance(p, Argument) and p.help]
        if arguments:
            with formatter.section("positional arguments"):
                formatter.write_dl(arguments)
        sections: dict[str, list[tuple[str, str]]] = {}
        for param in self.get_params(ctx):
            record = None if isinstance(param, click.Argument) else param.get_help_record(ctx)
            if record is not None:
                sections.setdefault(getattr(param, "section", OPTIONS), []).append(record)
            extra = getattr(param, "extra_rows", None)
            if extra and extra[1]:
                sections.setdefault(extra[0], []).extend(extra[1])
        for title, rows in sections.items():
            with formatter.section(title):
                formatter.write_dl(rows)
        if isinstance(self, click.Group):
            self.format_commands(ctx, formatter)
        self.format_epilog(ctx, formatter)


class Group(Command, click.Group):
    """The `tcsr` group: commands in the order they were added, each a Command."""

    command_class = Command

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(self.commands)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, cmd.short_help or cmd.help or "") for name, cmd in self.commands.items()
                if not cmd.hidden]
        if rows:
            with formatter.section("commands"):
                formatter.write_dl(rows)
