"""How a bad value is shown and what its wrong type raises: ``show`` (a bounded repr) and ``CheckTypeError``."""

from __future__ import annotations

import math
import reprlib

__all__ = ["CheckTypeError", "show"]


class CheckTypeError(TypeError, ValueError):
    """A value of the wrong type (a TypeError that is also a ValueError, so one ``except ValueError``
    catches every check)."""


# ---------------------------------------------------------------------------------------------
# Showing a value: bounded whatever it is (a YAML alias bomb or a 10^5-digit integer included).

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 3, 6, 6, 4
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 40, 40, 30


def show(value, limit: int = 60) -> str:
    """``repr(value)`` cut to at most ``limit`` characters, computed in bounded time and memory.

    Containers are shown to a depth of 3 and 6 items per level (``reprlib``); an integer too long to
    print is shown as ``<integer of N digits>``.
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 100:
        text = f"<integer of about {int(value.bit_length() * math.log10(2)) + 1} digits>"
    else:
        try:
            text = _REPR.repr(value)
        except Exception:  # noqa: BLE001 - a value whose repr fails must still be named
            text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."
