"""The JSON Lines recording of model outputs: one sample (one model answer) per line.

A recording is what ``biteask record`` writes and ``--backend replay:PATH``
reads. Every line is one JSON object::

    {"schema": "biteask.recording/1",
     "instance": "dessert/5_color.png#banana",   # the plate image and the target item
     "dish": "dessert", "split": "calibration",
     "image": {"path": "images/dessert/5_color.png", "sha256": "…"},
     "items": [{"label": "brownie", "action": "skewer"}, …],   # ground truth on the plate
     "target": {"label": "banana", "action": "skewer"},        # the item this sample is about
     "module": "m1", "purpose": "calibration", "trial": 0,
     "input_label": null,                        # m2 only: the food label it was asked about
     "prompt_sha256": "…", "backend": "openai", "model": "gpt-4o",
     "served_model": "gpt-4o-2024-08-06",        # the snapshot the server said it served
     "outputs": [[{"token": "banana", "confidence": 97.1}, …], …],
     "usage": {"prompt_tokens": 812, "completion_tokens": 9, "cost_usd": 0.0021}}

An *instance* is one plate image with one target item (``image#label``); an
image with several target items gives several instances, whose m1 samples of
the same trial are the same model answer (the cache makes them one call).
For m1, ``outputs`` holds one ranked candidate list per food item the model
named on the plate. For m2, ``outputs`` holds exactly one ranked list (the
actions) for the food label ``input_label`` that m1 gave or the person
confirmed; a recording holds m2 samples for every label the protocol may ask
about (each label m1 named in that trial, and the ground truth). ``purpose`` is
``calibration`` (the calibration dataset of Section II-A, trial 0) or
``simulation`` (trial ``(t-1)·N_batch + j`` for timestep t and batch trial j).

Lines written by :class:`~biteask.backends.recording.RecordingBackend` (``biteask
record --backend NAME``) also hold ``"simulated": true|false``, the answering
backend's flag, after ``model``; a replay of such a recording presents that
backend (see :mod:`biteask.backends.replay`). Other lines leave it out.

``served_model`` is the response's ``model``: the snapshot an alias such as
``gpt-4o`` was served by. It is left out where the backend does not say (older
lines, :class:`~biteask.backends.recording.RecordingBackend`); a recording
holds one snapshot, and :func:`read_recording` refuses a file that mixes two.

A recording is append-only: a sample is identified by its :func:`sample_key`,
and a key appears at most once. It holds the answers of one model on one
backend; :func:`read_recording` refuses a file that mixes them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from itertools import pairwise
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from biteask.errors import BiteaskInputError
from biteask.formats.base import fail
from biteask.io.jsonl import iter_jsonl
from biteask.outputs import Candidate, ModuleOutput

RECORDING_SCHEMA = "biteask.recording/1"

SampleKey = tuple[str, str, str, int, str]


class RecordedCandidate(BaseModel):
    """One ranked candidate as stored on disk."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    token: str = Field(min_length=1)
    confidence: float = Field(ge=0.0, le=100.0)


class ImageRef(BaseModel):
    """Which image a sample was made from."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    path: str | None = None
    sha256: str = Field(min_length=1)


class RecordedItem(BaseModel):
    """A ground-truth food item: label and high-level action."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    label: str = Field(min_length=1)
    action: str = Field(min_length=1)


