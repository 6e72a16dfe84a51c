"""Wait for roslibpy's connection without the race in ``Ros.run``.

``roslibpy.Ros.run(timeout)`` starts the transport's event loop and waits for
the connection through ``factory.on_ready``. With the twisted transport,
roslibpy's default on CPython, ``AutobahnRosBridgeClientFactory.on_ready``
(``roslibpy/comm/comm_autobahn.py``, roslibpy 2.1.0) looks at ``_proto`` and then
registers for the next "ready" in two steps on the caller's thread, while the
reactor's thread may finish the connection in between: that "ready" then goes
to no one, and ``run`` waits out its whole timeout though the link is up (the
asyncio transport takes a lock around the same two steps). The likely cause of
one failure in the suite on a loaded machine: a loopback rosbridge, the whole
30 s waited, "Failed to connect to ROS".

:func:`run_until_connected` listens for "ready" *before* it looks: a
connection made after the listener is in place reaches it, and one made
before has set ``_proto``, which ``on_ready`` then sees at once.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any


def run_until_connected(ros: Any, timeout: float) -> None:
    """Start ``ros``'s event loop (``factory.manager.run()``); return once it is connected.

    Raises :class:`TimeoutError` naming ``timeout`` when no connection is ready by then.
    """
    ready = threading.Event()

    def connected(*_: object) -> None:
        ready.set()

    ros.on("ready", connected)  # first: from here on no connection can pass unseen
    try:
        ros.factory.manager.run()
        # One made before the listener: seen at once. (A function of its own: roslibpy keys
        # listeners by function, and a one-shot one under ``connected`` would replace it.)
        ros.factory.on_ready(lambda *_: ready.set())
        if not ready.wait(timeout):
            raise TimeoutError(f"no connection within {timeout:g} s")
    finally:
        with contextlib.suppress(KeyError):  # roslibpy's off raises for a listener gone
            ros.off("ready", connected)
