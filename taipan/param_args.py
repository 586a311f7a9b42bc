"""The `--param NAME=NUMBER` option of `taipan run` and `taipan replay`, parsed in one place."""
from __future__ import annotations

import math
from typing import Iterable


def parse_params(items: Iterable[str] | None) -> dict[str, float]:
    """{name: value} of repeated `NAME=NUMBER` items (a later one wins); a ValueError naming the first
    bad item. The receiving parameter table judges names and ranges; only finite numbers reach it."""
    out = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise ValueError(f"--param {item!r}: expected NAME=NUMBER")
        if not math.isfinite(value):
            raise ValueError(f"--param {item!r}: {name} must be finite")
        out[name] = value
    return out
