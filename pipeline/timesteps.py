"""The --timesteps argument shared by process, reconstruct and render (no other imports: no cycles)."""

from __future__ import annotations

import argparse


def parse_timesteps(text: str) -> slice:
    """'A:B' (A..B-1, either end optional) or 'N' (just N) -> slice; argparse error otherwise."""
    try:
        a, colon, b = text.partition(":")
        s = slice(int(a) if a else None, int(b) if b else None) if colon else slice(int(a), int(a) + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"timesteps must be A:B or N, not {text!r}") from None
    if any(v is not None and v < 0 for v in (s.start, s.stop)):
        raise argparse.ArgumentTypeError(f"timesteps must be >= 0, not {text!r}")
    return s
