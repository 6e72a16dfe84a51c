"""A backend in one file: a "model" that knows the truth, at a fixed confidence.

It answers m1 with every item on the plate, the target first, and m2 with the
action of the food it is told (so m2 fails when m1 named the wrong food). No
real model does this well; it is a ceiling to hold a rule against, and the
smallest complete backend: ``name``, ``model``, ``simulated`` and ``ask``.

Run it by its file, ``--backend examples/truth_backend.py:build`` (or
``…:build:70`` for 70 %), or register it with one line,
``register_backend("truth", build)`` (or an entry point in a plugin's
``pyproject.toml``), then run ``--backend truth``.
"""

from __future__ import annotations

from biteask.backends.base import Answer, Query
from biteask.backends.registry import BackendOptions
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog
from biteask.outputs import Candidate, ModuleOutput


class TruthBackend:
    """Answers the truth at ``confidence`` percent, the runner-up at the rest."""

    name = "truth"
    simulated = True
    #: What banners and report captions say the answers come from.
    description = "a made-up model that knows the truth (examples/truth_backend.py)"

    def __init__(self, catalog: FoodCatalog, confidence: float = 90.0) -> None:
        self.catalog = catalog
        self.confidence = confidence
        self.model = f"truth at {confidence:g}%"

    def ask(self, query: Query) -> list[Answer]:
        """The same answer for every trial of ``query``."""
        space = query.module.space(self.catalog)
        if query.module.per_item:
            items = sorted(query.image.items, key=lambda item: item != query.image.target)
            truths = [query.module.truth(item) for item in items]
        else:
            truths = [self.catalog.action_of(query.upstream or "")]
        outputs = tuple(self._ranked(truth, space) for truth in truths)
        return [Answer(outputs) for _ in query.trials]

    def _ranked(self, truth: str, space: tuple[str, ...]) -> ModuleOutput:
        runner_up = next(token for token in space if token != truth)
        rest = round(100.0 - self.confidence, 2)
        return ModuleOutput((Candidate(truth, self.confidence), Candidate(runner_up, rest)))


def build(argument: str | None, options: BackendOptions) -> TruthBackend:
    """``--backend truth`` or ``--backend truth:CONFIDENCE`` (in percent)."""
    try:
        confidence = float(argument) if argument else 90.0
    except ValueError:
        raise BiteaskInputError(
            "--backend", f"truth:CONFIDENCE needs a number, got {argument!r}"
        ) from None
    if not 50.0 < confidence <= 100.0:
        raise BiteaskInputError(
            "--backend", f"truth:CONFIDENCE must be in (50, 100], got {argument}"
        )
    return TruthBackend(options.catalog, confidence)
