"""A meal whose plate images come from the robot's camera topic (``--camera``), through a
loopback rosbridge server that publishes JPEG frames, with the OpenAI-compatible backend on
the local chat-completions stub server.

Each bite's image event carries the SHA-256 of a frame the server published and names the
frame saved next to the log; a session killed (SIGKILL) after bite 1's frame is logged
resumes on that saved frame; a camera that sends nothing ends the command with exit 2.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.log import Event, SessionLog
from camera_frames import TOPIC, jpeg_frame
from live_testkit import ALWAYS, question_ids
from openai_testkit import stub
from rosbridge_server import FORK_TOPIC, RosbridgeLoopback

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

TIMEOUT = 60.0


@pytest.fixture
def robot() -> Iterator[RosbridgeLoopback]:
    with RosbridgeLoopback() as loopback:
        loopback.speak_ada_feeding()  # masks named food_id_N, as ada_feeding names them
        yield loopback


def _args(db: Path, port: int) -> list[str]:
    robot = ["--robot", f"rosbridge:127.0.0.1:{port}"]
    backend = ["--backend", "openai:test-model"]
    return ["session", "--camera", *robot, *backend, "--db", str(db), *ALWAYS]


def _images(db: Path) -> list[Event]:
    with SessionLog.open(db) as log:
        return log.events("image")


def _check_frames(images: list[Event], robot: RosbridgeLoopback, db: Path) -> None:
    """Each image event: a frame the server published, saved next to the log, that hash."""
    published = {hashlib.sha256(data).hexdigest() for topic, data in robot.published}
    for number, event in enumerate(images, start=1):
        path = Path(event.data["path"])
        assert event.key == f"bite-{number}/image"
        assert path == db.parent / "meal.db.frames" / f"bite-{number}.jpg"
        assert hashlib.sha256(path.read_bytes()).hexdigest() == event.data["sha256"]
        assert event.data["sha256"] in published
    assert len({e.data["sha256"] for e in images}) == len(images)  # a fresh frame per bite


def test_a_meal_on_camera_frames_goes_on_until_the_person_says_done(
    tmp_path: Path, robot: RosbridgeLoopback, monkeypatch: pytest.MonkeyPatch
) -> None:
    robot.stream(TOPIC, jpeg_frame)
    db = tmp_path / "meal.db"
    with stub() as server:
        monkeypatch.setenv("OPENAI_BASE_URL", server.base_url)
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        # Two bites (food, action, "Did I get it?"), then "done" at bite 3's first question.
        result = CliRunner().invoke(app, _args(db, robot.port), input="1\n" * 6 + "d\n")
    assert result.exit_code == 0, result.output
    images = _images(db)
    assert len(images) == 3
    _check_frames(images, robot, db)
    with SessionLog.open(db) as log:
        end = log.find("end")
        start = log.find("start")
        commands = log.events("robot_command")
    assert end is not None and end.data["reason"] == "done"
    assert start is not None and start.data["bites"] is None  # no fixed number of bites
    assert len(commands) == 2
    # The camera, and the food-on-fork detection the shipped mapping reads after each bite.
    camera = [s for s in robot.ops("subscribe") if s["topic"] != FORK_TOPIC]
    (subscribe,) = camera
    assert subscribe["topic"] == TOPIC


def _start(db: Path, port: int, base_url: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENAI_BASE_URL": base_url}
    env.pop("OPENAI_API_KEY", None)
    return subprocess.Popen(
        [sys.executable, "-m", "biteask.cli", *_args(db, port)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_session_killed_after_its_frame_resumes_on_the_saved_frame(
    tmp_path: Path, robot: RosbridgeLoopback, monkeypatch: pytest.MonkeyPatch
) -> None:
    robot.stream(TOPIC, jpeg_frame)
    db = tmp_path / "meal.db"
    with stub() as server:
        proc = _start(db, robot.port, server.base_url)
        try:
            assert question_ids(proc).get(timeout=TIMEOUT) == "bite-1/t-1/m1"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=TIMEOUT)
        (before,) = _images(db)
        saved = Path(before.data["path"]).read_bytes()
        monkeypatch.setenv("OPENAI_BASE_URL", server.base_url)
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        args = [*_args(db, robot.port), "--resume"]
        # Bite 1 goes on at its first question; then "done" at bite 2's.
        result = CliRunner().invoke(app, args, input="1\n1\n1\nd\n")
    assert result.exit_code == 0, result.output
    first, second = _images(db)
    # Bite 1's image is the one logged before the kill, its frame unchanged on disk.
    assert (first.seq, first.data) == (before.seq, before.data)
    assert Path(first.data["path"]).read_bytes() == saved
    _check_frames([first, second], robot, db)
    with SessionLog.open(db) as log:
        end = log.find("end")
        m1 = log.events("model")
    assert end is not None and end.data["reason"] == "done"
    # m1's answers for bite 1 came from the log, not from a new frame.
    assert [e.key for e in m1].count("bite-1/t-1/m1/model") == 1


def test_a_camera_that_sends_nothing_exits_2_with_a_clear_error(
    tmp_path: Path, robot: RosbridgeLoopback, monkeypatch: pytest.MonkeyPatch
) -> None:
    db = tmp_path / "meal.db"
    with stub() as server:
        monkeypatch.setenv("OPENAI_BASE_URL", server.base_url)
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        result = CliRunner().invoke(app, _args(db, robot.port), input="")
    assert result.exit_code == 2, result.output
    assert f"no frame on {TOPIC} within 5 s" in result.output
    assert "Traceback" not in result.output
    assert _images(db) == []
    assert robot.ops("subscribe")
