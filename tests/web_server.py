"""A real ``biteask serve`` for tests: a subprocess on a free loopback port, a folder of its own.

``ServeProcess.start(folder, *args)`` runs ``python -m biteask.cli serve --dir
folder --port P *args`` and returns once the server has printed the
person's URL (it is listening then); ``stop()`` ends it as Ctrl-C would
(SIGINT: the robot is stopped, the logs closed), ``kill()`` as a power cut
would (SIGKILL), and ``restart()`` starts it again on the same port and
folder. ``api`` is an ``httpx.Client`` on the server's base URL.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

READY_PREFIX = "person's page:"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@dataclass
class ServeProcess:
    """One ``biteask serve`` process (see the module docstring)."""

    folder: Path
    args: tuple[str, ...]
    port: int
    host: str = "127.0.0.1"
    proc: subprocess.Popen[str] | None = None
    urls: list[str] = field(default_factory=list)
    output: list[str] = field(default_factory=list)

    @classmethod
    def start(
        cls, folder: Path, *args: str, host: str = "127.0.0.1", timeout: float = 60.0
    ) -> ServeProcess:
        """Start a server on ``folder`` with the extra ``args``; wait until it listens."""
        server = cls(folder, args, free_port(), host)
        server._launch(timeout)
        return server

    @property
    def base(self) -> str:
        """The server's base URL."""
        return f"http://{self.host}:{self.port}"

    def _launch(self, timeout: float) -> None:
        command = [sys.executable, "-m", "biteask.cli", "serve", "--dir", str(self.folder)]
        command += ["--port", str(self.port), "--host", self.host, *self.args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"}
        self.proc = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        ready = threading.Event()
        self.urls = []

        def read() -> None:
            assert self.proc is not None and self.proc.stdout is not None
            for line in self.proc.stdout:
                self.output.append(line)
                if line.startswith(READY_PREFIX):
                    self.urls.append(line.split(":", 1)[1].strip())
                if line.startswith("serving "):
                    ready.set()
            ready.set()

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(timeout) or self.proc.poll() is not None:
            raise RuntimeError(f"biteask serve did not start:\n{''.join(self.output)}")
        self._wait_listening(timeout)

    def _wait_listening(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with socket.socket() as probe:
                if probe.connect_ex((self.host, self.port)) == 0:
                    return
            time.sleep(0.05)
        raise RuntimeError(f"biteask serve is not listening on {self.port}")

    def api(self, **kwargs: object) -> httpx.Client:
        """A client on the server's base URL (close it, or use it in ``with``)."""
        return httpx.Client(base_url=self.base, timeout=30.0, **kwargs)  # type: ignore[arg-type]

    def stop(self) -> int:
        """End the server as Ctrl-C would; its exit code."""
        return self._end(signal.SIGINT)

    def kill(self) -> int:
        """End the server at once (SIGKILL); its exit code."""
        return self._end(signal.SIGKILL)

    def _end(self, how: signal.Signals) -> int:
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(how)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=30)

    def restart(self, timeout: float = 60.0) -> None:
        """Start the server again on the same folder and port (after stop or kill)."""
        self._launch(timeout)