class RecordedSample(BaseModel):
    """One line of a recording (see the module docstring for the layout)."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)
    schema_name: Literal["biteask.recording/1"] = Field(alias="schema")
    instance: str = Field(min_length=1)
    dish: str = Field(min_length=1)
    split: Literal["calibration", "test"]
    image: ImageRef
    items: list[RecordedItem] = Field(min_length=1)
    target: RecordedItem
    #: The module's name: m1, m2, or a later module of a pipeline read from a file.
    module: str = Field(min_length=1)
    purpose: Literal["calibration", "simulation"]
    trial: int = Field(ge=0)
    input_label: str | None = None
    prompt_sha256: str = ""
    backend: str = Field(min_length=1)
    model: str = Field(min_length=1)
    #: The model snapshot the server said it served (the response's ``model``); absent
    #: (None) on older lines and where the backend does not say.
    served_model: str | None = Field(default=None, min_length=1)
    #: Written by :class:`~biteask.backends.recording.RecordingBackend` (the answering
    #: backend's own flag); absent (None) on lines the manifest recorder writes.
    simulated: bool | None = None
    outputs: list[list[RecordedCandidate]]
    usage: dict[str, float] | None = None

    @field_validator("outputs")
    @classmethod
    def _ranked(cls, value: list[list[RecordedCandidate]]) -> list[list[RecordedCandidate]]:
        for index, cands in enumerate(value):
            if not cands:
                raise ValueError(f"outputs[{index}] is an empty candidate list")
            confs = [c.confidence for c in cands]
            if any(b > a for a, b in pairwise(confs)):
                raise ValueError(f"outputs[{index}] is not ranked best first: {confs}")
            tokens = [c.token for c in cands]
            if len(set(tokens)) != len(tokens):
                raise ValueError(f"outputs[{index}] repeats a token: {tokens}")
        return value

    @model_validator(mode="after")
    def _told_upstream(self) -> RecordedSample:
        # Every module but m1 is told its upstream's answer (m2: a food label).
        if self.module != "m1":
            if self.input_label is None:
                what = "the food label" if self.module == "m2" else "the upstream answer"
                problem = f"an {self.module} sample needs `input_label`, {what} it was told"
                fail(("module",), problem)
            if len(self.outputs) != 1:
                fail(("outputs",), f"an {self.module} sample has exactly one ranked list")
        if self.target not in self.items:
            fail(("target",), "`target` must be one of `items`")
        return self

    @property
    def key(self) -> SampleKey:
        """The identity of this sample in its recording."""
        return sample_key(self.instance, self.module, self.purpose, self.trial, self.input_label)

    def module_outputs(self) -> list[ModuleOutput]:
        """The ranked lists as :class:`ModuleOutput` objects."""
        return [
            ModuleOutput(tuple(Candidate(c.token, c.confidence) for c in cands))
            for cands in self.outputs
        ]

    def to_line(self) -> str:
        """The sample as one JSON line (with trailing newline), keys in a fixed order."""
        # `simulated` and `served_model` are left out when unset, so lines without them
        # keep their bytes.
        exclude = {name for name in ("simulated", "served_model") if getattr(self, name) is None}
        return (
            json.dumps(self.model_dump(by_alias=True, exclude=exclude), ensure_ascii=False) + "\n"
        )


def sample_key(
    instance: str, module: str, purpose: str, trial: int, input_label: str | None
) -> SampleKey:
    """The key that identifies one sample: instance, module, purpose, trial, m2's input."""
    return (instance, module, purpose, trial, input_label or "")


def iter_recording(path: Path) -> Iterator[tuple[int, RecordedSample]]:
    """Yield ``(line_number, sample)`` for every line, with errors that name the line.

    Bad JSON names the line and column; a file that is not UTF-8 names the
    offset of its first bad byte.
    """
    yield from iter_jsonl(
        path,
        RecordedSample,
        "the recording",
        torn_tail_hint="the last line is cut off (an interrupted recording?); rerun "
        "`biteask record` to repair and finish it",
    )


def read_recording(path: Path) -> list[RecordedSample]:
    """Read a whole recording, rejecting repeated samples and mixed models or backends."""
    seen: dict[SampleKey, int] = {}
    served: dict[str, int] = {}
    samples: list[RecordedSample] = []
    first_line = 0
    for number, sample in iter_recording(path):
        first = seen.get(sample.key)
        if first is not None:
            raise BiteaskInputError(
                f"{path}:{number}", f"repeats the sample of line {first} (key {sample.key})"
            )
        if samples and (sample.backend, sample.model) != (samples[0].backend, samples[0].model):
            # Tables from two models' answers mixed together describe neither model.
            raise BiteaskInputError(
                f"{path}:{number}",
                f"was recorded with {sample.backend} model {sample.model!r}, but line "
                f"{first_line} with {samples[0].backend} model {samples[0].model!r}; a "
                "recording holds the answers of one model: replay each model's recording "
                "on its own",
            )
        _check_snapshot(path, number, sample, served)
        if not samples:
            first_line = number
        seen[sample.key] = number
        samples.append(sample)
    if not samples:
        raise BiteaskInputError(str(path), "the recording holds no samples")
    return samples


def _check_snapshot(
    path: Path, number: int, sample: RecordedSample, served: dict[str, int]
) -> None:
    """A line from another snapshot than the lines before is refused (``served`` remembers)."""
    if sample.served_model is None:
        return
    first = next(iter(served.items()), None)
    if first is not None and first[0] != sample.served_model:
        raise BiteaskInputError(
            f"{path}:{number}",
            f"was answered by model snapshot {sample.served_model!r}, but line {first[1]} by "
            f"{first[0]!r}; a recording holds the answers of one snapshot",
        )
    served.setdefault(sample.served_model, number)
