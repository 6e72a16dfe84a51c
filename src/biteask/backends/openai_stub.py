"""Moved: the local chat-completions test server is ``tests/chat_server.py``.

It is a development tool, not part of the runtime package. This shim keeps
the old import path working for the tests that still use it, in a source
checkout only (an installed wheel has no ``tests/``); delete it once they
import ``chat_server`` directly.
"""

from __future__ import annotations

import sys
from pathlib import Path

# src/biteask/backends/openai_stub.py -> the checkout's tests/ folder.
_TESTS = Path(__file__).resolve().parents[3] / "tests"
if (_TESTS / "chat_server.py").is_file() and str(_TESTS) not in sys.path:
    sys.path.append(str(_TESTS))

from chat_server import (  # noqa: E402
    FAILURES,
    STYLES,
    PlateResponder,
    ScriptedResponder,
    StubChoice,
    StubServer,
    StubState,
    is_m2_request,
    last_image_sha256,
    scripted_choice,
)

__all__ = [
    "FAILURES",
    "STYLES",
    "PlateResponder",
    "ScriptedResponder",
    "StubChoice",
    "StubServer",
    "StubState",
    "is_m2_request",
    "last_image_sha256",
    "scripted_choice",
]
