"""`firerig cameras`: what every capture backend sees."""

from __future__ import annotations

import argparse
import json

COLUMNS = ("backend", "id", "address", "vendor", "model", "serial")


def register(subparsers) -> None:
    """Add the capture subcommands to an argparse subparsers object (each sets ``func``)."""
    p = subparsers.add_parser(
        "cameras",
        help="list the cameras every backend sees (Aravis, V4L2, libcamera)",
        description="List the cameras that Aravis (GigE/USB3 Vision), V4L2 and libcamera see.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def format_table(rows: list[dict]) -> str:
    """Rows as an aligned text table; a backend that could not look shows its error."""
    cams = [r for r in rows if "error" not in r or r.get("id")]
    lines = []
    if cams:
        table = [COLUMNS] + [tuple(str(r.get(c) or "-") for c in COLUMNS) for r in cams]
        widths = [max(len(row[i]) for row in table) for i in range(len(COLUMNS))]
        lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip() for row in table]
        lines += [f"  {r['id']}: {r['error']}" for r in cams if r.get("error")]
    else:
        lines.append("no cameras found")
    lines += [f"{r['backend']}: {r['error']}" for r in rows if "error" in r and not r.get("id")]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from capture.backends import list_cameras

    rows = list_cameras()
    print(json.dumps(rows, indent=2, default=str) if getattr(args, "json", False) else format_table(rows))
    return 0
