"""Replay a recording of model outputs (``--backend replay:PATH``).

The recording (JSON Lines, :mod:`biteask.record.lines`) defines the dishes too:
instances are grouped by dish in order of first appearance, and each keeps its
split, plate items and target. Every answer is looked up by its sample key,
so a replay is identical on every run; a sample the protocol needs but the
recording lacks is an error that names it.

A recording made through :class:`~biteask.backends.recording.RecordingBackend`
(``biteask record --backend simulated``) holds exactly what one run asked, and
every line says whether its backend is a simulator. Its replay presents that
backend's ``name``, ``model`` and ``simulated``, so that the report of the
replay is the report of the run, byte for byte (and says SIMULATED when the
answers are). Any other recording (``biteask record`` on a manifest, lines
without the flag) replays as ``replay``, its model naming the file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from biteask.backends.base import Answer, Query
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog, FoodItem, PlateImage, Split, split_instance_id
from biteask.outputs import Candidate, ModuleOutput
from biteask.record.lines import RecordedSample, SampleKey, read_recording, sample_key
from biteask.spec import M1


class ReplayBackend:
    """Answers from a recording, by key."""

    name = "replay"
    simulated = False
    model: str

    def __init__(self, path: Path, catalog: FoodCatalog) -> None:
        self.path = path
        self.catalog = catalog
        samples = read_recording(path)
        self._samples: dict[SampleKey, RecordedSample] = {s.key: s for s in samples}
        self._present(samples)
        self._dishes = self._build_dishes(samples)

    def _present(self, samples: Sequence[RecordedSample]) -> None:
        """The name, model and flag the report prints (see the module docstring)."""
        if all(s.simulated is not None for s in samples):
            # read_recording holds one backend and model per file.
            first = samples[0]
            self.name, self.model, self.simulated = (
                first.backend,
                first.model,
                bool(first.simulated),
            )
            return
        models = sorted({f"{s.backend}:{s.model}" for s in samples})
        self.model = f"{self.path.name} ({', '.join(models)})"

    def _build_dishes(self, samples: Sequence[RecordedSample]) -> tuple[Dish, ...]:
        order: dict[str, list[PlateImage]] = {}
        splits: dict[str, Split] = {}
        seen: set[str] = set()
        for s in samples:
            # m1 answers once per instance and trial: its lines name the dishes (any pipeline).
            if s.module != M1.name or s.purpose != "simulation" or s.instance in seen:
                continue
            seen.add(s.instance)
            where = f"{self.path}: instance {s.instance}"
            if splits.setdefault(s.dish, s.split) != s.split:
                raise BiteaskInputError(where, f"dish {s.dish!r} appears in both splits")
            # Context items (a sauce to dip in) may carry actions outside the
            # action space; they matter only as labels on the plate.
            items = tuple(
                FoodItem(self.catalog.canonical_label(i.label) or i.label, i.action)
                for i in s.items
            )
            target = self._item(s.target.label, s.target.action, where)
            image_id = split_instance_id(s.instance)[0]
            order.setdefault(s.dish, []).append(
                PlateImage(
                    image_id,
                    s.dish,
                    s.split,
                    items,
                    target,
                    Path(s.image.path) if s.image.path else None,
                    s.image.sha256,
                )
            )
        if not order:
            raise BiteaskInputError(
                str(self.path), "holds no m1 simulation samples, so no dishes to simulate"
            )
        return tuple(Dish(name, splits[name], "", tuple(images)) for name, images in order.items())

    def _item(self, label: str, action: str, where: str) -> FoodItem:
        if action not in self.catalog.actions:
            raise BiteaskInputError(
                where,
                f"the target's action {action!r} is not in the action space {self.catalog.actions}",
            )
        return FoodItem(self.catalog.canonical_label(label) or label, action)

    def dishes(self) -> tuple[Dish, ...]:
        """The dishes the recording was made on."""
        return self._dishes

    def _get(self, key: SampleKey) -> RecordedSample:
        found = self._samples.get(key)
        if found is None:
            instance, module, purpose, trial, label = key
            about = f", food label {label!r}" if label else ""
            raise BiteaskInputError(
                str(self.path),
                f"no {module} {purpose} sample for instance {instance!r}, trial {trial}{about}; "
                "record it with `biteask record` (with the same T and N_batch)",
            )
        return found

    def ask(self, query: Query) -> list[Answer]:
        """The recorded answers of ``query``, one per trial (an error names a missing one)."""
        instance = query.image.instance_id
        answers = []
        for trial in query.trials:
            key = sample_key(instance, query.module.name, query.purpose, trial, query.upstream)
            outputs = self._get(key).module_outputs()
            if query.module.per_item:
                outputs = [self._canonical(output) for output in outputs]
            answers.append(Answer(tuple(outputs)))
        return answers

    def _canonical(self, output: ModuleOutput) -> ModuleOutput:
        """m1's tokens as the catalog's labels (an alias recorded as the label it names)."""
        return ModuleOutput(
            tuple(
                Candidate(self.catalog.canonical_label(c.token) or c.token, c.confidence)
                for c in output.candidates
            )
        )
