"""Network locations: ``scheduler_address``, a Dask scheduler's ``SCHEME://HOST:PORT``, checked without
connecting (so a typo is refused before any cluster work; reaching it is ``executors``' job)."""

from __future__ import annotations

__all__ = ["SCHEDULER_SCHEMES", "scheduler_address"]

# Schemes a Dask scheduler address may have (distributed.comm.registry; "inproc" only in-process).
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def scheduler_address(name: str, value) -> str | None:
    """``value`` (stripped) if it is ``SCHEME://HOST:PORT`` with a scheme of SCHEDULER_SCHEMES, or ``HOST:PORT``
    (meaning tcp); None stays None.

    Raises:
        ValueError: one line, e.g. ``scheduler: unsupported scheme 'http' in 'http://a:1' (expected one of ...)``.
    """
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{name}: expected tcp://HOST:PORT, got {value!r}")
    address = value.strip()
    scheme, sep, location = address.rpartition("://")
    if not sep:
        scheme, location = "tcp", address
    if scheme not in SCHEDULER_SCHEMES:
        raise ValueError(f"{name}: unsupported scheme {scheme!r} in {address!r} (expected one of "
                         f"{', '.join(s + '://' for s in SCHEDULER_SCHEMES)}, e.g. tcp://HOST:PORT)")
    host, colon, port = location.rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{name}: expected {scheme}://HOST:PORT with a port in 1..65535, got {address!r}")
    return address
