"""The protocol every backend speaks, and the requests it answers.

A backend is where module outputs come from: a foundation model, a recording
of one, or the simulator. It never knows about rules.

Every backend speaks one per-request verb, :meth:`Backend.ask`: one
:class:`Query` (one plate image, one :class:`~biteask.spec.Module`, what the
module is told from upstream, and which trials) gets one :class:`Answer` of
ranked candidates per trial. That is all a new backend has to write.

The offline protocol asks for many answers at once as
:class:`~biteask.outputs.OutputArrays`. A backend may offer that as a fast
path (:class:`BatchedBackend`, the simulator does); for every other backend
:mod:`biteask.backends.batching` packs its per-request answers into arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from biteask.foods import FoodCatalog, PlateImage
from biteask.outputs import IntArray, ModuleOutput, OutputArrays, Vocabulary
from biteask.spec import M2, Module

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
    """Ask m2 (or ``module``, a later module of the pipeline) about one target item per request.

    Request ``r`` concerns ``images[image_index[r]]``, the target item
    ``targets[r]`` (index into that image's ``items``), the food label
    ``label_vocabulary.token(label_ids[r])`` that m1 gave (or the person
    confirmed), and trial number ``trials[r]``. For a module other than m2,
    ``label_vocabulary`` holds its upstream's answers (m3: m2's actions) and
    ``label_ids`` the one it is told.
    """

    images: Sequence[PlateImage]
    image_index: IntArray
    target_index: IntArray
    label_ids: IntArray
    trials: IntArray
    label_vocabulary: Vocabulary
    purpose: Purpose
    #: The module asked: the paper's m2 unless a longer pipeline asks a later one.
    module: Module = M2

    def __post_init__(self) -> None:
        if self.module.upstream is None:
            raise ValueError(f"{self.module.name} is told nothing from upstream, not a request")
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
            self.module,
        )


@dataclass(frozen=True)
class Query:
    """One request: ``module`` on ``image``, for each trial number in ``trials``.

    ``image`` is one instance (a plate image and its target item). ``upstream``
    is what the module is told by the module upstream of it: for m2, the food
    label m1 gave (or the person confirmed); None for m1.
    """

    image: PlateImage
    module: Module
    purpose: Purpose
    trials: tuple[int, ...]
    upstream: str | None = None

    def __post_init__(self) -> None:
        if (self.upstream is None) != (self.module.upstream is None):
            wanted = "needs" if self.module.upstream is not None else "takes no"
            raise ValueError(f"a query to {self.module.name} {wanted} an upstream answer")


@dataclass(frozen=True)
class Answer:
    """One trial's answer: ranked candidates, one list per item found (m1) or one (m2).

    ``outputs`` is empty when the module named nothing it could act on.
    ``usage`` is what the call cost (tokens, dollars), if the backend knows.
    ``problem`` is set when the sample could not be read at all (no
    logprobs, a broken body): it is then no answer, and asking again may
    give one. A refusal or an off-list answer is an answer (top token
    ``other``), not a problem: it is data about the model.
    """

    outputs: tuple[ModuleOutput, ...]
    usage: dict[str, float] | None = None
    problem: str | None = None


@runtime_checkable
class Backend(Protocol):
    """Where module outputs come from: one verb, :meth:`ask`."""

    #: "simulated", "replay", "openai", …
    name: str
    #: The model (or simulator profile) that answers.
    model: str
    #: True when the answers are made up by a simulator, not a model.
    simulated: bool

    def ask(self, query: Query) -> list[Answer]:
        """One answer per trial of ``query``, in the order of ``query.trials``."""
        ...


@runtime_checkable
class BatchedBackend(Backend, Protocol):
    """A backend with a vectorised fast path for the offline protocol.

    ``detect_foods`` returns m1's answers as arrays of shape
    ``(n_images, n_trials, n_detections, k)``: for each image and trial, one
    ranked candidate list per food item the model detected (an unused
    detection slot has top id ``NO_TOKEN``). ``select_actions`` returns m2's
    answers, shape ``(len(requests), k)``. The answers must be the ones
    :meth:`Backend.ask` would give for the same requests asked together.
    """

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays: ...

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays: ...


def label_vocabulary(catalog: FoodCatalog) -> Vocabulary:
    """A vocabulary that starts with the catalog's labels, in order."""
    return Vocabulary(list(catalog.labels))


def action_vocabulary(catalog: FoodCatalog) -> Vocabulary:
    """A vocabulary that starts with the action space, in order."""
    return Vocabulary(list(catalog.actions))
