"""Where ``biteask serve`` listens: its socket, bound before anything is printed, and the
URLs a tablet can open.

:func:`bind` binds and listens on (host, port) at once, so the URLs printed
after it are this server's (a busy port is one clear line, and nothing is
printed that would open another server's meal). :func:`reachable_hosts` turns
a wildcard address (``0.0.0.0``, ``::``), which no browser can open, into this
machine's own addresses: its LAN addresses, then loopback.
:func:`server_parts` names the event loop and HTTP parser uvicorn runs.
"""

from __future__ import annotations

import contextlib
import errno
import importlib.util
import ipaddress
import socket

from biteask.errors import BiteaskInputError

#: The addresses that mean "every interface of this machine".
WILDCARDS = ("0.0.0.0", "::", "")
#: A documentation address (TEST-NET-1): "connecting" a UDP socket to it sends nothing,
#: but makes the system choose the interface it would route through: the LAN address.
_PROBE = ("192.0.2.1", 9)


def server_parts() -> tuple[str, str]:
    """uvicorn's ``loop`` and ``http``: uvloop and httptools (the ``[live]`` extra) where installed.

    Both are C: with 20 meals on one loop, the pure-Python asyncio loop and h11 parser
    were most of the loop's work, and a STOP waited behind it (a probe's STOP POST p95
    24.2 ms beside 20 meals against 9.2 ms beside one, on a busy 2-core machine; 12.7
    against 8.5 ms with these two: docs/session.md, "STOP under load"). uvloop has no
    Windows build, so there, and wherever either is missing, uvicorn's pure-Python parts.
    """
    loop = "uvloop" if importlib.util.find_spec("uvloop") is not None else "asyncio"
    http = "httptools" if importlib.util.find_spec("httptools") is not None else "h11"
    return loop, http


def bind(host: str, port: int) -> socket.socket:
    """A TCP socket bound to (``host``, ``port``) and listening; BiteaskInputError if it cannot."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP named, not 0: asyncio sets TCP_NODELAY on an accepted connection only when
    # its socket's proto says TCP (base_events._set_nodelay). With proto 0 every reply on a
    # kept-alive connection (headers and body written apart) waited ~40 ms for a delayed ACK.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    # As uvicorn does: a port left in TIME_WAIT by the last run may be bound again at once
    # (on Linux this never lets two servers listen on one port).
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            problem = f"port {port} on {host} is in use (another server?); choose another --port"
        else:
            problem = f"cannot listen on {host} port {port}: {exc.strerror or exc}"
        where = "--port" if exc.errno == errno.EADDRINUSE else "--host"
        raise BiteaskInputError(where, problem) from None
    return sock


def _lan_addresses(ipv6: bool) -> list[str]:
    """This machine's own non-loopback addresses: the routed one first, then its name's."""
    family = socket.AF_INET6 if ipv6 else socket.AF_INET
    found: list[str] = []
    with socket.socket(family, socket.SOCK_DGRAM) as probe, contextlib.suppress(OSError):
        probe.connect(("2001:db8::1", 9) if ipv6 else _PROBE)
        found.append(str(probe.getsockname()[0]))
    with contextlib.suppress(OSError):
        for *_, sockaddr in socket.getaddrinfo(socket.gethostname(), None, family):
            found.append(str(sockaddr[0]))
    usable = []
    for text in dict.fromkeys(found):
        ip = ipaddress.ip_address(text.split("%", 1)[0])
        if not (ip.is_loopback or ip.is_unspecified or ip.is_link_local):
            usable.append(text)
    return usable


def reachable_hosts(host: str) -> list[str]:
    """The hosts to print in URLs for a server listening on ``host`` (never a wildcard).

    >>> reachable_hosts("127.0.0.1"), reachable_hosts("::1")
    (['127.0.0.1'], ['[::1]'])
    >>> reachable_hosts("0.0.0.0")[-1]
    '127.0.0.1'
    """
    if host not in WILDCARDS:
        return [f"[{host}]" if ":" in host else host]
    ipv6 = host == "::"
    lan = [f"[{a}]" if ":" in a else a for a in _lan_addresses(ipv6)]
    return [*lan, "[::1]" if ipv6 else "127.0.0.1"]
