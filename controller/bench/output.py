# A benchmark's JSON report: written only where the command line asked (--out), never into the current folder unasked.
"""Shared by the ``bench`` suites."""

from __future__ import annotations

import json
from pathlib import Path


def save_report(report: dict, out: str | None, announce: bool = True) -> None:
    """Write ``report`` as indented JSON to ``out`` (nothing when None) and,
    with ``announce``, name the file on stdout after the table."""
    if out is None:
        return
    Path(out).write_text(json.dumps(report, indent=2))
    if announce:
        print(f"\nJSON report: {out}")
