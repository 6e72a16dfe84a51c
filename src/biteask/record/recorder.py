"""``biteask record`` on a manifest: run m1 and m2 on real plate images and write a recording.

For each image of the manifest (see :mod:`biteask.record.manifest`) the
recorder asks, and for each of its instances writes (see
:mod:`biteask.record.lines`): m1 calibration trial 0; m2 calibration trial 0 for
every label m1 named then, plus the instance's ground truth; m1 simulation
trials ``0 … T·N_batch − 1``; m2 simulation for each trial, for every label m1
named in that trial plus the ground truth. All instances of an image share
the image's m1 answers (one call per sample), and m2 answers are shared by
label. That is a superset of what the protocol asks (whatever substitutes
its seed draws); a test holds the two plans together.

The :class:`Recorder` speaks to a :class:`SampleSource`: any
:class:`~biteask.backends.base.Backend` through :class:`ProtocolSource`, or a
model backend through its own adapter (:mod:`biteask.record.openai_source`: budget,
spend meter, format trust, one request for many samples).

The recording is append-only and safe to kill (:mod:`biteask.record.store`);
on restart samples already written are not asked again.

"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from biteask.backends.base import Answer, Backend
from biteask.backends.recording import recorded_sample
from biteask.errors import BiteaskInputError
from biteask.foods import PlateImage, split_instance_id
from biteask.modules import OTHER
from biteask.outputs import ModuleOutput
from biteask.protocol.simulation import SimulationSettings
from biteask.record.lines import sample_key
from biteask.record.manifest import (
    Manifest,
    ManifestImage,
)
from biteask.record.source import ProtocolSource, SampleBatch, SampleId, SampleSource
from biteask.record.store import (
    RecordingWriter,
)
from biteask.spec import M1, M2, Module, module_named

log = logging.getLogger("biteask.record")


def RecordPlan(timesteps: int = 5, batch: int = 10) -> SimulationSettings:
    """Deprecated (one release): the plan is
    :class:`~biteask.protocol.simulation.SimulationSettings`.
    """
    return SimulationSettings(max_timesteps=timesteps, n_batch=batch)


@dataclass
class RecordSummary:
    """What a run did.

    ``skipped`` counts samples that could not be read (transport failures,
    asked again on a rerun); ``failures`` counts fresh model failures kept as
    the token ``other`` (refusals, off-list answers).
    """

    images: int = 0
    instances: int = 0
    lines_before: int = 0
    lines_written: int = 0
    repaired_bytes: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    failures: Counter[str] = field(default_factory=Counter)
    dropped_items: int = 0
    missing_samples: int = 0
    stopped: str | None = None


class Recorder:
    """Records a manifest through a :class:`SampleSource` into a :class:`RecordingWriter`.

    ``source`` may be any :class:`~biteask.backends.base.Backend` (wrapped in
    :class:`ProtocolSource`). A line's ``items`` are every item on the plate:
    targets and, unless ``keep_context_items`` is false, context-only items
    (a sauce to dip in), which the substitute rule needs to tell matched from
    unmatched predictions.
    """

    def __init__(
        self,
        source: SampleSource | Backend,
        writer: RecordingWriter,
        plan: SimulationSettings,
        keep_context_items: bool = True,
    ) -> None:
        self.source: SampleSource = (
            source if isinstance(source, SampleSource) else ProtocolSource(source)
        )
        self.keep_context_items = keep_context_items
        self.writer = writer
        self.plan = plan
        self.summary = RecordSummary(
            lines_before=writer.existing, repaired_bytes=writer.repaired_bytes
        )
        # Answers already in the file, shared by the instances of an image:
        # (image id, module, purpose, trial, m2's label) -> outputs.
        self._known: dict[tuple[str, str, str, int, str], list[ModuleOutput]] = {}
        self._prompts = {m.name: self.source.prompt_sha256(m) for m in (M1, M2)}
        self._load_existing()

    def _load_existing(self) -> None:
        source = self.source
        snapshots = (s.served_model for s in self.writer.samples.values())
        served = [snapshot for snapshot in dict.fromkeys(snapshots) if snapshot is not None]
        if len(served) > 1:
            # read_recording refuses a file of two snapshots; so does a resume.
            raise BiteaskInputError(
                str(self.writer.path),
                f"holds answers of two model snapshots, {served[0]!r} and {served[1]!r}; a "
                "recording holds one: record into another file (--out)",
            )
        if served:
            # The first fresh answer of another snapshot stops the run before it is used.
            source.expect_served(served[0], f"the lines of {self.writer.path}")
        for number, sample in enumerate(self.writer.samples.values(), start=1):
            if (sample.backend, sample.model) != (source.name, source.model):
                raise BiteaskInputError(
                    str(self.writer.path),
                    f"was recorded with {sample.backend} model {sample.model!r} (sample "
                    f"{number}), not {source.name} model {source.model!r}; a recording holds "
                    "one model: record into another file (--out)",
                )
            image_id = split_instance_id(sample.instance)[0]
            outs = sample.module_outputs()
            key = (image_id, sample.module, sample.purpose, sample.trial, sample.input_label or "")
            self._known[key] = outs
            if any(o.top.token != OTHER for o in outs):
                # The format check passed when this answer was recorded.
                source.trust_format(module_named(sample.module))

    def run(
        self, manifest: Manifest, on_image: Callable[[ManifestImage], object] | None = None
    ) -> RecordSummary:
        """Record every image (stopping cleanly if the budget runs out)."""
        try:
            for image in manifest.images:
                if self.summary.stopped:
                    break
                self.summary.images += 1
                self.summary.instances += len(image.targets)
                self._record_image(image)
                if on_image is not None:
                    on_image(image)
        finally:
            tally = self.source.tally()
            self.summary.skipped = Counter(tally.skipped)
            self.summary.failures = Counter(tally.failures)
            self.summary.dropped_items = tally.dropped_items
        return self.summary

    # One image, two steps, each written as soon as its answers are in: m1 on
    # every sample (calibration trial 0 and the simulation trials are draws
    # of the same question, so they share requests), then m2 per label.
    def _record_image(self, image: ManifestImage) -> None:
        instances = image.instances()
        sample_ids: list[SampleId] = [("calibration", 0)]
        sample_ids += [("simulation", t) for t in range(self.plan.n_trials)]
        m1 = self._answers(image, M1, None, sample_ids)
        for (purpose, trial), (outs, usage) in m1.items():
            for inst in instances:
                self._write(image, inst, M1, purpose, trial, None, outs, usage)
        if self.summary.stopped:
            return
        needed = self._m2_needed(instances, sample_ids, m1)
        # m2 is asked about `other` where m1 named nothing usable; those
        # questions go last, so that m2's format check is settled on real labels.
        for label in sorted(needed, key=lambda name: name == OTHER):
            if self.summary.stopped:
                return
            m2 = self._answers(image, M2, label, needed[label])
            for sid, (outs, usage) in m2.items():
                named = [o.top.token for o in m1[sid][0]]
                for inst in instances:
                    if label in named or label == inst.target.label:
                        self._write(image, inst, M2, *sid, label, outs, usage)

    def _m2_needed(
        self,
        instances: Sequence[PlateImage],
        sample_ids: Sequence[SampleId],
        m1: dict[SampleId, tuple[list[ModuleOutput], dict[str, float] | None]],
    ) -> dict[str, list[SampleId]]:
        """Per label, the samples m2 must still be asked: every label m1 named, and the truth."""
        needed: dict[str, list[SampleId]] = {}
        for sid in sample_ids:
            if sid not in m1:
                continue  # m1 skipped: its m2 inputs are unknown, a rerun asks again
            named = [o.top.token for o in m1[sid][0]]
            for inst in instances:
                for label in dict.fromkeys([*named, inst.target.label]):
                    if sample_key(inst.instance_id, "m2", *sid, label) not in self.writer:
                        wanted = needed.setdefault(label, [])
                        if sid not in wanted:
                            wanted.append(sid)
        return needed

    def _answers(
        self,
        image: ManifestImage,
        module: Module,
        label: str | None,
        sample_ids: Sequence[SampleId],
    ) -> dict[SampleId, tuple[list[ModuleOutput], dict[str, float] | None]]:
        """``module``'s outputs and usage per sample: from the file, else asked now."""
        answers: dict[SampleId, tuple[list[ModuleOutput], dict[str, float] | None]] = {}
        ask: list[SampleId] = []
        for purpose, trial in sample_ids:
            known = self._known.get((image.image_id, module.name, purpose, trial, label or ""))
            if known is not None:
                usage = self._usage_of(image, module, purpose, trial, label)
                answers[(purpose, trial)] = (known, usage)
            else:
                ask.append((purpose, trial))
        if ask:
            batch = self.source.sample(image, module, label, ask)
            self._note(batch, image)
            for sid in ask:
                answer = batch.answers.get(sid)
                if answer is not None:
                    answers[sid] = (list(answer.outputs), answer.usage)
                    self._known[(image.image_id, module.name, *sid, label or "")] = list(
                        answer.outputs
                    )
        # In sample order, so that lines come out calibration first.
        return {sid: answers[sid] for sid in sample_ids if sid in answers}

    def _usage_of(
        self, image: ManifestImage, module: Module, purpose: str, trial: int, label: str | None
    ) -> dict[str, float] | None:
        for inst in image.instances():
            found = self.writer.samples.get(
                sample_key(inst.instance_id, module.name, purpose, trial, label)
            )
            if found is not None:
                return found.usage
        return None

    def _note(self, batch: SampleBatch, image: ManifestImage) -> None:
        self.summary.missing_samples += len(batch.skipped)
        for (purpose, trial), why in batch.skipped.items():
            log.warning("%s: sample %s/%s skipped (%s)", image.file, purpose, trial, why)
        if batch.stopped:
            self.summary.stopped = batch.stopped

    def _write(
        self,
        image: ManifestImage,
        inst: PlateImage,
        module: Module,
        purpose: str,
        trial: int,
        label: str | None,
        outputs: Sequence[ModuleOutput],
        usage: dict[str, float] | None,
    ) -> None:
        key = sample_key(inst.instance_id, module.name, purpose, trial, label)
        if key in self.writer:
            return
        items = [it for it in inst.items if self.keep_context_items or it in image.targets]
        sample = recorded_sample(
            inst,
            module,
            purpose,
            trial,
            label,
            Answer(tuple(outputs), usage),
            backend=self.source.name,
            model=self.source.model,
            served_model=self.source.served_model,
            # The prompt without the plate image (instructions, question, examples), so the
            # hash says which prompt produced the line and is the same on every rerun.
            prompt_sha256=self._prompts[module.name],
            image_path=image.file,
            items=items,
        )
        self.writer.write(sample)
        self.summary.lines_written += 1
