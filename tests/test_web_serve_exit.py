"""``biteask serve``'s exit code follows the signal it received, whatever uvicorn re-raises.

uvicorn passes Ctrl-C on by raising SIGINT again after its shutdown, and under
asyncio that lands in asyncio's own handler; a loaded machine saw ``serve``
exit 0 after Ctrl-C (tests/test_web_load.py). Here the re-raise is taken away
(``signal.raise_signal`` does nothing), the worst case of that path: the code
must still be 130 after SIGINT and 0 after SIGTERM.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SCRIPT = textwrap.dedent(
    """
    import os, signal, socket, sys, threading, time
    import typer, uvicorn
    from biteask.cli.serve import _run_until_signalled

    async def app(scope, receive, send):
        if scope["type"] == "lifespan":
            while True:
                message = await receive()
                await send({"type": message["type"] + ".complete"})
                if message["type"] == "lifespan.shutdown":
                    return

    signal.raise_signal = lambda sig: None  # uvicorn's pass-on lost
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    which = getattr(signal, sys.argv[1])
    threading.Timer(1.0, lambda: os.kill(os.getpid(), which)).start()
    try:
        _run_until_signalled(uvicorn.Config(app, log_level="warning"), sock)
    except typer.Exit as done:
        sys.exit(done.exit_code)
    sys.exit(0)
    """
)


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 0)])
def test_the_exit_code_follows_the_signal(name: str, code: int) -> None:
    assert hasattr(signal, name)
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, name], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == code, done.stderr
