"""The progress line of the commands that take a while (render, report, import; process has its own with
rate and ETA): a tqdm bar on stderr, drawn only where stderr is a terminal, so pipes, logs and the
one-line error contract see nothing of it."""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress(iterable=None, desc: str = "", unit: str = "it", total: int | None = None) -> tqdm:
    """tqdm over `iterable` (or a bar of `total` steps to update()) on stderr; off when stderr is no tty."""
    return tqdm(iterable, desc=desc, unit=unit, total=total, file=sys.stderr, disable=None, dynamic_ncols=True)
