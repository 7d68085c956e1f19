"""Argument types shared by several commands."""

from __future__ import annotations

import argparse

__all__ = ["dwell_seconds"]


def dwell_seconds(text: str) -> float:
    """``--dwell``: seconds of rest at the start and end of a filmed path, 0–10."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not 0 <= v <= 10:
        raise argparse.ArgumentTypeError(f"dwell must be 0-10 s (got {text})")
    return v
