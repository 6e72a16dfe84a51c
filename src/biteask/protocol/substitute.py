"""The substitute rule of Section II-A: which of m1's detections answers for each target.

m1 names the food items on a plate image; a target item it named is
*identified* and answered by that detection, and a target it did not identify
gets a substitute by the paper's rule (see :func:`resolve_targets`).
"""

from __future__ import annotations

import numpy as np

from biteask.outputs import NO_TOKEN, BoolArray, IntArray, OutputArrays


def resolve_targets(
    detection_top_ids: IntArray,
    plate_label_ids: IntArray,
    target_label_ids: IntArray,
    rng: np.random.Generator,
) -> tuple[IntArray, BoolArray]:
    """Pick, for every target item, the m1 detection that stands for it.

    Arrays are batched over images (first axis):

    * ``detection_top_ids[n, d]`` — top token id of each detection
      (``NO_TOKEN`` for an unused slot);
    * ``plate_label_ids[n, p]`` — ground-truth labels on the plate (padded with
      ``NO_TOKEN``);
    * ``target_label_ids[n, m]`` — the targets to resolve, in order (padded).

    A target is *identified* when a detection's top token is its label; that
    detection stands for it. Otherwise, as Section II-A says, a substitute is
    drawn uniformly from the remaining *unmatched* detections of the image
    (those whose top token is no label on the plate, not yet used as a
    substitute for an earlier target); if none remain, a *matched* detection
    of the same image is reused (drawn uniformly). If the image has no
    detection at all, the result is ``-1``.

    Returns ``(detection_index[n, m], identified[n, m])``.
    """
    n, d = detection_top_ids.shape
    m = target_label_ids.shape[1]
    valid = detection_top_ids != NO_TOKEN
    on_plate = (detection_top_ids[:, :, None] == plate_label_ids[:, None, :]) & (
        plate_label_ids[:, None, :] != NO_TOKEN
    )
    matched = valid & on_plate.any(axis=2)
    used = np.zeros((n, d), dtype=bool)
    chosen = np.full((n, m), -1, dtype=np.int64)
    identified = np.zeros((n, m), dtype=bool)
    rows = np.arange(n)
    for j in range(m):
        target = target_label_ids[:, j]
        active = target != NO_TOKEN
        hits = valid & (detection_top_ids == target[:, None]) & active[:, None]
        found = hits.any(axis=1)
        first_hit = np.argmax(hits, axis=1)
        # One uniform key per detection: the available detection with the
        # largest key is a uniform draw among the available ones.
        keys = rng.random((n, d))
        pick = np.full(n, -1, dtype=np.int64)
        for pool in (valid & ~matched & ~used, valid & matched, valid):
            need = active & ~found & (pick < 0) & pool.any(axis=1)
            drawn = np.argmax(np.where(pool, keys, -1.0), axis=1)
            pick = np.where(need, drawn, pick)
        pick = np.where(found, first_hit, pick)
        substitute = active & ~found & (pick >= 0)
        used[rows[substitute], pick[substitute]] |= ~matched[rows[substitute], pick[substitute]]
        chosen[:, j] = np.where(active, pick, -1)
        identified[:, j] = found
    return chosen, identified


def gather_detections(detections: OutputArrays, index: IntArray) -> OutputArrays:
    """Select detections: ``detections`` is ``(..., d, k)``, ``index`` is ``(..., m)``.

    Returns ``(..., m, k)``; positions with index ``-1`` get an empty output
    (``NO_TOKEN``, NaN).
    """
    safe = np.maximum(index, 0)[..., None]
    ids = np.take_along_axis(detections.token_ids, safe, axis=-2)
    conf = np.take_along_axis(detections.confidences, safe, axis=-2)
    missing = (index < 0)[..., None]
    return OutputArrays(
        detections.vocabulary, np.where(missing, NO_TOKEN, ids), np.where(missing, np.nan, conf)
    )
