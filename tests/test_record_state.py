"""The state file of a recording (``OUT.state.json``) is one pydantic model; errors name fields."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from biteask.backends.openai import Spend
from biteask.errors import BiteaskInputError
from biteask.record import RecordState

SPENT: dict[str, object] = {
    "calls": 3,
    "prompt_tokens": 120,
    "completion_tokens": 30,
    "cost_usd": 0.0006,
}
GOOD: dict[str, object] = {
    "schema": "biteask.record-state/1",
    "settings": {"model": "gpt-4o"},
    "spent": SPENT,
}


def test_a_saved_state_loads_back(tmp_path: Path) -> None:
    path = tmp_path / "rec.jsonl.state.json"
    RecordState(path, {"model": "gpt-4o"}, Spend(3, 120, 30, 0.0006)).save()
    state = RecordState.load(path)
    assert state is not None and state.settings == {"model": "gpt-4o"}
    assert state.spent == Spend(3, 120, 30, 0.0006)
    assert json.loads(path.read_text()) == GOOD


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ({"schema": "other/1"}, "is not a state file of biteask record"),
        ({"spent": None}, "field `spent`: Input should be a valid dictionary"),
        ({"spent": {**SPENT, "calls": -1}}, "field `spent.calls`: Input should be greater"),
        ({"spent": {"calls": 1}}, "field `spent.prompt_tokens`: Field required"),
        ({"settings": [1]}, "field `settings`: Input should be a valid dictionary"),
        ({"extra": 1}, "field `extra`: Extra inputs are not permitted"),
    ],
)
def test_a_bad_state_file_names_the_field(
    tmp_path: Path, change: dict[str, object], problem: str
) -> None:
    path = tmp_path / "rec.jsonl.state.json"
    path.write_text(json.dumps({**GOOD, **change}))
    with pytest.raises(BiteaskInputError) as info:
        RecordState.load(path)
    assert info.value.where == str(path) and problem in info.value.problem, info.value.problem
