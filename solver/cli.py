"""Subcommands of `tcsr` that run the solver locally (no server needed).

Each subcommand imports its heavy modules (torch) only when it runs, so that
`tcsr --help` stays fast.
"""

from __future__ import annotations

import argparse


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register the solver's subcommands on the `tcsr` parser."""
    del subparsers  # subcommands (reconstruct, evaluate, sample) arrive with the solver
