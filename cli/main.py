"""The `tcsr` group and `main`, the console script's entry point."""

from __future__ import annotations

import sys
from collections.abc import Sequence

import click

import solver
from cli import client, local, server
from cli.base import Group


@click.group(cls=Group, invoke_without_command=True,
             context_settings={"help_option_names": ["-h", "--help"]},
             help="Temporally consistent surface reconstruction of point-cloud sequences.")
@click.version_option(solver.__version__, "--version", prog_name="tcsr",
                      message="%(prog)s %(version)s",
                      help="show program's version number and exit")
@click.pass_context
def tcsr(ctx: click.Context) -> None:
    if ctx.invoked_subcommand is None:
        click.echo(ctx.get_help())


# In the order of `tcsr --help`.
for command in (local.reconstruct, local.evaluate, local.sample, server.serve, client.submit,
                client.status, client.download, client.token, server.worker):
    tcsr.add_command(command)


def main(argv: Sequence[str] | None = None) -> int:
    """Run `tcsr` on argv (default sys.argv[1:]); returns the exit status.

    Usage errors print click's message and return 2; a command returns its own
    status. An interrupt propagates as KeyboardInterrupt, as in any Python program.
    """
    try:
        status = tcsr.main(args=None if argv is None else list(argv), prog_name="tcsr",
                           standalone_mode=False)
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Abort as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt):
            raise exc.__cause__ from None
        click.echo("Aborted!", err=True)
        return 1
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
