"""The state file of a recording (settings and spend) and the check before a resume."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from biteask.backends.openai import Spend
from biteask.errors import BiteaskInputError
from biteask.io.jsonl import validate
from biteask.paths import write_durably
from biteask.record.lines import RecordedSample
from biteask.record.manifest import Manifest, read_json

#: Schema of the state file that goes with a recording.
RECORD_STATE_SCHEMA = "biteask.record-state/1"

#: Settings that must not change within one recording, and how to name them.
SETTING_NAMES: dict[str, str] = {
    "backend": "the backend",
    "model": "--model",
    "temperature": "--temperature",
    "top_logprobs_m1": "--top-logprobs-m1",
    "top_logprobs_m2": "--top-logprobs-m2",
    "max_tokens_m1": "max_tokens of m1",
    "max_tokens_m2": "max_tokens of m2",
    "max_image_side": "--max-image-side",
    "max_image_bytes": "the image byte cap",
    "prompt_sha256_m1": "the m1 prompt (instructions, vocabulary from --foods, --examples)",
    "prompt_sha256_m2": "the m2 prompt (instructions, action space, --examples)",
    "context_items": "--keep-context-items/--drop-context-items",
}


class SpentFields(BaseModel):
    """What the recording has cost so far (``spent`` of the state file)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    calls: int = Field(ge=0)
    prompt_tokens: int = Field(ge=0)
    completion_tokens: int = Field(ge=0)
    cost_usd: float = Field(ge=0, allow_inf_nan=False)


class StateFile(BaseModel):
    """The state file, ``OUT.state.json`` (schema ``biteask.record-state/1``)."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)
    schema_name: str = Field(alias="schema")
    settings: dict[str, Any]
    spent: SpentFields


class RecordState:
    """The state file of a recording (``OUT.state.json``): its settings and what it cost.

    It is rewritten whole (a new file renamed over the old one) before every
    request is sent (with the most it can cost reserved) and after every
    answer (with its own usage instead), so that a run killed at any moment
    leaves no less than the spend of every request it sent, and a resumed run
    holds ``--max-calls``/``--max-cost`` to the whole recording, not to itself.
    """

    def __init__(self, path: Path, settings: dict[str, Any], spent: Spend) -> None:
        self.path = path
        self.settings = settings
        self.spent = spent

    @classmethod
    def load(cls, path: Path) -> RecordState | None:
        """The state at ``path``, or ``None`` when there is none."""
        if not path.exists():
            return None
        raw = read_json(path, "the recording's state file", "a state file (JSON)")
        where = str(path)
        if not isinstance(raw, dict) or raw.get("schema") != RECORD_STATE_SCHEMA:
            raise BiteaskInputError(
                where, f"is not a state file of biteask record (schema {RECORD_STATE_SCHEMA})"
            )
        state = validate(StateFile, raw, where)
        settings = state.settings
        spend = Spend(
            state.spent.calls,
            state.spent.prompt_tokens,
            state.spent.completion_tokens,
            state.spent.cost_usd,
        )
        return cls(path, settings, spend)

    def save(self, spent: Spend | None = None) -> None:
        """Write the state (with ``spent``, when given) atomically."""
        if spent is not None:
            self.spent = spent
        body = {
            "schema": RECORD_STATE_SCHEMA,
            "settings": self.settings,
            "spent": {
                "calls": self.spent.calls,
                "prompt_tokens": self.spent.prompt_tokens,
                "completion_tokens": self.spent.completion_tokens,
                "cost_usd": round(self.spent.cost_usd, 8),
            },
        }
        text = json.dumps(body, indent=1, sort_keys=True) + "\n"
        write_durably(self.path, text.encode("utf-8"))


def check_resume(
    recording: Path,
    recorded: dict[str, Any] | None,
    now: dict[str, Any],
    samples: Sequence[RecordedSample],
    manifest: Manifest,
) -> None:
    """Refuse to resume a recording whose answers were asked another way.

    ``recorded`` holds the settings of the state file (``None`` for an older
    recording without one); the lines themselves say which prompt, model and
    split each sample had, so those are checked even then. Raises
    :class:`~biteask.errors.BiteaskInputError` listing every difference.
    """
    if not samples:
        return  # nothing recorded yet: nothing to mix with
    _check_model(recording, now, samples[0])
    changes: list[str] = []
    for key, name in SETTING_NAMES.items():
        if recorded is not None and key in recorded and recorded[key] != now.get(key):
            changes.append(
                f"{name}: {_shown(key, recorded[key])} then, {_shown(key, now[key])} now"
            )
    prompts = {"m1": now["prompt_sha256_m1"], "m2": now["prompt_sha256_m2"]}
    for sample in samples:
        if sample.prompt_sha256 and sample.prompt_sha256 != prompts[sample.module]:
            name = SETTING_NAMES[f"prompt_sha256_{sample.module}"]
            change = f"{name}: changed since the recorded lines were asked"
            if not any(c.startswith(name) for c in changes):
                changes.append(change)
    recorded_split: dict[str, str] = {}
    for sample in samples:
        recorded_split.setdefault(sample.dish, sample.split)
    for image in manifest.images:
        then = recorded_split.get(image.dish)
        if then is not None and then != image.split:
            change = (
                f"the split of dish {image.dish!r}: {then} then, {image.split} now "
                "(--test-dish, or the manifest's `split`)"
            )
            if change not in changes:
                changes.append(change)
    if changes:
        raise BiteaskInputError(
            str(recording),
            "was recorded with other settings, and resuming would mix answers asked two ways "
            "in one recording: "
            + "; ".join(changes)
            + ". Rerun with the recorded settings, or record into another file (--out).",
        )


def _check_model(recording: Path, now: dict[str, Any], first: RecordedSample) -> None:
    """The lines' model is the one asked now; checked before any state is written.

    Without a state file the settings check has nothing to compare, and a
    wrong ``--model`` caught later (by the recorder) would already have
    written its state, so that the right ``--model`` would be refused next.
    """
    if (first.backend, first.model) != (now.get("backend"), now.get("model")):
        raise BiteaskInputError(
            str(recording),
            f"was recorded with {first.backend} model {first.model!r}, not "
            f"{now.get('backend')} model {now.get('model')!r}; a recording holds one model: "
            f"resume it with --model {first.model}, or record into another file (--out)",
        )


def _shown(key: str, value: Any) -> str:
    if key.startswith("prompt_sha256") and isinstance(value, str):
        return f"sha256 {value[:12]}…"
    return repr(value) if isinstance(value, str) else str(value)
