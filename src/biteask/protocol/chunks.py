"""The metrics-only protocol's helpers: lazy splits, merged calibration data, spilled features.

A run with ``keep_tables=False`` reads its dishes one chunk at a time
(:class:`SplitView`), keeps of the calibration datasets only what the
intervals need (:func:`intervals_only`), and parks the calibration features
that the end-to-end pass needs again in a temporary file beyond a memory
budget (:class:`Spill`).
"""

from __future__ import annotations

import pickle
import tempfile
from collections.abc import Callable, Iterator, Sequence
from typing import IO

import numpy as np

from biteask.calibration import CalibrationData, ConfidenceIntervals, ModuleCalibration
from biteask.errors import BiteaskInputError
from biteask.foods import Dish
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.outputs import NO_TOKEN, FloatArray, OutputArrays
from biteask.protocol.simulation import SplitFeatures
from biteask.spec import Module, Split

NO_DECISIONS = Confusion(0, 0, 0, 0)
NO_OUTCOME = EndToEndOutcome(NO_DECISIONS, 0, 0)


class SplitView:
    """The dishes of one split of a sequence, read lazily each time it is iterated."""

    def __init__(self, dishes: Sequence[Dish], split: Split | str) -> None:
        self.dishes = dishes
        self.split = split

    def __iter__(self) -> Iterator[Dish]:
        return (dish for dish in self.dishes if dish.split == self.split)

    def __bool__(self) -> bool:
        return any(True for _ in self)

    def n_items(self) -> int:
        """Instances (plate images) in the split's dishes."""
        return sum(len(dish.images) for dish in self)


def module_calibration(data: CalibrationData, module: Module) -> ModuleCalibration:
    """The calibration dataset of ``module`` (what its rules are fitted on)."""
    return data.of(module)


def merge_calibrations(parts: Sequence[CalibrationData]) -> CalibrationData:
    """The calibration datasets of consecutive chunks of dishes as one."""
    if len(parts) == 1:
        return parts[0]

    def merge(data: Sequence[ModuleCalibration]) -> ModuleCalibration:
        width = max(d.outputs.token_ids.shape[-1] for d in data)
        outputs = OutputArrays(
            data[0].outputs.vocabulary,
            np.concatenate([_pad_rank(d.outputs.token_ids, width, NO_TOKEN) for d in data]),
            np.concatenate([_pad_rank(d.outputs.confidences, width, np.nan) for d in data]),
        )
        return ModuleCalibration(
            tuple(i for d in data for i in d.instance_ids),
            outputs,
            tuple(g for d in data for g in d.ground_truth),
            np.concatenate([d.identified for d in data]),
            ConfidenceIntervals.from_confidences(
                outputs.top_confidences, outputs.second_confidences
            ),
            _join_truth(data),
        )

    return _per_module(parts, merge)


def _join_truth(data: Sequence[ModuleCalibration]) -> FloatArray | None:
    """The chunks' truth confidences in order (None if a chunk has none)."""
    parts = [d.truth_confidences for d in data]
    present = [p for p in parts if p is not None]
    return np.concatenate(present) if len(present) == len(parts) else None


def intervals_only(parts: Sequence[CalibrationData]) -> CalibrationData:
    """The intervals over every chunk's calibration data, without the datasets.

    Each module keeps, as its "dataset", only the top and second confidences
    (as a two-column output with no token ids or instance ids), so merging
    chunks costs 16 bytes per entry; the intervals are computed exactly as
    from the full datasets. ``entries()`` of such data is empty. The truth
    confidences (conformal rules) and whether each answered entry was right
    (the calibration error of the confidences) are kept too.
    """

    def reduce(data: Sequence[ModuleCalibration]) -> ModuleCalibration:
        top = np.concatenate([d.outputs.top_confidences for d in data])
        second = np.concatenate([d.outputs.second_confidences for d in data])
        confidences = np.stack([top, second], axis=-1)
        ids = np.full(confidences.shape, NO_TOKEN, dtype=np.int64)
        return ModuleCalibration(
            (),
            OutputArrays(data[0].outputs.vocabulary, ids, confidences),
            (),
            np.concatenate([d.identified for d in data]),
            ConfidenceIntervals.from_confidences(top, second),
            _join_truth(data),
        )

    return _per_module(parts, reduce)


def _per_module(
    parts: Sequence[CalibrationData],
    join: Callable[[Sequence[ModuleCalibration]], ModuleCalibration],
) -> CalibrationData:
    """``join`` of every chunk's dataset, module by module."""
    modules = parts[0].modules
    return CalibrationData(
        *(join([p.datasets[k] for p in parts]) for k in range(len(modules))), modules=modules
    )


def _pad_rank(array: np.ndarray, width: int, fill: float) -> np.ndarray:
    missing = width - array.shape[-1]
    if missing == 0:
        return array
    return np.pad(array, [(0, 0)] * (array.ndim - 1) + [(0, missing)], constant_values=fill)


class Spill:
    """Features written to an anonymous temporary file, read back in the same order."""

    def __init__(self) -> None:
        self.file: IO[bytes] | None = None
        self.reading = False

    def put(self, features: dict[str, SplitFeatures]) -> None:
        """Append one chunk's features."""
        if self.file is None:
            # Made on first use: runs that fit in memory never touch the disk.
            # Closed by close(), which the lean run calls whatever happens.
            self.file = tempfile.TemporaryFile()  # noqa: SIM115
        pickle.dump(features, self.file, protocol=pickle.HIGHEST_PROTOCOL)

    def get(self) -> dict[str, SplitFeatures]:
        """The next chunk's features, in the order they were put."""
        assert self.file is not None, "nothing was spilled"
        if not self.reading:
            self.file.seek(0)
            self.reading = True
        features: dict[str, SplitFeatures] = pickle.load(self.file)
        return features

    def close(self) -> None:
        """Drop the file (if one was made)."""
        if self.file is not None:
            self.file.close()


def add_confusions(totals: list[Confusion], parts: Sequence[Confusion]) -> list[Confusion]:
    """Per-run confusions of two disjoint sets of dishes, together."""
    return [a + b for a, b in zip(totals, parts, strict=True)]


def add_outcomes(
    totals: list[EndToEndOutcome], parts: Sequence[EndToEndOutcome]
) -> list[EndToEndOutcome]:
    """Per-run end-to-end outcomes of two disjoint sets of dishes, together."""
    return [
        EndToEndOutcome(
            a.confusion + b.confusion, a.successes + b.successes, a.questions + b.questions
        )
        for a, b in zip(totals, parts, strict=True)
    ]


def check_splits(calibration: bool, test: bool) -> None:
    """A protocol needs calibration dishes (to tune ε) and test dishes (to judge)."""
    if not calibration:
        raise BiteaskInputError(
            "--dishes",
            "no calibration dishes: the protocol tunes ε on dishes with split = calibration",
        )
    if not test:
        raise BiteaskInputError(
            "--dishes", "no test dishes: the protocol evaluates on dishes with split = test"
        )
