"""Whether a received message's fields fit their MAVLink types: the first check of every message the core
takes, on both links, before any field reaches a struct, a clock or a control law.

A message decoded from a datagram always fits (the decoder unpacks each field from its C type); one built
in-process, replayed from a log or forged by a caller may not: an integer beyond its type, a float32 field
past float32's range, a string or array of the wrong length. Such a message could not be answered (its
echoed fields would not encode) and is refused whole. Non-finite floats do fit (MAVLink uses NaN for
"unknown"): each handler range-checks the values it uses.
"""
from __future__ import annotations

import math
import struct
from typing import Callable

from taipan_link.endpoint.udp import FROM_DATAGRAM

INT_RANGES = {f"{sign}int{bits}_t": ((0, 2 ** bits - 1) if sign == "u" else (-2 ** (bits - 1), 2 ** (bits - 1) - 1))
              for sign in ("u", "") for bits in (8, 16, 32, 64)}
INT_RANGES["uint8_t_mavlink_version"] = INT_RANGES["uint8_t"]
FLOAT32_MAX = 3.4028234663852886e38   # struct.pack('<f') refuses finite values beyond it

_checks: dict[type, Callable[[object], str | None]] = {}


def _scalar_misfit(ctype: str, v) -> bool:
    if ctype in ("float", "double"):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return True
        return ctype == "float" and math.isfinite(v) and abs(v) > FLOAT32_MAX
    lo, hi = INT_RANGES[ctype]
    return isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi


def _field_misfit(name: str, ctype: str, length: int, v) -> str | None:
    if ctype == "char":
        if not isinstance(v, (str, bytes)) or len(v) > max(length, 1):
            return f"{name} is not a string of at most {max(length, 1)} characters"
    elif length:
        if not isinstance(v, (list, tuple)) or len(v) != length:
            return f"{name} is not an array of {length}"
        if any(_scalar_misfit(ctype, x) for x in v):
            return f"{name} has an element beyond {ctype}"
    elif _scalar_misfit(ctype, v):
        return f"{name} = {v!r:.20} does not fit {ctype}"
    return None


def _check_for(cls):
    """The check of one message class, built once. The GCS link floods through here, so the common
    case (no arrays, no strings: COMMAND_LONG, MANUAL_CONTROL, ...) is one exact-type pass over the values."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    layout = tuple((n, types[n], lengths[n]) for n in cls.fieldnames)
    ints = tuple((n, *INT_RANGES[t]) for n, t, k in layout if not k and t in INT_RANGES)
    floats = tuple(n for n, t, k in layout if not k and t == "float")
    doubles = tuple(n for n, t, k in layout if not k and t == "double")
    rest = tuple(f for f in layout if f[2] or f[1] == "char")
    # float arrays (quaternions, covariances): struct packs them at C speed and refuses what does not fit.
    packers = {n: struct.Struct(f"<{k}f") for n, t, k in rest if t == "float"}

    def check(msg) -> str | None:
        get = msg.__dict__.get
        for n, lo, hi in ints:
            v = get(n)
            if type(v) is not int or not lo <= v <= hi:
                return _field_misfit(n, types[n], 0, v) or f"{n} does not fit {types[n]}"
        for n in floats:
            v = get(n)
            if type(v) is float:
                if (v > FLOAT32_MAX or v < -FLOAT32_MAX) and not math.isinf(v):
                    return f"{n} = {v!r:.20} does not fit float"
            elif _scalar_misfit("float", v):
                return f"{n} = {v!r:.20} does not fit float"
        for n in doubles:
            if _scalar_misfit("double", get(n)):
                return f"{n} does not fit double"
        for n, t, k in rest:
            v = get(n)
            packer = packers.get(n)
            if packer is not None and isinstance(v, (list, tuple)) and len(v) == k:
                try:
                    packer.pack(*v)
                    continue
                except (struct.error, OverflowError, TypeError):
                    pass   # the slow path says which element
            elif t == "uint8_t" and k and isinstance(v, (list, tuple)) and len(v) == k:
                try:
                    bytes(v)   # every element an int in 0..255, at C speed
                    continue
                except (TypeError, ValueError):
                    return f"{n} has an element beyond uint8_t"
            why = _field_misfit(n, t, k, v)
            if why:
                return why
        return None

    _checks[cls] = check
    return check


def misfit(msg) -> str | None:
    """The first field of `msg` that does not fit its MAVLink type, with why; None if every one does
    (at once for one a link decoded from a datagram: taipan_link.endpoint.udp.FROM_DATAGRAM)."""
    if msg.__dict__.get(FROM_DATAGRAM):
        return None
    check = _checks.get(type(msg)) or _check_for(type(msg))
    return check(msg)
