"""``biteask record``: run m1 and m2 on real plate images and write a recording.

The input is a *manifest* of plate images, a JSON list of entries (the format
of FLAIR's ``manifest.json``)::

    [{"file": "images/dessert/5_color.png",      # relative to the manifest
      "dish": "dessert",
      "items": {"brownie": "skewer", "banana": "skewer", "chocolate sauce": "dip"},
      "split": "calibration"},                    # optional
     …]

Other fields are ignored. An item whose action is one of the action space is
a *target*: each (image, target) is one instance. Items whose action is
``null`` or outside the action space (FLAIR's ``dip``) stay on the plate as
context but are not targets; they are counted and may have labels the food
catalog does not know. A target's label must be in the catalog. The split of
an entry is its ``split`` field, else ``test`` if its dish is given with
``--test-dish``, else ``calibration``; a dish has one split.

For each image the recorder asks, and for each of its instances writes (see
:mod:`biteask.recording`): m1 calibration trial 0; m2 calibration trial 0 for
every label m1 named then, plus the instance's ground truth; m1 simulation
trials ``0 … T·N_batch − 1``; m2 simulation for each trial, for every label m1
named in that trial plus the ground truth. All instances of an image share
the image's m1 answers (one call per sample), and m2 answers are shared by
label.

The recording is append-only and safe to kill: each line is written whole,
flushed and fsynced; on restart a torn last line is cut away (and reported)
and samples already written are not asked again. Answers are also kept in
the SQLite cache, so a rerun after a crash pays only for what was never
answered.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biteask.backends.openai import BatchResult, EncodedImage, OpenAIBackend, Sample, Spend
from biteask.errors import BiteaskInputError
from biteask.foods import SPLITS, FoodCatalog, FoodItem, PlateImage, Split, normalise_token
from biteask.modules import OTHER
from biteask.outputs import ModuleOutput
from biteask.paths import decode_utf8
from biteask.recording import (
    RECORDING_SCHEMA,
    RecordedSample,
    SampleKey,
    iter_recording,
    sample_key,
)

log = logging.getLogger("biteask.record")

#: Action written for context items whose action the manifest leaves ``null``.
UNKNOWN_ACTION = "unknown"


# ---------------------------------------------------------------- manifest ---


@dataclass(frozen=True)
class ManifestImage:
    """One plate image of a manifest: its instances (one per target) and context items."""

    entry: int
    file: str
    path: Path
    image_id: str
    dish: str
    split: Split
    items: tuple[FoodItem, ...]
    targets: tuple[FoodItem, ...]
    sha256: str

    def instances(self) -> tuple[PlateImage, ...]:
        """One :class:`PlateImage` per target item."""
        return tuple(
            PlateImage(
                self.image_id, self.dish, self.split, self.items, target, self.path, self.sha256
            )
            for target in self.targets
        )


@dataclass(frozen=True)
class Manifest:
    """The images of a manifest, and what was set aside while reading it."""

    path: Path
    images: tuple[ManifestImage, ...]
    context_items: Counter[str] = field(default_factory=Counter)
    images_without_targets: tuple[str, ...] = ()

    @property
    def instances(self) -> tuple[PlateImage, ...]:
        """Every instance, in manifest order."""
        return tuple(inst for image in self.images for inst in image.instances())


def load_manifest(path: Path, catalog: FoodCatalog, test_dishes: Sequence[str] = ()) -> Manifest:
    """Read and check a manifest (see the module docstring for the format)."""
    raw = read_json(path, "the manifest", "a manifest (a JSON list of image entries)")
    if not isinstance(raw, list) or not raw:
        raise BiteaskInputError(str(path), "must be a non-empty JSON list of image entries")
    base = path.parent
    dishes_seen = {e.get("dish") for e in raw if isinstance(e, dict)}
    for test_dish in test_dishes:
        if test_dish not in dishes_seen:
            raise BiteaskInputError(
                f"option --test-dish {test_dish}",
                f"no entry of the manifest has this dish; dishes: {sorted(map(str, dishes_seen))}",
            )
    images: list[ManifestImage] = []
    context: Counter[str] = Counter()
    no_targets: list[str] = []
    dish_split: dict[str, tuple[Split, int]] = {}
    ids: dict[str, int] = {}
    for index, entry in enumerate(raw):
        where = f"{path}: entry {index}"
        if not isinstance(entry, dict):
            raise BiteaskInputError(where, "must be a JSON object")
        file, dish, items = entry.get("file"), entry.get("dish"), entry.get("items")
        if not isinstance(file, str) or not file:
            raise BiteaskInputError(where, "field `file` must be a non-empty path string")
        where = f"{path}: entry {index} ({file})"
        if not isinstance(dish, str) or not dish.strip():
            raise BiteaskInputError(where, "field `dish` must be a non-empty string")
        if not isinstance(items, dict) or not items:
            raise BiteaskInputError(where, "field `items` must map food labels to actions")
        split = entry.get("split")
        if split is None:
            split = "test" if dish in test_dishes else "calibration"
        if split not in SPLITS:
            raise BiteaskInputError(where, f"field `split` must be one of {SPLITS}, got {split!r}")
        first = dish_split.setdefault(dish, (split, index))
        if first[0] != split:
            raise BiteaskInputError(
                where,
                f"dish {dish!r} is {split} here but {first[0]} in "
                f"entry {first[1]}; a dish has one split",
            )
        plate: list[FoodItem] = []
        targets: list[FoodItem] = []
        for label_text, action_text in items.items():
            action = normalise_token(action_text) if isinstance(action_text, str) else None
            label = catalog.canonical_label(label_text)
            if action is None or action not in catalog.actions:
                # Context only: on the plate, never a target.
                context[f"{label or normalise_token(label_text)} ({action_text})"] += 1
                plate.append(
                    FoodItem(label or normalise_token(label_text), action or UNKNOWN_ACTION)
                )
                continue
            if label is None:
                raise BiteaskInputError(
                    f"{where}: items.{label_text}",
                    f"unknown food {label_text!r}; add it to the food catalog (--foods), or "
                    "make it context only with action null",
                )
            item = FoodItem(label, action)
            if item in targets:
                raise BiteaskInputError(
                    f"{where}: items.{label_text}", f"names food {label!r} twice"
                )
            plate.append(item)
            targets.append(item)
        image_path = (base / file).resolve()
        if not image_path.is_file():
            raise BiteaskInputError(f"{where}: file", f"no such image file: {image_path}")
        image_id = file[len("images/") :] if file.startswith("images/") else file
        if image_id in ids:
            raise BiteaskInputError(where, f"repeats the image of entry {ids[image_id]}")
        ids[image_id] = index
        if not targets:
            no_targets.append(file)
            continue
        digest = hashlib.sha256(image_path.read_bytes()).hexdigest()
        images.append(
            ManifestImage(
                index, file, image_path, image_id, dish, split, tuple(plate), tuple(targets), digest
            )
        )
    if not images:
        raise BiteaskInputError(
            str(path),
            f"no entry has a target item (an action of {catalog.actions}); nothing to record",
        )
    return Manifest(path, tuple(images), context, tuple(no_targets))


def read_json(path: Path, what: str, expected: str) -> Any:
    """A JSON file, with errors that name the file, and the line and column of bad JSON."""
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise BiteaskInputError(str(path), f"is a folder, not {expected}") from None
    except OSError as exc:
        raise BiteaskInputError(str(path), f"cannot read {what} ({exc.strerror})") from None
    text = decode_utf8(data, str(path), expected)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise BiteaskInputError(
            f"{path}:{exc.lineno}", f"is not valid JSON at column {exc.colno}: {exc.msg}"
        ) from None


# --------------------------------------------------------------- the file ---


def companion(recording: Path, suffix: str) -> Path:
    """A file that goes with a recording: ``rec.jsonl`` → ``rec.jsonl.lock``.

    The suffix is added, not swapped in, so that ``rec.jsonl`` and ``rec.json``
    in one folder never share a lock or a state file.
    """
    return recording.with_name(recording.name + suffix)


class RecordingBusy(BiteaskInputError):
    """Another recorder is writing the same recording."""


class RecordingLock:
    """An exclusive lock on a recording (``OUT.lock``), held while one recorder writes it.

    Two recorders on one file would each ask and write every sample, and the
    file could not be repaired. The lock is ``flock`` on the lock file, so the
    kernel releases it when its process ends, however it ends (a crash, a
    kill); the file stays behind, empty of meaning, and the next run takes it.
    """

    def __init__(self, recording: Path) -> None:
        self.recording = recording
        self.path = companion(recording, ".lock")
        self._handle: Any = None

    def acquire(self) -> RecordingLock:
        """Take the lock, or raise :class:`RecordingBusy` naming the process that holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = self.path.open("a+", encoding="utf-8")
        try:
            _lock_exclusive(handle.fileno())
        except OSError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise RecordingBusy(
                str(self.recording),
                f"another `biteask record` ({holder}) is writing this recording (lock "
                f"{self.path}); wait for it to finish or stop it. Two recorders on one file "
                "would each write every sample.",
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}\n")
        handle.flush()
        self._handle = handle
        return self

    def release(self) -> None:
        """Let go of the lock (closing the file releases it)."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> RecordingLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _lock_exclusive(fd: int) -> None:
    # Non-blocking: a second recorder must say so at once, not wait for hours.
    if sys.platform == "win32":
        import msvcrt

        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
    else:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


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


def recording_settings(backend: OpenAIBackend, keep_context_items: bool) -> dict[str, Any]:
    """What determines the answers of a recording: the same on every run that resumes it."""
    cfg = backend.config
    return {
        "backend": backend.name,
        "model": backend.model,
        "temperature": cfg.temperature,
        "top_logprobs_m1": cfg.top_logprobs_m1,
        "top_logprobs_m2": backend.selector.n_top,
        "max_tokens_m1": cfg.max_tokens_m1,
        "max_tokens_m2": cfg.max_tokens_m2,
        "max_image_side": cfg.max_image_side,
        "max_image_bytes": cfg.max_image_bytes,
        "prompt_sha256_m1": backend.prompt_template_sha256("m1"),
        "prompt_sha256_m2": backend.prompt_template_sha256("m2"),
        "context_items": keep_context_items,
    }


class RecordState:
    """The state file of a recording (``OUT.state.json``): its settings and what it cost.

    It is rewritten whole (a new file renamed over the old one) after every
    request, so that a run killed at any moment leaves the spend of every
    request it sent, and a resumed run holds ``--max-calls``/``--max-cost``
    to the whole recording, not to itself.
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
        settings, spent = raw.get("settings"), raw.get("spent")
        if not isinstance(settings, dict) or not isinstance(spent, dict):
            raise BiteaskInputError(where, "needs the objects `settings` and `spent`")
        try:
            spend = Spend(
                int(spent["calls"]),
                int(spent["prompt_tokens"]),
                int(spent["completion_tokens"]),
                float(spent["cost_usd"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BiteaskInputError(
                where,
                f"field `spent` needs calls, prompt_tokens, completion_tokens and cost_usd ({exc})",
            ) from None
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
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", encoding="utf-8") as handle:
            json.dump(body, handle, indent=1, sort_keys=True)
            handle.write("\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, self.path)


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


def _shown(key: str, value: Any) -> str:
    if key.startswith("prompt_sha256") and isinstance(value, str):
        return f"sha256 {value[:12]}…"
    return repr(value) if isinstance(value, str) else str(value)


class RecordingWriter:
    """Appends samples to a recording, one fsynced line at a time, and knows what is there."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.repaired_bytes = repair_torn_tail(path)
        self.samples: dict[SampleKey, RecordedSample] = {}
        if path.exists():
            for number, sample in iter_recording(path):
                if sample.key in self.samples:
                    raise BiteaskInputError(
                        f"{path}:{number}", f"repeats sample {sample.key}; the file is damaged"
                    )
                self.samples[sample.key] = sample
        self.existing = len(self.samples)
        self.written = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = path.open("a", encoding="utf-8")

    def __contains__(self, key: SampleKey) -> bool:
        return key in self.samples

    def write(self, sample: RecordedSample) -> None:
        """Append one sample (skipped, not repeated, if its key is already there)."""
        if sample.key in self.samples:
            return
        self._handle.write(sample.to_line())
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self.samples[sample.key] = sample
        self.written += 1

    def close(self) -> None:
        """Close the file."""
        self._handle.close()


def repair_torn_tail(path: Path) -> int:
    """Cut a last line that lacks its newline (a write killed midway); return bytes removed."""
    if not path.exists():
        return 0
    with path.open("rb+") as handle:
        size = handle.seek(0, os.SEEK_END)
        if size == 0:
            return 0
        handle.seek(size - 1)
        if handle.read(1) == b"\n":
            return 0
        # Walk back to the last newline in blocks.
        pos = size
        keep = 0
        while pos > 0:
            step = min(65536, pos)
            pos -= step
            handle.seek(pos)
            block = handle.read(step)
            nl = block.rfind(b"\n")
            if nl >= 0:
                keep = pos + nl + 1
                break
        handle.truncate(keep)
        handle.flush()
        os.fsync(handle.fileno())
        return size - keep


# ---------------------------------------------------------------- recorder ---


@dataclass(frozen=True)
class RecordPlan:
    """How many trials: ``timesteps`` (T) × ``batch`` (N_batch) simulation trials."""

    timesteps: int = 5
    batch: int = 10

    @property
    def simulation_trials(self) -> int:
        """T · N_batch."""
        return self.timesteps * self.batch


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


#: A sample of one question: (purpose, trial).
SampleId = tuple[str, int]


class Recorder:
    """Records a manifest through an :class:`OpenAIBackend` into a :class:`RecordingWriter`.

    A line's ``items`` are every item on the plate: targets and, unless
    ``keep_context_items`` is false, context-only items (a sauce to dip in),
    which the substitute rule needs to tell matched from unmatched predictions.
    """

    def __init__(
        self,
        backend: OpenAIBackend,
        writer: RecordingWriter,
        plan: RecordPlan,
        keep_context_items: bool = True,
    ) -> None:
        self.backend = backend
        self.keep_context_items = keep_context_items
        self.writer = writer
        self.plan = plan
        self.summary = RecordSummary(
            lines_before=writer.existing, repaired_bytes=writer.repaired_bytes
        )
        # Answers already in the file, shared by the instances of an image.
        self._m1: dict[tuple[str, str, int], list[ModuleOutput]] = {}
        self._m2: dict[tuple[str, str, int, str], ModuleOutput] = {}
        for number, sample in enumerate(writer.samples.values(), start=1):
            if (sample.backend, sample.model) != (backend.name, backend.model):
                raise BiteaskInputError(
                    str(writer.path),
                    f"was recorded with {sample.backend} model {sample.model!r} (sample "
                    f"{number}), not {backend.name} model {backend.model!r}; a recording holds "
                    "one model: record into another file (--out)",
                )
            image_id = sample.instance.rsplit("#", 1)[0]
            outs = sample.module_outputs()
            if sample.module == "m1":
                self._m1[(image_id, sample.purpose, sample.trial)] = outs
            else:
                self._m2[(image_id, sample.purpose, sample.trial, sample.input_label or "")] = outs[
                    0
                ]
            if any(o.top.token != OTHER for o in outs):
                # The format check passed when this answer was recorded.
                backend.trust_format("m1" if sample.module == "m1" else "m2")

    def run(self, manifest: Manifest, on_image: Any = None) -> RecordSummary:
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
            meter = self.backend.meter
            self.summary.skipped = Counter(meter.skipped)
            self.summary.failures = Counter(meter.failures)
            self.summary.dropped_items = meter.dropped_items
        return self.summary

    # One image, two steps, each written as soon as its answers are in: m1 on
    # every sample (calibration trial 0 and the simulation trials are draws
    # of the same question, so they share requests), then m2 per label.
    def _record_image(self, image: ManifestImage) -> None:
        instances = image.instances()
        encoded: EncodedImage | None = None

        def enc() -> EncodedImage:
            nonlocal encoded
            if encoded is None:
                encoded = self.backend.image(image.path)
            return encoded

        sample_ids: list[SampleId] = [("calibration", 0)]
        sample_ids += [("simulation", t) for t in range(self.plan.simulation_trials)]
        m1 = self._m1_answers(image, instances, sample_ids, enc)
        for (purpose, trial), (outs, usage) in m1.items():
            for inst in instances:
                self._write(image, inst, "m1", purpose, trial, None, outs, usage)
        if self.summary.stopped:
            return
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
        # m2 is asked about `other` where m1 named nothing usable; those
        # questions go last, so that m2's format check is settled on real labels.
        for label in sorted(needed, key=lambda name: name == OTHER):
            if self.summary.stopped:
                return
            m2 = self._m2_answers(image, label, needed[label], enc)
            for sid, (out, usage) in m2.items():
                named = [o.top.token for o in m1[sid][0]]
                for inst in instances:
                    if label in named or label == inst.target.label:
                        self._write(image, inst, "m2", *sid, label, [out], usage)

    def _m1_answers(
        self,
        image: ManifestImage,
        instances: Sequence[PlateImage],
        sample_ids: Sequence[SampleId],
        enc: Any,
    ) -> dict[SampleId, tuple[list[ModuleOutput], dict[str, float] | None]]:
        answers: dict[SampleId, tuple[list[ModuleOutput], dict[str, float] | None]] = {}
        ask: list[SampleId] = []
        for purpose, trial in sample_ids:
            known = self._m1.get((image.image_id, purpose, trial))
            if known is not None:
                usage = self._usage_of(instances, "m1", purpose, trial, None)
                answers[(purpose, trial)] = (known, usage)
            else:
                ask.append((purpose, trial))
        if ask:
            result = self.backend.detect(enc(), [f"{p}/{t}" for p, t in ask])
            self._note(result, image)
            for purpose, trial in ask:
                sample = result.samples.get(f"{purpose}/{trial}")
                if sample is not None:
                    answers[(purpose, trial)] = (list(sample.outputs), _usage(sample))
                    self._m1[(image.image_id, purpose, trial)] = list(sample.outputs)
        # In sample order, so that lines come out calibration first.
        return {sid: answers[sid] for sid in sample_ids if sid in answers}

    def _m2_answers(
        self, image: ManifestImage, label: str, sample_ids: Sequence[SampleId], enc: Any
    ) -> dict[SampleId, tuple[ModuleOutput, dict[str, float] | None]]:
        answers: dict[SampleId, tuple[ModuleOutput, dict[str, float] | None]] = {}
        ask: list[SampleId] = []
        for purpose, trial in sample_ids:
            known = self._m2.get((image.image_id, purpose, trial, label))
            if known is not None:
                usage = self._usage_of(image.instances(), "m2", purpose, trial, label)
                answers[(purpose, trial)] = (known, usage)
            else:
                ask.append((purpose, trial))
        if ask:
            result = self.backend.select(enc(), label, [f"{p}/{t}" for p, t in ask])
            self._note(result, image)
            for purpose, trial in ask:
                sample = result.samples.get(f"{purpose}/{trial}")
                if sample is not None:
                    answers[(purpose, trial)] = (sample.outputs[0], _usage(sample))
                    self._m2[(image.image_id, purpose, trial, label)] = sample.outputs[0]
        return {sid: answers[sid] for sid in sample_ids if sid in answers}

    def _usage_of(
        self,
        instances: Sequence[PlateImage],
        module: str,
        purpose: str,
        trial: int,
        label: str | None,
    ) -> dict[str, float] | None:
        for inst in instances:
            found = self.writer.samples.get(
                sample_key(inst.instance_id, module, purpose, trial, label)
            )
            if found is not None:
                return found.usage
        return None

    def _note(self, result: BatchResult, image: ManifestImage) -> None:
        self.summary.missing_samples += len(result.skipped)
        for sid, why in result.skipped.items():
            log.warning("%s: sample %s skipped (%s)", image.file, sid, why)
        if result.stopped:
            self.summary.stopped = result.stopped

    def _write(
        self,
        image: ManifestImage,
        inst: PlateImage,
        module: str,
        purpose: str,
        trial: int,
        label: str | None,
        outputs: Sequence[ModuleOutput],
        usage: dict[str, float] | None,
    ) -> None:
        key = sample_key(inst.instance_id, module, purpose, trial, label)
        if key in self.writer:
            return
        sample = RecordedSample.model_validate(
            {
                "schema": RECORDING_SCHEMA,
                "instance": inst.instance_id,
                "dish": inst.dish,
                "split": inst.split,
                "image": {"path": image.file, "sha256": image.sha256},
                "items": [
                    {"label": it.label, "action": it.action}
                    for it in inst.items
                    if self.keep_context_items or it in image.targets
                ],
                "target": {"label": inst.target.label, "action": inst.target.action},
                "module": module,
                "purpose": purpose,
                "trial": trial,
                "input_label": label,
                "prompt_sha256": self._prompt_sha(module),
                "backend": self.backend.name,
                "model": self.backend.model,
                "outputs": [
                    [{"token": c.token, "confidence": c.confidence} for c in o.candidates]
                    for o in outputs
                ],
                "usage": usage,
            }
        )
        self.writer.write(sample)
        self.summary.lines_written += 1

    def _prompt_sha(self, module: str) -> str:
        # The prompt without the plate image (instructions, question, examples), so the
        # hash says which prompt produced the line and is the same on every rerun.
        return self.backend.prompt_template_sha256("m1" if module == "m1" else "m2")


def _usage(sample: Sample) -> dict[str, float]:
    usage = dict(sample.usage)
    usage["cached"] = 1.0 if sample.cached else 0.0
    return usage
