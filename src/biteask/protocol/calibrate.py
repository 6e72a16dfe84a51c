"""The calibration datasets of Section II-A, built from a backend.

:func:`build_calibration` runs m1 once on every distinct calibration image,
resolves its detections to the targets with the substitute rule
(:mod:`biteask.protocol.substitute`), and asks each later module about the
answer that stands for its upstream's, as Section II-A describes. The data it
returns, and the intervals rules read of it, are :mod:`biteask.calibration`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from biteask.backends.base import ActionRequests, Backend, DetectionRequests
from biteask.backends.batching import ask_actions, detect_foods
from biteask.calibration import (
    CalibrationData,
    ModuleCalibration,
)
from biteask.foods import PlateImage
from biteask.outputs import (
    NO_TOKEN,
    BoolArray,
    OutputArrays,
    Vocabulary,
)
from biteask.protocol.substitute import gather_detections, resolve_targets
from biteask.spec import MODULES, Module


def calibration_instances(
    images: Sequence[PlateImage], actions: Sequence[str]
) -> list[list[PlateImage]]:
    """Per distinct plate image, one instance per food item on it that a robot acquires.

    Every item whose action is in ``actions`` is a target; other items (a
    sauce to dip in) stay on the plate as context but are not targets.
    """
    seen: dict[str, PlateImage] = {}
    for image in images:
        seen.setdefault(image.image_id, image)
    groups = [
        [replace(image, target=item) for item in image.items if item.action in actions]
        for image in seen.values()
    ]
    return [group for group in groups if group]


def build_calibration(
    backend: Backend,
    images: Sequence[PlateImage],
    rng: np.random.Generator,
    label_vocabulary: Vocabulary,
    action_vocabulary: Vocabulary,
    actions: Sequence[str] | None = None,
    modules: tuple[Module, ...] = MODULES,
    vocabularies: Sequence[Vocabulary] | None = None,
) -> CalibrationData:
    """Build every module's calibration dataset exactly as Section II-A describes.

    m1 is run once on every distinct image of ``images``; every food item on
    an image is a target, resolved with :func:`resolve_targets` (substitute
    rule, drawn with ``rng``). m2 is then asked, for each target, about the
    label that stands for it (identified or substituted), and each later
    module about its upstream's answer. ``actions`` is the action space
    (default: the tokens of ``action_vocabulary``); items with another action
    are context, not targets. ``vocabularies`` holds every module's answer
    vocabulary (default: the labels and the actions, for m1 and m2).
    """
    vocabularies = tuple(vocabularies or (label_vocabulary, action_vocabulary)[: len(modules)])
    groups = calibration_instances(images, actions or tuple(action_vocabulary.tokens))
    if not groups:
        raise ValueError("the calibration set is empty: no calibration dish has a plate image")
    instances, m1_outputs, identified = _calibrate_m1(backend, groups, rng, vocabularies[0])
    ids = [inst.instance_id for inst in instances]
    datasets = [
        ModuleCalibration.from_arrays(
            ids, m1_outputs, [inst.target.label for inst in instances], identified
        )
    ]
    told = m1_outputs
    for module, told_vocabulary, vocabulary in zip(
        modules[1:], vocabularies[:-1], vocabularies[1:], strict=True
    ):
        # A module hears what stands for the target upstream (m2: the identified or
        # substituted label). Where nothing does (NO_TOKEN), it is not asked.
        requests = ActionRequests(
            images=instances,
            image_index=np.arange(len(instances)),
            target_index=np.array(
                [inst.items.index(inst.target) for inst in instances], dtype=np.int64
            ),
            label_ids=told.top_ids,
            trials=np.zeros(len(instances), dtype=np.int64),
            label_vocabulary=told_vocabulary,
            purpose="calibration",
            module=module,
        )
        told = ask_actions(backend, requests, vocabulary)
        truth = [module.truth(inst.target) for inst in instances]
        truth_ids = np.array([vocabulary.id(t) for t in truth])
        datasets.append(ModuleCalibration.from_arrays(ids, told, truth, told.top_ids == truth_ids))
    return CalibrationData(*datasets, modules=modules)


def _calibrate_m1(
    backend: Backend,
    groups: list[list[PlateImage]],
    rng: np.random.Generator,
    label_vocabulary: Vocabulary,
) -> tuple[list[PlateImage], OutputArrays, BoolArray]:
    """m1 once per image; per target, the output that stands for it and whether m1 named it."""
    heads = [group[0] for group in groups]
    detections = detect_foods(backend, DetectionRequests(heads, "calibration", 1), label_vocabulary)
    per_image = OutputArrays(
        label_vocabulary, detections.token_ids[:, 0], detections.confidences[:, 0]
    )
    width = max(len(group) for group in groups)
    targets = np.full((len(groups), width), NO_TOKEN, dtype=np.int64)
    plate = np.full((len(groups), max(len(g[0].items) for g in groups)), NO_TOKEN, dtype=np.int64)
    for g, group in enumerate(groups):
        targets[g, : len(group)] = [label_vocabulary.id(inst.target.label) for inst in group]
        plate[g, : len(group[0].items)] = [label_vocabulary.id(x) for x in group[0].labels]
    chosen, identified = resolve_targets(per_image.top_ids, plate, targets, rng)
    resolved = gather_detections(per_image, chosen)  # (n_images, width, k)

    instances = [inst for group in groups for inst in group]
    rows = np.array([g for g, group in enumerate(groups) for _ in group], dtype=np.int64)
    cols = np.array([j for group in groups for j in range(len(group))], dtype=np.int64)
    m1_outputs = OutputArrays(
        label_vocabulary, resolved.token_ids[rows, cols], resolved.confidences[rows, cols]
    )
    return instances, m1_outputs, identified[rows, cols]
