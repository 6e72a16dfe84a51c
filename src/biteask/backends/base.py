"""The protocol every backend speaks, and the requests it answers.

A backend is where module outputs come from: a foundation model, a recording
of one, or the simulator. It never knows about rules; the simulation asks it
for answers in bulk and turns them into decisions.

Both methods answer many requests at once, as :class:`~biteask.outputs.OutputArrays`,
so that the simulator can be vectorised and a model backend can batch or
parallelise its calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from biteask.foods import FoodCatalog, PlateImage
from biteask.outputs import NO_TOKEN, IntArray, OutputArrays, Vocabulary

#: Why a sample is asked for: the calibration dataset of Section II-A, or the
#: repeated trials of the offline simulation of Section IV-A.
Purpose = Literal["calibration", "simulation"]


@dataclass(frozen=True)
class DetectionRequests:
    """Ask m1 to name the foods on ``images``, ``n_trials`` times each."""

    images: Sequence[PlateImage]
    purpose: Purpose
    n_trials: int


@dataclass(frozen=True)
class ActionRequests:
    """Ask m2 for the action for one target item per request.

    Request ``r`` concerns ``images[image_index[r]]``, the target item
    ``targets[r]`` (index into that image's ``items``), the food label
    ``label_vocabulary.token(label_ids[r])`` that m1 gave (or the person
    confirmed), and trial number ``trials[r]``.
    """

    images: Sequence[PlateImage]
    image_index: IntArray
    target_index: IntArray
    label_ids: IntArray
    trials: IntArray
    label_vocabulary: Vocabulary
    purpose: Purpose

    def __post_init__(self) -> None:
        n = len(self.image_index)
        for name in ("target_index", "label_ids", "trials"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"ActionRequests.{name} must have {n} entries")

    def __len__(self) -> int:
        return len(self.image_index)

    def label(self, r: int) -> str:
        """The food label of request ``r``."""
        return self.label_vocabulary.token(int(self.label_ids[r]))

    def subset(self, rows: IntArray) -> ActionRequests:
        """The requests at ``rows``."""
        return ActionRequests(
            self.images,
            self.image_index[rows],
            self.target_index[rows],
            self.label_ids[rows],
            self.trials[rows],
            self.label_vocabulary,
            self.purpose,
        )


@runtime_checkable
class Backend(Protocol):
    """Where module outputs come from.

    ``detect_foods`` returns m1's answers as arrays of shape
    ``(n_images, n_trials, n_detections, k)``: for each image and trial, one
    ranked candidate list per food item the model detected (an unused
    detection slot has top id ``NO_TOKEN``). ``select_actions`` returns m2's
    answers, shape ``(len(requests), k)``.
    """

    #: "simulated", "replay", "openai", …
    name: str
    #: The model (or simulator profile) that answers.
    model: str
    #: True when the answers are made up by a simulator, not a model.
    simulated: bool

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays: ...

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays: ...


def label_vocabulary(catalog: FoodCatalog) -> Vocabulary:
    """A vocabulary that starts with the catalog's labels, in order."""
    return Vocabulary(list(catalog.labels))


def action_vocabulary(catalog: FoodCatalog) -> Vocabulary:
    """A vocabulary that starts with the action space, in order."""
    return Vocabulary(list(catalog.actions))


def ask_actions(backend: Backend, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
    """m2's answers, where m1 gave a food label to ask about.

    A request whose label is ``NO_TOKEN`` (m1 named no food on the plate) is
    not sent: m2 has nothing to act on, and its answer is empty (a failure).
    """
    labelled = np.flatnonzero(requests.label_ids != NO_TOKEN)
    if labelled.size == len(requests):
        return backend.select_actions(requests, vocabulary)
    answered = (
        backend.select_actions(requests.subset(labelled), vocabulary) if labelled.size else None
    )
    width = answered.token_ids.shape[-1] if answered is not None else 1
    ids = np.full((len(requests), width), NO_TOKEN, dtype=np.int64)
    conf = np.full((len(requests), width), np.nan)
    if answered is not None:
        ids[labelled], conf[labelled] = answered.token_ids, answered.confidences
    return OutputArrays(vocabulary, ids, conf)
