"""CLI subcommands of the Monte Carlo studies (thresholds, confusion, sweep)."""

from __future__ import annotations

import argparse


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Register the Monte Carlo subcommands on the ``jaxftc`` parser."""
    return None
