"""Which requests a web server of the toolkit on this machine (the labeller, the live preview) answers, and where
they listen by default (`HOST`, `LABELLER_PORT`).

A page on another site can point its own name at 127.0.0.1 (DNS rebinding) and then read what a local server
answers as if it were its own. Its requests still name that site: in `Host`, and in `Origin` where the browser
sends one. So a server listening on a loopback address answers only a loopback `Host`, and a request whose
`Origin` is not the `Host` it was sent to comes from another site's page.
"""

from __future__ import annotations

import ipaddress
from email.message import Message
from urllib.parse import urlsplit

# Where the labeller and the live preview listen unless told otherwise: this machine only.
HOST = "127.0.0.1"
# The labeller's port unless `--port` gives one (0 picks a free one).
LABELLER_PORT = 8000


def is_loopback(host: str) -> bool:
    """`localhost` or a loopback address (127.0.0.0/8, ::1): a name only this machine reaches."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def host_name(host: str) -> str:
    """The name in a `Host` header, without its port: `127.0.0.1:8000` -> `127.0.0.1`, `[::1]:8000` -> `::1`."""
    return host[1:].split("]", 1)[0] if host.startswith("[") else host.rsplit(":", 1)[0]


def foreign_host(headers: Message, listening_on: str) -> str | None:
    """The request's `Host` when the server listens on a loopback address (`listening_on`) and that Host is not a
    loopback name; else None."""
    if not is_loopback(listening_on):
        return None
    host = (headers.get("Host") or "").strip()
    return None if is_loopback(host_name(host)) else host


def foreign_origin(headers: Message) -> str | None:
    """The request's `Origin` when it is not the `Host` the request was sent to (`null` included); else None."""
    origin = headers.get("Origin")
    if origin is None:
        return None
    try:
        netloc = urlsplit(origin).netloc
    except ValueError:  # not a URL at all (`http://[::1`)
        return origin
    return None if netloc == (headers.get("Host") or "") else origin
