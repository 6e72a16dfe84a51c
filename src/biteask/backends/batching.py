"""The offline protocol's bulk requests, answered by any backend.

The protocol asks for thousands of answers at once, as
:class:`~biteask.outputs.OutputArrays`. A :class:`~biteask.backends.base.BatchedBackend`
(the simulator) answers them on its fast path. Every other backend answers
one :class:`~biteask.backends.base.Query` at a time, and this module packs
those answers into the arrays: the one packing loop there is.

A backend that can answer many queries at once (concurrently, within its own
limit) offers ``ask_many(queries) -> list[list[Answer]]``; otherwise the
queries are asked one after another.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TypeGuard

import numpy as np

from biteask.backends.base import (
    ActionRequests,
    Answer,
    Backend,
    BatchedBackend,
    DetectionRequests,
    Query,
)
from biteask.foods import PlateImage
from biteask.outputs import NO_TOKEN, OutputArrays, Vocabulary
from biteask.spec import M1


def ask_all(backend: Backend, queries: Sequence[Query]) -> list[list[Answer]]:
    """Every query's answers, through the backend's ``ask_many`` when it has one."""
    ask_many = getattr(backend, "ask_many", None)
    if callable(ask_many):
        answers: list[list[Answer]] = ask_many(queries)
    else:
        answers = [backend.ask(query) for query in queries]
    for query, got in zip(queries, answers, strict=True):
        if len(got) != len(query.trials):
            raise RuntimeError(
                f"backend {backend.name!r} gave {len(got)} answers to a query of "
                f"{len(query.trials)} trials ({query.module.name}, {query.image.instance_id})"
            )
    return answers


def detect_foods(
    backend: Backend, requests: DetectionRequests, vocabulary: Vocabulary
) -> OutputArrays:
    """m1's answers to ``requests``, shape ``(n_images, n_trials, n_detections, k)``."""
    if _is_batched(backend):
        return backend.detect_foods(requests, vocabulary)
    trials = tuple(range(requests.n_trials))
    queries = [Query(image, M1, requests.purpose, trials) for image in requests.images]
    answers = ask_all(backend, queries)
    width = max((len(a.outputs) for per in answers for a in per), default=1) or 1
    cells = (
        ((i, t, d), output)
        for i, per_image in enumerate(answers)
        for t, answer in enumerate(per_image)
        for d, output in enumerate(answer.outputs)
    )
    return OutputArrays.pack(cells, (len(answers), requests.n_trials, width), vocabulary)


def select_actions(
    backend: Backend, requests: ActionRequests, vocabulary: Vocabulary
) -> OutputArrays:
    """The answers of ``requests.module`` (m2, or a later module), shape ``(len(requests), k)``.

    Requests about the same instance, label and purpose become one query of
    their trials, so that a model backend can ask for them in one call.
    """
    if _is_batched(backend):
        return backend.select_actions(requests, vocabulary)
    groups: dict[tuple[int, int, str], list[int]] = {}
    for r in range(len(requests)):
        key = (int(requests.image_index[r]), int(requests.target_index[r]), requests.label(r))
        groups.setdefault(key, []).append(r)
    queries = []
    for (image_index, target_index, label), rows in groups.items():
        image = requests.images[image_index]
        instance = _with_target(image, target_index)
        trials = tuple(int(requests.trials[r]) for r in rows)
        queries.append(Query(instance, requests.module, requests.purpose, trials, upstream=label))
    answers = ask_all(backend, queries)
    cells = (
        ((r,), answer.outputs[0])
        for rows, per_query in zip(groups.values(), answers, strict=True)
        for r, answer in zip(rows, per_query, strict=True)
        if answer.outputs
    )
    return OutputArrays.pack(cells, (len(requests),), vocabulary)


def _with_target(image: PlateImage, target_index: int) -> PlateImage:
    """The instance of ``image`` whose target is its item ``target_index``."""
    target = image.items[target_index]
    return image if image.target == target else replace(image, target=target)


def ask_actions(backend: Backend, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
    """m2's answers, where m1 gave a food label to ask about.

    A request whose label is ``NO_TOKEN`` (m1 named no food on the plate) is
    not sent: m2 has nothing to act on, and its answer is empty (a failure).
    """
    labelled = np.flatnonzero(requests.label_ids != NO_TOKEN)
    if labelled.size == len(requests):
        return select_actions(backend, requests, vocabulary)
    answered = (
        select_actions(backend, requests.subset(labelled), vocabulary) if labelled.size else None
    )
    width = answered.token_ids.shape[-1] if answered is not None else 1
    ids = np.full((len(requests), width), NO_TOKEN, dtype=np.int64)
    conf = np.full((len(requests), width), np.nan)
    if answered is not None:
        ids[labelled], conf[labelled] = answered.token_ids, answered.confidences
    return OutputArrays(vocabulary, ids, conf)


def _is_batched(backend: Backend) -> TypeGuard[BatchedBackend]:
    """Whether ``backend`` has the vectorised fast path (both bulk methods)."""
    return callable(getattr(backend, "detect_foods", None)) and callable(
        getattr(backend, "select_actions", None)
    )
