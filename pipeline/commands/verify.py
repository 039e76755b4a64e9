"""`firerig verify FILE`: exit 0 intact, 1 damage found (pipeline.verify)."""

from __future__ import annotations

from pipeline.verify import report_lines, verify


def run(args) -> int:
    v = verify(args.file)
    for line in report_lines(v):
        print(line)
    return 0 if v.ok else 1


def register(sub) -> None:
    p = sub.add_parser("verify", help="read every chunk of a take or density file and report damage (exit 1)")
    p.add_argument("file")
    p.set_defaults(func=run)
