"""``biteask serve`` listens before it prints: a busy port prints no URL; ``0.0.0.0`` prints
URLs a tablet can open (never ``http://0.0.0.0:…``); ``/`` leads to the meal."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

pytest.importorskip("fastapi")

from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

ALWAYS = ("--rule-m1", "always", "--rule-m2", "always")


@pytest.fixture(scope="module")
def exposed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    server = ServeProcess.start(tmp_path_factory.mktemp("exposed"), *ALWAYS, host="0.0.0.0")
    yield server
    server.stop()


def test_a_busy_port_is_one_clear_line_and_no_url(tmp_path: Path) -> None:
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen(1)
        port = other.getsockname()[1]
        command = [sys.executable, "-m", "biteask.cli", "serve", "--dir", str(tmp_path)]
        done = subprocess.run(
            [*command, "--port", str(port)], capture_output=True, text=True, timeout=120
        )
    output = done.stdout + done.stderr
    assert done.returncode == 2, output
    assert f"--port: port {port} on 127.0.0.1 is in use" in output
    # Nothing a person could open: the URL would be the other server's.
    assert "http://" not in output and "person's page" not in output


def test_every_printed_url_of_0000_opens_the_meal(exposed: ServeProcess) -> None:
    printed = re.findall(r"https?://\S+", "".join(exposed.output))
    assert printed and not any("0.0.0.0" in url for url in printed)
    assert f"http://127.0.0.1:{exposed.port}/s/meal-1?token=" in exposed.urls[-1]
    assert exposed.output[-1].startswith("serving ")
    for url in exposed.urls:
        # Each opens here (the server listens on every address): token → cookie → page.
        with httpx.Client(timeout=30.0, follow_redirects=True) as client:
            page = client.get(url)
        assert page.status_code == 200, url
        assert 'id="screen"' in page.text


def test_the_lan_address_is_printed_when_the_machine_has_one(exposed: ServeProcess) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.1", 9))  # nothing is sent: the route's own address
        except OSError:
            pytest.skip("this machine has no route off loopback")
        outside = str(probe.getsockname()[0])
    if outside.startswith("127."):
        pytest.skip("this machine has no address off loopback")
    assert exposed.urls[0].startswith(f"http://{outside}:{exposed.port}/s/meal-1?token=")


def test_the_root_leads_to_the_meal_with_the_token_rules(exposed: ServeProcess) -> None:
    token = re.findall(r"token=([A-Za-z0-9_-]+)", exposed.urls[-1])[0]
    base = f"http://127.0.0.1:{exposed.port}"
    with httpx.Client(base_url=base, timeout=30.0) as client:
        # Without the token: refused, as every route is.
        assert client.get("/").status_code == 401
        # With it: the token becomes a cookie at "/", and "/" leads to the meal.
        first = client.get(f"/?token={token}")
        assert first.status_code == 303 and first.headers["location"] == f"{base}/"
        second = client.get("/")
        assert second.status_code == 303 and second.headers["location"] == "/s/meal-1"
        assert client.get("/s/meal-1").status_code == 200


def test_the_root_of_a_loopback_server_redirects_to_its_meal(tmp_path: Path) -> None:
    server = ServeProcess.start(tmp_path, *ALWAYS)
    try:
        with server.api() as client:
            root = client.get("/")
            assert root.status_code == 303 and root.headers["location"] == "/s/meal-1"
            # A second meal, opened later and not ended, is the one "/" leads to.
            csrf = {"X-CSRF-Token": client.get("/api/csrf").json()["csrf"]}
            assert client.post("/api/sessions", json={}, headers=csrf).status_code == 201
            assert client.get("/").headers["location"] == "/s/meal-2"
    finally:
        server.stop()
    # A server with no meal at all: "/" says so (not a bare JSON 404).
    empty = ServeProcess.start(tmp_path / "none", "--no-new", *ALWAYS)
    try:
        with empty.api() as client:
            none = client.get("/", headers={"Accept": "text/html"})
        assert none.status_code == 404 and "no meal is being served" in none.text
    finally:
        empty.stop()
