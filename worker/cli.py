"""The `tcsr` console script: one parser, subcommands contributed by each package.

It lives in worker/ because worker is the one package allowed to import both
solver/ and service/.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

import service.cli
import solver
import solver.cli

if TYPE_CHECKING:
    from service.settings import Settings
    from worker.embedded import EmbeddedWorker


def build_parser() -> argparse.ArgumentParser:
    """The full `tcsr` argument parser with every package's subcommands."""
    parser = argparse.ArgumentParser(
        prog="tcsr",
        description="Temporally consistent surface reconstruction of point-cloud sequences.",
    )
    parser.add_argument("--version", action="version", version=f"tcsr {solver.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    solver.cli.add_commands(subparsers)
    service.cli.add_commands(subparsers)
    add_commands(subparsers)
    return parser


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register the worker's own subcommands (`tcsr worker`), and give `tcsr serve`
    (service.cli, registered before) its in-process worker."""
    from worker.run import add_worker_command

    add_worker_command(subparsers)
    subparsers.choices["serve"].set_defaults(embedded_worker_factory=embedded_worker)


def embedded_worker(settings: Settings) -> EmbeddedWorker:
    """The in-process worker of `tcsr serve` (Celery's worker is imported only then)."""
    from worker.embedded import EmbeddedWorker

    return EmbeddedWorker(settings)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `tcsr` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 0
    return int(handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
