"""The request body and its cache key come from one function: the key is what is sent.

A sample's key is ``cache_key({"request": sha256(body without n), "sample": id})``,
where the body is the JSON the server received (sorted keys, no spaces).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from biteask.backends.base import Query
from biteask.backends.cache import cache_key
from biteask.backends.openai import requests as openai_requests
from biteask.backends.openai.requests import ChatRequest, body_digest, prepare
from biteask.foods import FoodItem, PlateImage, default_catalog
from biteask.spec import M1, M2
from openai_testkit import backend, fast_config, make_png, stub

ITEMS = (FoodItem("banana", "skewer"), FoodItem("brownie", "skewer"))


@pytest.fixture
def plate(tmp_path: Path) -> PlateImage:
    path = make_png(tmp_path / "plate.png")
    return PlateImage("dessert/1.png", "dessert", "calibration", ITEMS, ITEMS[0], path)


def received_key(body: dict[str, Any], sample: str) -> str:
    """The key a sample of ``body`` (as the server received it) must have."""
    sent = {k: v for k, v in body.items() if k != "n"}
    text = json.dumps(sent, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return cache_key({"request": hashlib.sha256(text.encode()).hexdigest(), "sample": sample})


def test_the_key_is_the_hash_of_the_body_the_server_received(plate: PlateImage) -> None:
    with stub() as server:
        b = backend(server)
        m1 = Query(plate, M1, "simulation", (0, 1, 2))
        m2 = Query(plate, M2, "calibration", (0,), upstream="banana")
        b.ask(m1)
        b.ask(m2)
        first, second = server.state.requests
    assert first["n"] == 3 and "n" not in second
    for trial in (0, 1, 2):
        assert b.cache_key(m1, trial) == received_key(first, f"simulation/{trial}")
    assert b.cache_key(m2, 0) == received_key(second, "calibration/0")
    # m1 and m2 of the same image, and two trials of one question, never share a key.
    assert len({b.cache_key(m1, 0), b.cache_key(m1, 1), b.cache_key(m2, 0)}) == 3


@pytest.mark.parametrize(
    "change",
    [
        {"temperature": 0.7},
        {"max_tokens_m1": 61},
        {"top_logprobs_m1": 6},
        {"model": "gpt-4o-mini"},
        {"max_image_side": 32},  # the image is re-encoded smaller: other bytes are sent
    ],
)
def test_changing_any_setting_of_the_request_changes_the_key(
    plate: PlateImage, change: dict[str, Any]
) -> None:
    query = Query(plate, M1, "simulation", (0,))
    with stub() as server:
        before = backend(server).cache_key(query, 0)
        after = backend(server, **change).cache_key(query, 0)
    assert before != after


def test_a_parameter_added_to_the_request_is_in_the_key_and_in_the_body(
    plate: PlateImage, monkeypatch: pytest.MonkeyPatch
) -> None:
    query = Query(plate, M1, "simulation", (0,))
    with stub() as server:
        before = backend(server).cache_key(query, 0)
        plain = openai_requests.sampling_params

        def with_seed(config: Any, request: ChatRequest) -> dict[str, Any]:
            return {**plain(config, request), "seed": 7}

        # Someone adds a sampling parameter: no other line has to know for the key to change.
        monkeypatch.setattr(openai_requests, "sampling_params", with_seed)
        b = backend(server)
        after = b.cache_key(query, 0)
        b.ask(query)
        (body,) = server.state.requests
    assert body["seed"] == 7
    assert after != before and after == received_key(body, "simulation/0")


def test_prepare_leaves_n_out_of_the_digest_only() -> None:
    request = ChatRequest(M1, [{"role": "user", "content": "hi"}], 5, 60)
    prepared = prepare(fast_config("http://127.0.0.1:9/v1"), request)
    assert prepared.body_for(1) == dict(prepared.body) and prepared.body_for(4)["n"] == 4
    assert body_digest(prepared.body_for(4)) == body_digest(prepared.body) == prepared.digest
    assert prepared.body == {
        "model": "gpt-4o",
        "messages": [{"role": "user", "content": "hi"}],
        "temperature": 1.0,
        "max_tokens": 60,
        "logprobs": True,
        "top_logprobs": 5,
    }


def test_ask_gives_one_answer_per_trial_with_usage_and_problems(plate: PlateImage) -> None:
    catalog = default_catalog()
    with stub() as server:
        b = backend(server)
        b.ask(Query(plate, M1, "simulation", (0,)))  # the probe passes
        server.state.faults.append("no_logprobs")
        broken = b.ask(Query(plate, M1, "simulation", (1, 2)))
        fine = b.ask(Query(plate, M2, "simulation", (0, 1), upstream="banana"))
        server.state.faults.append("refusal")
        refused = b.ask(Query(plate, M2, "simulation", (5,), upstream="banana"))
    assert [a.outputs for a in broken] == [(), ()]
    assert all(a.problem is not None and a.problem.startswith("no_logprobs") for a in broken)
    for answer in fine:
        assert answer.problem is None and len(answer.outputs) == 1
        assert answer.outputs[0].top.token in {*catalog.actions, "other"}
        assert answer.usage is not None and answer.usage["cached"] == 0.0
        assert answer.usage["prompt_tokens"] > 0
    # A refusal is an answer (top token other), not a problem: "I" 0.90 + "Sorry" 0.06.
    (answer,) = refused
    assert answer.problem is None and answer.outputs[0].top.token == "other"
    assert answer.outputs[0].top.confidence == 96.0
