"""Parameter files in MAVProxy's `.parm` format: one `NAME VALUE` a line (a comma works as the separator
too, as Mission Planner writes it), `#` starts a comment, blank lines are ignored. The one reader and writer
of the project (`taipan design --parm`, `taipan-autopilot --param-file`, the launchers' `--param-file`).

    read_parm(path, known=None) -> dict[str, float]
    write_parm(path, values, comments=())

Names are checked against `known` (default: the autopilot's parameter table), without regard to case as
the table matches them, and returned in the table's spelling; values must be finite numbers. The first
bad line raises `ParmError` naming the file and line, and nothing is returned. Ranges are the table's
business: `ParamTable.set_many` judges the values as a set.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Iterable, Mapping


class ParmError(ValueError):
    """A parameter file that cannot be read or holds a bad line; the message names the file and line."""


def _table_names() -> list[str]:
    from autopilot.parameters.params import default_specs   # the table's names, without building a table

    return [s.name for s in default_specs()]


def read_parm(path: str | os.PathLike, known: Iterable[str] | None = None) -> dict[str, float]:
    """{NAME: value} of a .parm file, in its order; ParmError on the first bad line, an unknown name or
    a name given twice."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParmError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    canonical = {n.upper(): n for n in (_table_names() if known is None else known)}
    values: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.replace(",", " ").split()
        where = f"{path}:{number}"
        if len(fields) != 2:
            raise ParmError(f"{where}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, text_value = fields
        try:
            value = float(text_value)
        except ValueError:
            raise ParmError(f"{where}: {name}: {text_value!r} is not a number") from None
        if not math.isfinite(value):
            raise ParmError(f"{where}: {name}: {text_value!r} is not finite")
        spelled = canonical.get(name.upper())
        if spelled is None:
            raise ParmError(f"{where}: unknown parameter {name!r}")
        if spelled in values:
            raise ParmError(f"{where}: {spelled} given twice")
        values[spelled] = value
    return values


def write_parm(path: str | os.PathLike, values: Mapping[str, float], comments: Iterable[str] = ()) -> Path:
    """Write `values` as a .parm file, each comment line first as `# ...`; floats in their shortest exact
    form, so read_parm gives them back bit for bit. Written to a temporary file and renamed, so a reader
    (or a concurrent writer of the same content) never sees half a file."""
    path = Path(path)
    lines = [f"# {c}".rstrip() for text in comments for c in str(text).splitlines()]
    for name, value in values.items():
        value = float(value)
        if not math.isfinite(value) or not name or any(ch.isspace() or ch in ",#" for ch in name):
            raise ParmError(f"{path}: cannot write {name!r} = {value!r}")
        lines.append(f"{name:<16} {int(value) if value.is_integer() and abs(value) < 2 ** 53 else repr(value)}")
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(temporary, path)
    return path
