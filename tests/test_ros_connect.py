"""Waiting for rosbridge: roslibpy's ``Ros.run`` can miss a connection; ours cannot.

A fake factory (:class:`RacyFactory`) does what roslibpy's twisted factory
does (``AutobahnRosBridgeClientFactory``: listeners keyed by function,
``on_ready`` that looks at ``_proto`` and then registers a one-shot listener),
except that the connection is finished exactly between the look and the
registration, as the reactor's thread sometimes does on a loaded machine.
roslibpy's own ``Ros.run``, run on it, waits out its timeout; ours returns.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest

from biteask.robot.ros_connect import run_until_connected

roslibpy = pytest.importorskip("roslibpy")

Listener = Callable[..., object]


class Manager:
    def __init__(self) -> None:
        self.runs = 0

    def run(self) -> None:
        self.runs += 1


class RacyFactory:
    """roslibpy's factory, with the connection made between ``on_ready``'s two steps."""

    def __init__(self, *, connected: bool = False, connects: bool = True) -> None:
        self._proto: object | None = object() if connected else None
        self.connects = connects
        self.manager = Manager()
        self.listeners: dict[Listener, Listener] = {}

    def on(self, event: str, f: Listener) -> None:
        assert event == "ready"
        self.listeners[f] = f

    def off(self, event: str, f: Listener) -> None:
        self.listeners.pop(f)

    def once(self, event: str, f: Listener) -> None:
        def g(*args: Any) -> object:
            self.listeners.pop(f)
            return f(*args)

        self.listeners[f] = g

    def on_ready(self, callback: Listener) -> None:
        if self._proto is not None:
            callback(self._proto)
            return
        if self.connects:
            self._ready()  # the reactor's thread finishes the connection just now
        self.once("ready", callback)

    def _ready(self) -> None:
        self._proto = object()
        for listener in list(self.listeners.values()):
            listener(self._proto)


def persistent(factory: RacyFactory) -> list[Listener]:
    """The listeners registered with ``on`` (a one-shot one is held under a wrapper)."""
    return [f for f, g in factory.listeners.items() if f is g]


class FakeRos:
    """What :func:`run_until_connected` and ``Ros.run`` use of ``roslibpy.Ros``."""

    def __init__(self, factory: RacyFactory) -> None:
        self.factory = factory

    def on(self, event: str, f: Listener) -> None:
        self.factory.on(event, f)

    def off(self, event: str, f: Listener) -> None:
        self.factory.off(event, f)


def test_roslibpys_own_run_misses_a_connection_made_inside_on_ready() -> None:
    ros = FakeRos(RacyFactory())
    started = time.monotonic()
    with pytest.raises(roslibpy.core.RosTimeoutError):
        roslibpy.Ros.run(ros, timeout=0.3)
    assert time.monotonic() - started >= 0.3  # it waited it all out
    assert ros.factory._proto is not None  # though the connection was made


def test_run_until_connected_sees_it_and_leaves_no_listener() -> None:
    ros = FakeRos(RacyFactory())
    started = time.monotonic()
    run_until_connected(ros, timeout=5.0)
    assert time.monotonic() - started < 1.0
    assert ros.factory.manager.runs == 1
    assert not persistent(ros.factory)  # ours is gone (roslibpy's one-shot, late, stays)


def test_a_connection_made_before_is_seen_at_once() -> None:
    ros = FakeRos(RacyFactory(connected=True))
    run_until_connected(ros, timeout=5.0)
    assert ros.factory.listeners == {}


def test_no_connection_is_a_timeout_naming_its_seconds() -> None:
    ros = FakeRos(RacyFactory(connects=False))
    with pytest.raises(TimeoutError, match=r"no connection within 0\.2 s"):
        run_until_connected(ros, timeout=0.2)
    # The one-shot listener stays for a later connection; ours is gone.
    assert len(ros.factory.listeners) == 1 and not persistent(ros.factory)
