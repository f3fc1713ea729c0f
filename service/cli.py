"""Subcommands of `tcsr` that start or talk to the HTTP service."""

from __future__ import annotations

import argparse


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register the service's subcommands (serve, submit, status, download)."""
    del subparsers  # subcommands arrive with the service
