"""The command line's names for the library's arguments: ``flag_names``.

The library checks each argument once, under its Python name (``samples: must be at least 1, got 0``).
The CLI calls the library inside ``flag_names({"samples": "--samples", ...})``, and its user reads the
flag instead (``--samples: must be at least 1, got 0``). Every check's message starts with the name it
was given (``flexform_drake.checks``), followed by ``:``, a space or ``[``, so the rename is exact: a
message whose first word is not one of the names (a file path, a sentence) passes unchanged.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Mapping

__all__ = ["flag_names"]

_FIRST_NAME = re.compile(r"[A-Za-z_]\w*(?=[:\s\[])")


@contextlib.contextmanager
def flag_names(flags: Mapping[str, str]) -> Iterator[None]:
    """Inside the block, a ValueError or an OSError of one message (a ConnectionError, say) that starts with
    an argument name of ``flags`` is raised again (same type, one line) starting with that argument's flag."""
    try:
        yield
    except (ValueError, OSError) as exc:
        renamed = _renamed(exc, flags)
        if renamed is None:
            raise
        raise renamed from None


def _renamed(exc: Exception, flags: Mapping[str, str]) -> Exception | None:
    if len(exc.args) != 1 or not isinstance(exc.args[0], str):
        return None
    text = exc.args[0]
    match = _FIRST_NAME.match(text)
    if match is None or match.group() not in flags:
        return None
    message = flags[match.group()] + text[match.end():]
    try:
        return type(exc)(message)
    except TypeError:  # an exception class with other constructor arguments
        return ValueError(message)
