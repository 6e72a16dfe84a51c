"""OpenAIBackend against a real HTTP server on 127.0.0.1, with the real openai SDK as client."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from biteask.backends import batching
from biteask.backends.base import ActionRequests, Backend, DetectionRequests
from biteask.backends.cache import ResponseCache
from biteask.backends.openai import (
    BackendCapabilityError,
    OpenAIBackend,
    OpenAIBackendError,
    OpenAIConfig,
    _sdk,
    encode_image,
    price_of,
)
from biteask.errors import BiteaskInputError
from biteask.foods import FoodItem, PlateImage, default_catalog
from biteask.outputs import NO_TOKEN, Vocabulary
from openai_testkit import backend, make_png, stub


@pytest.fixture
def plate(tmp_path: Path) -> Path:
    return make_png(tmp_path / "plate.png")


def ids(n: int, purpose: str = "simulation") -> list[str]:
    return [f"{purpose}/{t}" for t in range(n)]


def test_n_samples_come_from_one_request_with_usage_and_cost(plate: Path) -> None:
    image = encode_image(plate)
    with stub({image.sha256: ["banana", "brownie"]}) as server:
        b = backend(server)
        result = b.detect(image, ids(4))
        body = server.state.requests[0]
        usage = [s.usage for s in result.samples.values()]
    assert len(server.state.requests) == 1
    assert body["n"] == 4 and body["logprobs"] is True and body["top_logprobs"] == 5
    assert body["messages"][-1]["content"][1]["image_url"]["url"].startswith(
        "data:image/png;base64,"
    )
    assert sorted(result.samples) == ids(4) and not result.skipped
    assert b.n_mode == "n" and b.meter.calls == 1 and b.meter.samples_fresh == 4
    for sample in result.samples.values():
        assert len(sample.outputs) == 2  # one ranked list per item on the plate
    # gpt-4o: $2.50 / M input, $10 / M output; each sample carries a quarter of the request.
    expected = (b.meter.prompt_tokens * 2.5 + b.meter.completion_tokens * 10.0) / 1e6
    assert b.meter.cost_usd == pytest.approx(expected)
    assert sum(u["cost_usd"] for u in usage) == pytest.approx(expected, abs=1e-7)
    assert usage[0]["prompt_tokens"] == pytest.approx(b.meter.prompt_tokens / 4)
    # The question's own bill (one decision's batch) is the whole request.
    assert (result.calls, result.prompt_tokens) == (1, b.meter.prompt_tokens)
    assert result.cost_usd == pytest.approx(expected, abs=1e-7)


def test_m2_asks_for_as_many_top_logprobs_as_actions(plate: Path) -> None:
    with stub() as server:
        b = backend(server)
        result = b.select(encode_image(plate), "spaghetti", ids(2))
        body = server.state.requests[0]
    assert body["top_logprobs"] == 3 and body["n"] == 2
    assert "Food item: spaghetti" in body["messages"][-1]["content"][0]["text"]
    for sample in result.samples.values():
        assert len(sample.outputs) == 1
        assert sample.outputs[0].top.token in {"skewer", "scoop", "twirl", "other"}


def test_429_then_success_is_retried_and_counted(plate: Path) -> None:
    with stub(faults=["429"]) as server:
        b = backend(server)
        result = b.detect(encode_image(plate), ids(2))
        assert len(server.state.requests) == 2
    assert len(result.samples) == 2 and b.meter.retries == 1 and b.meter.calls == 2


def test_500_once_is_retried_and_500_always_is_a_clear_error(plate: Path) -> None:
    with stub(faults=["500"]) as server:
        assert len(backend(server).detect(encode_image(plate), ids(1)).samples) == 1
    with stub(faults=["500"] * 5) as server:
        with pytest.raises(OpenAIBackendError) as info:
            backend(server, max_retries=2).detect(encode_image(plate), ids(1))
        assert len(server.state.requests) == 3
    assert "failed after 3 attempts; last: HTTP 500" in str(info.value)
    assert "model gpt-4o" in str(info.value)


def test_a_timeout_is_retried(plate: Path) -> None:
    with stub(faults=["timeout"], timeout_sleep=1.0) as server:
        b = backend(server, timeout=0.3)
        result = b.detect(encode_image(plate), ids(1))
    assert len(result.samples) == 1 and b.meter.retries == 1


def test_missing_logprobs_stop_at_the_first_call_with_the_fix(plate: Path) -> None:
    with stub(drop_logprobs=True) as server:
        with pytest.raises(BackendCapabilityError) as info:
            backend(server).detect(encode_image(plate), ids(3))
        assert len(server.state.requests) == 1  # the probe stops before more calls
    message = str(info.value)
    assert "without token logprobs" in message and "--max-logprobs" in message
    assert "--n-probs" in message and "Ollama" in message and "reasoning" in message
    assert isinstance(info.value, BiteaskInputError)


def test_a_server_refusing_logprobs_is_a_capability_error(plate: Path) -> None:
    with stub(reject_logprobs=True) as server, pytest.raises(BackendCapabilityError) as info:
        backend(server).detect(encode_image(plate), ids(1))
    assert "refuses logprobs" in str(info.value)
    assert "not supported with reasoning models" in str(info.value)


def test_fewer_top_logprobs_than_asked_fail_the_probe_then_skip(plate: Path) -> None:
    with stub(top_cap=3) as server, pytest.raises(BackendCapabilityError) as info:
        backend(server).detect(encode_image(plate), ids(1))
    assert "returns at most 3 top_logprobs per token, 5 were asked" in str(info.value)
    with stub() as server:
        b = backend(server)
        b.detect(encode_image(plate), ids(1))  # probe passes
        server.state.faults.append("short_top")
        result = b.detect(encode_image(plate), ["simulation/5", "simulation/6"])
    assert result.samples == {} and sorted(result.skipped) == ["simulation/5", "simulation/6"]
    assert b.meter.skipped["short_top_logprobs"] == 2


def test_n_refused_falls_back_to_concurrent_single_requests(plate: Path) -> None:
    with stub(refuse_n=True) as server:
        b = backend(server)
        result = b.detect(encode_image(plate), ids(5))
        ns = [r.get("n", 1) for r in server.state.requests]
    assert ns == [5, 1, 1, 1, 1, 1]
    assert b.n_mode == "single" and len(result.samples) == 5
    assert any("does not honour n > 1" in note for note in b.meter.notes)


def test_a_server_that_ignores_n_gets_the_rest_one_by_one(plate: Path) -> None:
    with stub(ignore_n=True) as server:
        b = backend(server)
        result = b.detect(encode_image(plate), ids(3))
        assert len(server.state.requests) == 3
    assert sorted(result.samples) == ids(3) and b.n_mode == "single"


def test_malformed_body_and_no_choices_are_retried_then_skipped(plate: Path) -> None:
    with stub(faults=["malformed", "no_choices"]) as server:
        b = backend(server)
        result = b.detect(encode_image(plate), ids(2))
    assert len(result.samples) == 2 and b.meter.retries == 2
    with stub(faults=["malformed"] * 3) as server:
        b = backend(server, max_retries=2)
        result = b.detect(encode_image(plate), ids(2))
    assert result.samples == {} and b.meter.skipped["malformed_body"] == 2
    assert "the body is not JSON" in result.skipped["simulation/0"]


def test_refusals_are_wrong_answers_counted_and_cached(plate: Path, tmp_path: Path) -> None:
    cache = ResponseCache(tmp_path / "c.sqlite")
    with stub() as server:
        b = backend(server, cache)
        b.detect(encode_image(plate), ids(1))
        server.state.faults.append("refusal")
        result = b.detect(encode_image(plate), ["simulation/1", "simulation/2"])
        calls = len(server.state.requests)
        again = backend(server, cache).detect(encode_image(plate), ["simulation/1", "simulation/2"])
        assert len(server.state.requests) == calls  # kept like any answer: never asked again
    assert not result.skipped and b.meter.failures["refusal"] == 2
    sample = result.samples["simulation/1"]
    # The refusal's first token: "I" 0.90 and "Sorry" 0.06 name no food (other 0.96),
    # "ban" 0.04 starts only banana.
    assert sample.failure == "refusal" and sample.text == "I'm sorry"
    assert [(c.token, c.confidence) for c in sample.outputs[0].candidates] == [
        ("other", 96.0),
        ("banana", 4.0),
    ]
    assert again.samples["simulation/1"].outputs == sample.outputs
    assert again.samples["simulation/1"].failure == "refusal"


@pytest.mark.parametrize(
    ("status", "hint"), [(401, "check the API key"), (404, "check --model and --base-url")]
)
def test_other_4xx_are_clear_errors_without_retry(plate: Path, status: int, hint: str) -> None:
    with stub(force_status=status) as server, pytest.raises(OpenAIBackendError) as info:
        backend(server).detect(encode_image(plate), ids(1))
    assert len(server.state.requests) == 1
    assert f"answered HTTP {status}: nope" in str(info.value) and hint in str(info.value)


def test_cache_makes_a_rerun_free_and_no_cache_asks_again(plate: Path, tmp_path: Path) -> None:
    path = tmp_path / "cache.sqlite"
    image = encode_image(plate)
    with stub() as server:
        first = backend(server, ResponseCache(path)).detect(image, ids(3))
        rerun = backend(server, ResponseCache(path))
        again = rerun.detect(image, ids(3))
        fresh = backend(server, ResponseCache(path, read=False))
        forced = fresh.detect(image, ids(3))
        assert len(server.state.requests) == 2
    assert rerun.meter.calls == 0 and rerun.meter.samples_cached == 3
    assert {k: s.outputs for k, s in again.samples.items()} == {
        k: s.outputs for k, s in first.samples.items()
    }
    assert fresh.meter.calls == 1 and not any(s.cached for s in forced.samples.values())
    assert len(ResponseCache(path)) == 3  # fresh answers replaced the old ones


def test_budget_stops_between_requests(plate: Path) -> None:
    with stub() as server:
        b = backend(server, max_calls=1, max_n=2)
        result = b.detect(encode_image(plate), ids(6))
    assert len(result.samples) == 2 and result.stopped is not None
    assert "--max-calls 1" in result.stopped


def test_backend_protocol_arrays(tmp_path: Path) -> None:
    catalog = default_catalog()
    paths = [make_png(tmp_path / f"{i}.png", color=(i * 40, 10, 10)) for i in range(2)]
    truth = {
        encode_image(paths[0]).sha256: ["banana", "brownie", "strawberry"],
        encode_image(paths[1]).sha256: ["oatmeal"],
    }
    items = (FoodItem("banana", "skewer"), FoodItem("brownie", "skewer"))
    images = [
        PlateImage(f"img{i}", "d", "calibration", items, items[0], p) for i, p in enumerate(paths)
    ]
    with stub(truth, p_wrong=0.0) as server:
        b = backend(server)
        assert isinstance(b, Backend)
        labels = Vocabulary(list(catalog.labels))
        arrays = batching.detect_foods(b, DetectionRequests(images, "simulation", 3), labels)
        assert arrays.token_ids.shape[:3] == (2, 3, 3)
        assert arrays.vocabulary.token(int(arrays.top_ids[0, 0, 0])) == "banana"
        # Image 1 has one item: detection slots 1 and 2 are unused.
        assert (arrays.token_ids[1, :, 1:] == NO_TOKEN).all()
        assert np.isnan(arrays.confidences[1, :, 1:]).all()
        before = len(server.state.requests)
        actions = Vocabulary(list(catalog.actions))
        req = ActionRequests(
            images,
            np.array([0, 0, 0, 1]),
            np.array([0, 0, 0, 0]),
            np.array([labels.id("banana")] * 4),
            np.array([0, 1, 2, 0]),
            labels,
            "simulation",
        )
        out = batching.select_actions(b, req, actions)
        m2_requests = server.state.requests[before:]
    assert out.token_ids.shape[0] == 4
    # One request per (image, label): image 0's three trials share one with n=3.
    assert sorted(r.get("n", 1) for r in m2_requests) == [1, 3]
    assert {actions.token(int(i)) for i in out.top_ids} <= {"skewer", "scoop", "twirl", "other"}


def test_missing_sdk_key_and_unknown_price(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "openai", None)
    with pytest.raises(BiteaskInputError) as info:
        _sdk()
    assert "pip install 'biteask[openai]'" in str(info.value)
    monkeypatch.delitem(sys.modules, "openai")
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(BiteaskInputError) as info:
        OpenAIBackend(OpenAIConfig(), default_catalog())
    assert "OPENAI_API_KEY" in str(info.value)
    local = OpenAIBackend(
        OpenAIConfig(model="qwen2.5-vl", base_url="http://127.0.0.1:9/v1"), default_catalog()
    )
    assert local.meter.notes == ["no price known for model 'qwen2.5-vl': its cost is counted as 0"]


def test_price_table_prefixes() -> None:
    from biteask.backends.openai import DEFAULT_PRICES

    assert price_of("gpt-4o-2024-08-06", DEFAULT_PRICES) == (2.50, 10.00)
    assert price_of("gpt-4o-mini-2024-07-18", DEFAULT_PRICES) == (0.15, 0.60)
    assert price_of("gpt-4o-2024-05-13", DEFAULT_PRICES) == (5.00, 15.00)
    assert price_of("llava", DEFAULT_PRICES) is None
    with pytest.raises(BiteaskInputError):
        OpenAIConfig(top_logprobs_m1=21)
