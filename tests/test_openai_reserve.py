"""What a request reserves for its images before it is sent: never less than the model's
published rule counts (biteask/data/image_tokens.toml), so that a run killed with
requests in flight does not count less than the server."""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.backends.openai import encode_image
from biteask.backends.openai.reserve import (
    IMAGE_RULES,
    image_rule_of,
    image_token_bound,
    parse_image_rules,
    prompt_token_bound,
    published_image_tokens,
)
from biteask.errors import BiteaskInputError
from biteask.record import RecordState, companion
from openai_testkit import make_png, start_recorder, stub, truth_of, write_manifest

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out


def test_the_published_rules_give_openais_worked_examples() -> None:
    gpt_4o, mini = IMAGE_RULES["gpt-4o"], IMAGE_RULES["gpt-4o-mini"]
    # OpenAI's examples: 1024² → 768² → 4 tiles; 2048 × 4096 → 768 × 1536 → 6 tiles.
    assert published_image_tokens(1024, 1024, gpt_4o) == 85 + 170 * 4 == 765
    assert published_image_tokens(2048, 4096, gpt_4o) == 85 + 170 * 6 == 1105
    assert published_image_tokens(4096, 8192, gpt_4o, detail="low") == 85
    # A 528 px FLAIR plate is four 512 px tiles (528 > 512 on both sides).
    assert published_image_tokens(528, 528, mini) == 2833 + 5667 * 4 == 25_501
    assert published_image_tokens(512, 512, mini) == 2833 + 5667
    assert published_image_tokens(528, 528, mini, detail="low") == 2833
    # Patch models: 32 px patches, at most 1536, times the multiplier.
    assert published_image_tokens(1024, 1024, IMAGE_RULES["gpt-4.1-mini"]) == 1659  # 1024 × 1.62
    assert published_image_tokens(4000, 4000, IMAGE_RULES["gpt-4.1-nano"]) == 3779  # 1536 × 2.46


def test_a_snapshot_takes_the_rule_of_its_longest_prefix() -> None:
    assert image_rule_of("gpt-4o-mini-2024-07-18") == IMAGE_RULES["gpt-4o-mini"]
    assert image_rule_of("gpt-4o-2024-08-06") == IMAGE_RULES["gpt-4o"]
    assert image_rule_of("qwen2-vl") is None


def test_a_528_px_plate_reserves_what_gpt_4o_mini_counts(tmp_path: Path) -> None:
    url = encode_image(make_png(tmp_path / "plate.png", size=(528, 528))).url
    assert image_token_bound(url, image_rule_of("gpt-4o-mini")) == 25_501
    # gpt-4o's rule counts 765; the pixel bound (528² / 28 = 9 957) is the larger.
    assert image_token_bound(url, image_rule_of("gpt-4o")) == 9_957
    assert image_token_bound(url) == 9_957  # a server without a published rule
    messages = [{"role": "user", "content": [{"type": "image_url", "image_url": {"url": url}}]}]
    assert prompt_token_bound(messages, "gpt-4o-mini-2024-07-18") == 16 + 25_501
    image = {"type": "image_url", "image_url": {"url": url, "detail": "low"}}
    low = [{"role": "user", "content": [image]}]
    assert prompt_token_bound(low, "gpt-4o-mini") == 16 + 9_957  # 2833, below the pixel bound


def test_a_killed_gpt_4o_mini_run_has_saved_the_image_rule(tmp_path: Path) -> None:
    # One 528 px plate; the answer is slow, so the recorder is killed with it in flight.
    make_png(tmp_path / "images" / "1.png", size=(528, 528))
    entries = [{"file": "images/1.png", "dish": "dessert", "items": {"banana": "skewer"}}]
    plates = write_manifest(tmp_path / "manifest.json", entries)
    out = tmp_path / "rec.jsonl"
    with stub(truth_of(plates), latency=3.0) as srv:
        options = ("--model", "gpt-4o-mini", "--max-n", "1", "--concurrency", "1")
        recorder = start_recorder(plates, out, srv.base_url, *options, "-T", "1")
        recorder.wait_until(lambda: len(srv.state.requests) >= 1)
        recorder.kill()
    assert len(srv.state.requests) == 1
    state = RecordState.load(companion(out, ".state.json"))
    assert state is not None and state.spent.calls == 1
    # Saved before it was sent: the prompt's text plus 25 501 for the image, at the least.
    assert state.spent.prompt_tokens >= 25_501


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('schema = "x"\n', 'field `schema`: expected `schema = "biteask.image-tokens/1"`'),
        (
            'schema = "biteask.image-tokens/1"\n[models.m]\nrule = "tiles"\nbase = 85\n',
            "field `models.m.tile`: a `tiles` rule needs `tile` > 0",
        ),
        (
            'schema = "biteask.image-tokens/1"\n[models.m]\nrule = "dots"\n',
            "field `models.m.rule`",
        ),
    ],
)
def test_bad_rule_tables_name_the_field(text: str, problem: str) -> None:
    with pytest.raises(BiteaskInputError) as info:
        parse_image_rules(text, "image_tokens.toml")
    assert problem in info.value.problem, info.value.problem
