"""The samples the offline simulation runs on: settings, collection, features.

Samples are drawn once per split and shared by every rule and ε (trial
``(t−1)·N_batch + j`` is batch trial j of timestep t; single-trial rules use
j = 0), so rules are compared on the same model answers.

Samples are asked for in chunks of whole dishes (at most ``chunk_items``
instances each, :func:`chunk_dishes`), so memory stays flat at any scale; a
split that fits in one chunk is asked in one request per module.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from biteask.backends.base import ActionRequests, Backend, DetectionRequests
from biteask.backends.batching import ask_actions, detect_foods
from biteask.foods import Dish, FoodCatalog, PlateImage
from biteask.outputs import NO_TOKEN, IntArray, OutputArrays, Vocabulary
from biteask.protocol.samples import ModuleSamples, SimulationSettings, SplitSamples
from biteask.protocol.substitute import gather_detections, resolve_targets
from biteask.spec import M1, M2, MODULES, Module

#: Instances per request batch in the simulation: samples are asked for in
#: chunks of whole dishes of at most this many instances (bounds memory at any
#: scale; a larger split is asked chunk by chunk).
DETECTION_CHUNK = 4096


def chunk_dishes(dishes: Iterable[Dish], chunk_items: int) -> list[tuple[Dish, ...]]:
    """Consecutive dishes grouped into chunks of at most ``chunk_items`` instances.

    A chunk holds whole dishes only (a dish is one workload session), and at
    least one dish, so a dish larger than ``chunk_items`` is a chunk of its own.
    """
    return list(iter_dish_chunks(dishes, chunk_items))


def iter_dish_chunks(dishes: Iterable[Dish], chunk_items: int) -> Iterator[tuple[Dish, ...]]:
    """:func:`chunk_dishes`, one chunk at a time (``dishes`` is read lazily)."""
    if chunk_items < 1:
        raise ValueError(f"chunk_items must be >= 1, got {chunk_items}")
    current: list[Dish] = []
    size = 0
    for dish in dishes:
        if current and size + len(dish.images) > chunk_items:
            yield tuple(current)
            current, size = [], 0
        current.append(dish)
        size += len(dish.images)
    if current:
        yield tuple(current)


def dish_layout(dishes: Sequence[Dish]) -> tuple[tuple[PlateImage, ...], IntArray]:
    """Flatten dishes into instances and a (dish, position) → instance table."""
    instances: list[PlateImage] = []
    width = max((len(d.images) for d in dishes), default=0)
    layout = np.full((len(dishes), width), -1, dtype=np.int64)
    for d, dish in enumerate(dishes):
        for p, image in enumerate(dish.images):
            layout[d, p] = len(instances)
            instances.append(image)
    return tuple(instances), layout


def collect_split_samples(
    backend: Backend,
    dishes: Sequence[Dish],
    catalog: FoodCatalog,
    settings: SimulationSettings,
    rng: np.random.Generator,
    label_vocabulary: Vocabulary,
    action_vocabulary: Vocabulary,
    blocks: int = 1,
    chunk_items: int = DETECTION_CHUNK,
    modules: tuple[Module, ...] = MODULES,
) -> SplitSamples:
    """Ask the backend for T·N_batch trials of every module on every instance of ``dishes``.

    m1 answers first; each later module is then told its upstream's answer of
    the same trial, and (where that differs) its upstream's truth. A module
    after m2 is told the answer its upstream gave when told *its* truth: that
    is the answer the pipeline passes on wherever the attempt can still
    succeed (every earlier module asked or was right); where an earlier
    module was silently wrong the attempt has failed already, and the later
    module's decision is then taken on that answer all the same.

    With ``blocks > 1`` it asks for ``blocks`` times as many trials (fresh
    answers for each of several rules); :func:`split_trial_blocks` cuts them.
    The dishes are asked for in chunks of whole dishes (:func:`chunk_dishes`);
    substitutes are drawn from ``rng`` chunk by chunk, in dish order.
    """
    if blocks < 1:
        raise ValueError(f"blocks must be >= 1, got {blocks}")
    chunks = chunk_dishes(dishes, chunk_items) or [tuple(dishes)]
    pipeline = _Pipeline(
        modules, pipeline_vocabularies(modules, catalog, label_vocabulary, action_vocabulary)
    )
    parts = [
        _collect_chunk(backend, chunk, settings, rng, pipeline, blocks, chunk_items)
        for chunk in chunks
    ]
    if len(parts) == 1:
        return parts[0]
    return _concatenate(parts, tuple(dishes))


def pipeline_vocabularies(
    modules: Sequence[Module],
    catalog: FoodCatalog,
    label_vocabulary: Vocabulary,
    action_vocabulary: Vocabulary,
) -> tuple[Vocabulary, ...]:
    """Each module's answer vocabulary: the given ones for m1 and m2, its space for the rest."""
    given = {M1.name: label_vocabulary, M2.name: action_vocabulary}
    return tuple(
        given[m.name] if m in (M1, M2) else Vocabulary(list(m.space(catalog))) for m in modules
    )


