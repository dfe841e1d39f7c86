"""Network options checked before anything starts: an address where a service must already listen."""

from __future__ import annotations

import socket
from urllib.parse import urlsplit

from talon.cli.errors import InputError

PROBE_TIMEOUT_S = 5.0


def check_listening(address: str, what: str, hint: str) -> None:
    """Refuse (`InputError`: `what address: nothing answers there (reason); hint`) a `host:port` or
    `scheme://host[:port]` address where nothing accepts a TCP connection within `PROBE_TIMEOUT_S`; clients
    would otherwise retry for minutes. An address with neither a port nor an http(s) scheme is left alone."""
    parts = urlsplit(address if "://" in address else f"//{address}")
    try:
        host, port = parts.hostname, parts.port or {"http": 80, "https": 443}.get(parts.scheme)
    except ValueError as err:
        raise InputError(f"{what} {address!r}: not an address: {err}") from err
    if not host or port is None:
        return
    try:
        socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S).close()
    except OSError as err:
        raise InputError(f"{what} {address}: nothing answers there ({err}); {hint}") from err


def check_bindable(host: str, port: int, flags: str = "--host/--port") -> None:
    """Refuse (`InputError` naming `flags`) a `host` and `port` this machine cannot listen on: a name that does
    not resolve, an address of another machine, a port in use or out of range."""
    try:
        socket.create_server((host, port)).close()
    except (OSError, OverflowError) as err:
        raise InputError(f"{flags} {host}:{port}: cannot listen there ({err})") from err
