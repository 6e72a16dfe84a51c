"""``biteask serve``'s own socket: replies on a kept-alive connection go out at once.

asyncio sets TCP_NODELAY on an accepted connection only when the listening
socket's proto is IPPROTO_TCP. The socket used to be made with proto 0, so
Nagle held each reply's body until the client's delayed ACK: every JSON
reply after a connection's first took about 40 ms more (measured: a GET of
``/api/csrf`` 44 ms before, 1.7 ms after, on one kept-alive connection).
"""

from __future__ import annotations

import asyncio
import importlib.util
import socket
import sys
from collections.abc import Callable

import pytest

from biteask.cli.serve_net import bind, server_parts


def test_the_socket_says_it_is_tcp() -> None:
    with bind("127.0.0.1", 0) as sock:
        assert sock.proto == socket.IPPROTO_TCP


def _accepted_nodelay(sock: socket.socket, run: Callable[..., int] = asyncio.run) -> int:
    """TCP_NODELAY of the server's side of one connection accepted on the listening ``sock``."""

    async def serve_one() -> int:
        seen: asyncio.Future[int] = asyncio.get_running_loop().create_future()

        def connected(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            conn = writer.get_extra_info("socket")
            seen.set_result(conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
            writer.close()

        server = await asyncio.start_server(connected, sock=sock)
        async with server:
            _, writer = await asyncio.open_connection(*sock.getsockname())
            flag = await asyncio.wait_for(seen, timeout=10)
            writer.close()
        return flag

    return run(serve_one())


def test_an_accepted_connection_has_nagle_off() -> None:
    assert _accepted_nodelay(bind("127.0.0.1", 0)) == 1


def test_with_proto_zero_asyncio_would_leave_nagle_on() -> None:
    # The check above can fail: the same server on a proto-0 socket gets no TCP_NODELAY.
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    assert _accepted_nodelay(sock) == 0


def test_serve_runs_uvloop_and_httptools_where_the_live_extra_installed_them() -> None:
    # The [live] extra brings both (uvloop only off Windows); the dev install has them.
    expected_loop = "asyncio" if sys.platform == "win32" else "uvloop"
    assert server_parts() == (expected_loop, "httptools")


@pytest.mark.parametrize(
    ("missing", "expected"),
    [
        ({"uvloop"}, ("asyncio", "httptools")),
        ({"httptools"}, ("uvloop", "h11")),
        ({"uvloop", "httptools"}, ("asyncio", "h11")),
    ],
)
def test_without_a_c_part_serve_falls_back_to_uvicorns_pure_python_one(
    monkeypatch: pytest.MonkeyPatch, missing: set[str], expected: tuple[str, str]
) -> None:
    real = importlib.util.find_spec

    def find_spec(name: str) -> object:
        return None if name in missing else real(name)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    assert server_parts() == expected


@pytest.mark.skipif(sys.platform == "win32", reason="uvloop has no Windows build")
def test_on_uvloop_an_accepted_connection_has_nagle_off_too() -> None:
    import uvloop

    assert _accepted_nodelay(bind("127.0.0.1", 0), uvloop.run) == 1