@dataclass(frozen=True)
class _Pipeline:
    """The modules asked, upstream first, and the vocabulary of each one's answers."""

    modules: tuple[Module, ...]
    vocabularies: tuple[Vocabulary, ...]


def _collect_chunk(
    backend: Backend,
    dishes: tuple[Dish, ...],
    settings: SimulationSettings,
    rng: np.random.Generator,
    pipeline: _Pipeline,
    blocks: int,
    chunk_items: int,
) -> SplitSamples:
    """The samples of one chunk of dishes (see :func:`collect_split_samples`)."""
    instances, layout = dish_layout(dishes)
    trials = settings.n_trials * blocks
    labels = pipeline.vocabularies[0]
    m1_outputs, truth_labels = _ask_m1(backend, instances, trials, rng, labels, chunk_items)
    told: list[ModuleSamples] = [ModuleSamples(m1_outputs, truth_labels, settings)]
    on_truth: list[ModuleSamples | None] = [None]
    for k in range(1, len(pipeline.modules)):
        # NO_TOKEN where the upstream named nothing: the module is then not asked.
        upstream = on_truth[k - 1] or told[k - 1]
        module, vocabulary = pipeline.modules[k], pipeline.vocabularies[k]
        truth = np.array(
            [vocabulary.id(module.truth(img.target)) for img in instances], dtype=np.int64
        )
        asked, after = _ask_told(
            backend,
            module,
            instances,
            (upstream.outputs.top_ids.copy(), told[k - 1].truth),
            (pipeline.vocabularies[k - 1], vocabulary),
            trials,
        )
        told.append(ModuleSamples(asked, truth, settings))
        on_truth.append(ModuleSamples(after, truth, settings))
    return SplitSamples(
        instances,
        tuple(dishes),
        layout,
        pipeline.modules,
        tuple(told),
        tuple(on_truth),
        pipeline.vocabularies,
    )


def _ask_m1(
    backend: Backend,
    instances: tuple[PlateImage, ...],
    trials: int,
    rng: np.random.Generator,
    label_vocabulary: Vocabulary,
    chunk_items: int,
) -> tuple[OutputArrays, IntArray]:
    """m1's output that stands for each target, per trial, and the target label ids."""
    n = len(instances)
    # m1 answers with one ranked list per item on the plate; only the one that
    # stands for the target is kept, so ask in chunks to bound memory (a chunk
    # of dishes is split further only when a single dish is larger than it).
    resolved = [
        resolve_instance_outputs(
            detect_foods(backend, DetectionRequests(chunk, "simulation", trials), label_vocabulary),
            chunk,
            label_vocabulary,
            rng,
        )
        for chunk in (instances[start : start + chunk_items] for start in range(0, n, chunk_items))
    ]
    width = max(part.token_ids.shape[-1] for part, _ in resolved)
    outputs = OutputArrays(
        label_vocabulary,
        np.concatenate([_pad(part.token_ids, width, NO_TOKEN) for part, _ in resolved]),
        np.concatenate([_pad(part.confidences, width, np.nan) for part, _ in resolved]),
    )
    return outputs, np.concatenate([truth for _, truth in resolved])


def _ask_told(
    backend: Backend,
    module: Module,
    instances: tuple[PlateImage, ...],
    told: tuple[IntArray, IntArray],
    vocabularies: tuple[Vocabulary, Vocabulary],
    trials: int,
) -> tuple[OutputArrays, OutputArrays]:
    """``module`` told its upstream's answers, and told the upstream's truth (after a query).

    ``told`` holds the upstream's answer id per (instance, trial) and its true
    id per instance, both in ``vocabularies[0]``; the answers are in
    ``vocabularies[1]``, shaped ``(n, trials, k)``.
    """
    n = len(instances)
    answers, truth_ids = told
    image_index = np.repeat(np.arange(n), trials)
    target_index = np.array(
        [img.items.index(img.target) for img in instances], dtype=np.int64
    ).repeat(trials)
    trial_index = np.tile(np.arange(trials), n)

    def ask(label_ids: IntArray, rows: IntArray) -> OutputArrays:
        requests = ActionRequests(
            instances,
            image_index[rows],
            target_index[rows],
            label_ids[rows],
            trial_index[rows],
            vocabularies[0],
            "simulation",
            module,
        )
        return ask_actions(backend, requests, vocabularies[1])

    flat = answers.reshape(-1)
    on_upstream = ask(flat, np.arange(n * trials))
    # After the upstream asked, the module hears the truth; ask only where it named another.
    truth_flat = truth_ids.repeat(trials)
    differs = np.flatnonzero(flat != truth_flat)
    ids, conf = on_upstream.token_ids.copy(), on_upstream.confidences.copy()
    if differs.size:
        extra = ask(truth_flat, differs)
        ids[differs], conf[differs] = extra.token_ids, extra.confidences
    on_truth = OutputArrays(vocabularies[1], ids, conf)
    return _reshape(on_upstream, n, trials), _reshape(on_truth, n, trials)


def _concatenate(parts: Sequence[SplitSamples], dishes: tuple[Dish, ...]) -> SplitSamples:
    """The samples of consecutive chunks of dishes as one split."""
    instances, layout = dish_layout(dishes)

    def join(modules: Sequence[ModuleSamples]) -> ModuleSamples:
        width = max(m.outputs.token_ids.shape[-1] for m in modules)
        return ModuleSamples(
            OutputArrays(
                modules[0].outputs.vocabulary,
                np.concatenate([_pad(m.outputs.token_ids, width, NO_TOKEN) for m in modules]),
                np.concatenate([_pad(m.outputs.confidences, width, np.nan) for m in modules]),
            ),
            np.concatenate([m.truth for m in modules]),
            modules[0].settings,
        )

    first = parts[0]
    return SplitSamples(
        instances,
        dishes,
        layout,
        first.modules,
        tuple(join([p.told[k] for p in parts]) for k in range(len(first.modules))),
        tuple(
            None if first.on_truth[k] is None else join([_known(p.on_truth[k]) for p in parts])
            for k in range(len(first.modules))
        ),
        first.vocabularies,
    )


def _known(samples: ModuleSamples | None) -> ModuleSamples:
    assert samples is not None  # the chunks of one split have the same modules
    return samples


def split_trial_blocks(samples: SplitSamples, blocks: int) -> list[SplitSamples]:
    """Cut samples drawn with ``blocks`` trial blocks into one SplitSamples per block.

    Block k holds trials ``k·T·N_batch … (k+1)·T·N_batch − 1`` of every
    instance, renumbered from 0. With one block the samples come back as they are.
    """
    if blocks == 1:
        return [samples]
    per_block = samples.told[0].settings.n_trials
    total = samples.told[0].outputs.token_ids.shape[1]
    if total != per_block * blocks:
        raise ValueError(f"samples hold {total} trials, not {blocks} blocks of {per_block}")

    def cut(module: ModuleSamples, k: int) -> ModuleSamples:
        part = slice(k * per_block, (k + 1) * per_block)
        outputs = module.outputs
        return ModuleSamples(
            OutputArrays(
                outputs.vocabulary, outputs.token_ids[:, part], outputs.confidences[:, part]
            ),
            module.truth,
            module.settings,
        )

    return [
        SplitSamples(
            samples.instances,
            samples.dishes,
            samples.layout,
            samples.modules,
            tuple(cut(m, k) for m in samples.told),
            tuple(None if m is None else cut(m, k) for m in samples.on_truth),
            samples.vocabularies,
        )
        for k in range(blocks)
    ]


def _pad(array: np.ndarray, width: int, fill: float) -> np.ndarray:
    """Pad the rank axis (last) of ``array`` to ``width``."""
    missing = width - array.shape[-1]
    if missing == 0:
        return array
    pad = [(0, 0)] * (array.ndim - 1) + [(0, missing)]
    return np.pad(array, pad, constant_values=fill)


def _reshape(arrays: OutputArrays, n: int, trials: int) -> OutputArrays:
    k = arrays.token_ids.shape[-1]
    return OutputArrays(
        arrays.vocabulary,
        arrays.token_ids.reshape(n, trials, k),
        arrays.confidences.reshape(n, trials, k),
    )


def resolve_instance_outputs(
    detections: OutputArrays,
    instances: Sequence[PlateImage],
    vocabulary: Vocabulary,
    rng: np.random.Generator,
) -> tuple[OutputArrays, IntArray]:
    """m1's output standing for each instance's target in every trial (substitute rule).

    ``detections`` has shape ``(n, trials, d, k)``; returns outputs
    ``(n, trials, k)`` and the target label id per instance.
    """
    n, trials, d, _ = detections.token_ids.shape
    plate_width = max((len(img.items) for img in instances), default=1)
    plate = np.full((n, plate_width), NO_TOKEN, dtype=np.int64)
    for i, img in enumerate(instances):
        plate[i, : len(img.items)] = [vocabulary.id(label) for label in img.labels]
    target = np.array([vocabulary.id(img.target.label) for img in instances], dtype=np.int64)
    chosen, _ = resolve_targets(
        detections.top_ids.reshape(n * trials, d),
        np.repeat(plate, trials, axis=0),
        np.repeat(target, trials)[:, None],
        rng,
    )
    picked = gather_detections(detections, chosen[:, 0].reshape(n, trials, 1))
    return (
        OutputArrays(vocabulary, picked.token_ids[:, :, 0], picked.confidences[:, :, 0]),
        target,
    )
