"""Calibration data and intervals of Section II-A.

* :class:`ModuleCalibration`, :class:`CalibrationData` — the calibration
  datasets, one per module, as arrays, with their intervals (built from a
  backend by :func:`biteask.protocol.calibrate.build_calibration`).
* :class:`ConfidenceIntervals` — μ*, σ*, μ+, σ+ of the top and second
  confidences over a calibration dataset, and the closed intervals
  I_TopConf = [μ*−σ*, μ*+σ*] and I_SecondTopConf = [μ+−σ+, μ++σ+] used by
  Rules 1a and 1b.
* :class:`SuccessRateIntervals` — s*, σ*, s+, σ+ and the majority token of a
  batch of N_batch trials, and I_TopSucc, I_SecondTopSucc used by Rule 2.
* :class:`ExecutionTrials`, :class:`DetectorFit` — the robot's own
  calibration: right bites carried out and counted, with their food-on-fork
  reports (drawn by :mod:`biteask.robot.execution_trials`).

Standard deviations are population standard deviations (ddof = 0), for the
confidences as for the binary successes. A missing second candidate counts
as confidence 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from biteask.outputs import (
    NO_TOKEN,
    BoolArray,
    FloatArray,
    IntArray,
    ModuleOutput,
    OutputArrays,
    Vocabulary,
)
from biteask.spec import MODULES, Module, module_named

#: Slack for the closed-interval tests: confidences have two decimals, and
#: μ ± σ computed in floating point may land 1e-14 off a decimal boundary.
INTERVAL_TOLERANCE = 1e-9


@dataclass(frozen=True, slots=True)
class CalibrationEntry:
    """One calibration entry: an instance, the output standing for it, the truth."""

    instance_id: str
    output: ModuleOutput
    ground_truth: str
    identified: bool


@dataclass(frozen=True, slots=True)
class ConfidenceIntervals:
    """Instance-independent confidence intervals of one module (Section II-A).

    >>> ci = ConfidenceIntervals(93.62, 12.51, 5.82, 11.66)
    >>> ci.in_top(81.12), ci.in_top(81.10), ci.in_second(17.48)
    (True, False, True)
    """

    top_mean: float
    top_std: float
    second_mean: float
    second_std: float
    n_entries: int = 0

    @classmethod
    def from_confidences(
        cls, top: Sequence[float] | FloatArray, second: Sequence[float] | FloatArray
    ) -> ConfidenceIntervals:
        """μ and population σ of top and second confidences (NaN second → 0)."""
        top_arr = np.asarray(top, dtype=np.float64)
        second_arr = np.nan_to_num(np.asarray(second, dtype=np.float64), nan=0.0)
        if top_arr.size == 0:
            raise ValueError("cannot compute confidence intervals from an empty calibration set")
        if top_arr.shape != second_arr.shape:
            raise ValueError("top and second confidences must pair up")
        return cls(
            float(np.mean(top_arr)),
            float(np.std(top_arr)),
            float(np.mean(second_arr)),
            float(np.std(second_arr)),
            int(top_arr.size),
        )

    @classmethod
    def from_entries(cls, entries: Sequence[CalibrationEntry]) -> ConfidenceIntervals:
        """The intervals of a calibration dataset."""
        top = [e.output.top.confidence for e in entries]
        second = [e.output.second.confidence if e.output.second else 0.0 for e in entries]
        return cls.from_confidences(top, second)

    @property
    def top_interval(self) -> tuple[float, float]:
        """I_TopConf = [μ* − σ*, μ* + σ*]."""
        return (self.top_mean - self.top_std, self.top_mean + self.top_std)

    @property
    def second_interval(self) -> tuple[float, float]:
        """I_SecondTopConf = [μ+ − σ+, μ+ + σ+]."""
        return (self.second_mean - self.second_std, self.second_mean + self.second_std)

    def in_top(self, confidence: float) -> bool:
        """Whether ``confidence`` lies in the closed I_TopConf."""
        return bool(in_closed(np.asarray(confidence), self.top_interval))

    def in_second(self, confidence: float) -> bool:
        """Whether ``confidence`` lies in the closed I_SecondTopConf."""
        return bool(in_closed(np.asarray(confidence), self.second_interval))

    def as_dict(self) -> dict[str, float | int]:
        """Plain numbers for reports."""
        return {
            "top_mean": round(self.top_mean, 2),
            "top_std": round(self.top_std, 2),
            "second_mean": round(self.second_mean, 2),
            "second_std": round(self.second_std, 2),
            "n_entries": self.n_entries,
        }


def in_closed(values: FloatArray, interval: tuple[float, float]) -> BoolArray:
    """Elementwise membership of a closed interval (with :data:`INTERVAL_TOLERANCE`)."""
    low, high = interval
    result: BoolArray = (values >= low - INTERVAL_TOLERANCE) & (values <= high + INTERVAL_TOLERANCE)
    return result


@dataclass(frozen=True)
class BatchStatistics:
    """Per-batch statistics of N trials, vectorised over leading axes.

    ``majority`` is the majority top token id; ``s_top``/``sigma_top`` the
    success rate of the top choice against it and its population standard
    deviation; ``s_second``/``sigma_second`` the same for the second choice;
    ``mean_top`` the mean top confidence (Rule 1b's c̄*).
    """

    majority: IntArray
    s_top: FloatArray
    sigma_top: FloatArray
    s_second: FloatArray
    sigma_second: FloatArray
    mean_top: FloatArray


def majority_ids(top_ids: IntArray) -> IntArray:
    """Majority token id along the last axis; ties go to the tied id seen first.

    ``NO_TOKEN`` entries never win unless every trial is empty.
    """
    eq = top_ids[..., :, None] == top_ids[..., None, :]
    counts = np.where(top_ids == NO_TOKEN, 0, eq.sum(axis=-2))
    # argmax returns the first maximum: the earliest trial of the most common id.
    best = np.argmax(counts, axis=-1)
    result: IntArray = np.take_along_axis(top_ids, best[..., None], axis=-1)[..., 0]
    return result


def batch_statistics(batch: OutputArrays) -> BatchStatistics:
    """Success-rate statistics of trials along the second-to-last axis of ``batch``.

    ``batch`` has shape ``(..., n_trials, k)``.
    """
    top = batch.top_ids
    second = batch.second_ids
    majority = majority_ids(top)
    top_success = (top == majority[..., None]) & (top != NO_TOKEN)
    second_success = (second == majority[..., None]) & (second != NO_TOKEN)
    s_top = top_success.mean(axis=-1)
    s_second = second_success.mean(axis=-1)
    top_conf = np.nan_to_num(batch.top_confidences, nan=0.0)
    return BatchStatistics(
        majority=majority,
        s_top=s_top,
        sigma_top=np.sqrt(s_top * (1.0 - s_top)),
        s_second=s_second,
        sigma_second=np.sqrt(s_second * (1.0 - s_second)),
        mean_top=top_conf.mean(axis=-1),
    )


@dataclass(frozen=True, slots=True)
class SuccessRateIntervals:
    """Instance-specific success-rate intervals from N_batch trials (Section II-A).

    >>> from biteask.outputs import Candidate
    >>> skewer = ModuleOutput((Candidate("skewer", 80.0), Candidate("scoop", 15.0)))
    >>> scoop = ModuleOutput((Candidate("scoop", 55.0), Candidate("skewer", 40.0)))
    >>> sr = SuccessRateIntervals.from_outputs([skewer] * 8 + [scoop] * 2)
    >>> sr.majority_token, sr.s_top, sr.s_second, round(sr.sigma_top, 4)
    ('skewer', 0.8, 0.2, 0.4)
    """

    majority_token: str
    s_top: float
    sigma_top: float
    s_second: float
    sigma_second: float
    n_trials: int

    @classmethod
    def from_outputs(cls, outputs: Sequence[ModuleOutput]) -> SuccessRateIntervals:
        """Statistics of one batch of trials on one instance."""
        if not outputs:
            raise ValueError("success-rate intervals need at least one trial (N_batch >= 1)")
        arrays = OutputArrays.from_outputs(outputs, Vocabulary())
        stats = batch_statistics(
            OutputArrays(arrays.vocabulary, arrays.token_ids[None], arrays.confidences[None])
        )
        return cls(
            majority_token=arrays.vocabulary.token(int(stats.majority[0])),
            s_top=float(stats.s_top[0]),
            sigma_top=float(stats.sigma_top[0]),
            s_second=float(stats.s_second[0]),
            sigma_second=float(stats.sigma_second[0]),
            n_trials=len(outputs),
        )

    @property
    def top_interval(self) -> tuple[float, float]:
        """I_TopSucc = [s* − σ*, s* + σ*]."""
        return (self.s_top - self.sigma_top, self.s_top + self.sigma_top)

    @property
    def second_interval(self) -> tuple[float, float]:
        """I_SecondTopSucc = [s+ − σ+, s+ + σ+]."""
        return (self.s_second - self.sigma_second, self.s_second + self.sigma_second)

    @property
    def gap(self) -> float:
        """Rule 2's G = (s+ + σ+) − (s* − σ*): how far the two intervals overlap."""
        arrays = [
            np.array([v]) for v in (self.s_top, self.sigma_top, self.s_second, self.sigma_second)
        ]
        return float(gap_value(*arrays)[0])


def gap_value(
    s_top: FloatArray, sigma_top: FloatArray, s_second: FloatArray, sigma_second: FloatArray
) -> FloatArray:
    """G = (s+ + σ+) − (s* − σ*) elementwise, rounded to 12 decimals against float noise."""
    result: FloatArray = np.round((s_second + sigma_second) - (s_top - sigma_top), 12)
    return result


@dataclass(frozen=True)
class ModuleCalibration:
    """One module's calibration dataset, as arrays, and its confidence intervals.

    Row r is the instance ``instance_ids[r]``: the ranked output that stands
    for it (``outputs``, shape ``(n, k)``), its ground truth, and whether the
    output was right (for m1: whether the target was identified).
    """

    instance_ids: tuple[str, ...]
    outputs: OutputArrays
    ground_truth: tuple[str, ...]
    identified: BoolArray
    intervals: ConfidenceIntervals
    #: The model's confidence in the truth, per calibration instance *before*
    #: unanswered rows are dropped (0 where the truth is not a candidate, as
    #: where the model gave no answer at all): what conformal rules calibrate
    #: on. Instance r of m1 and of m2 are the same target, so the two arrays
    #: pair up (one calibration for a whole bite). None when not computed.
    truth_confidences: FloatArray | None = None

    @property
    def truth_scores(self) -> FloatArray:
        """The conformal scores 1 − c/100 of every instance (c: the truth's confidence)."""
        if self.truth_confidences is None:
            raise ValueError("this calibration dataset has no truth confidences")
        result: FloatArray = 1.0 - self.truth_confidences / 100.0
        return result

    @classmethod
    def from_arrays(
        cls,
        instance_ids: Sequence[str],
        outputs: OutputArrays,
        ground_truth: Sequence[str],
        identified: BoolArray,
    ) -> ModuleCalibration:
        """Keep the rows with an answer and compute the intervals over them."""
        answered = outputs.top_ids != NO_TOKEN
        if not answered.any():
            raise ValueError(
                "the calibration set is empty: the model gave no answer on any calibration image"
            )
        kept = np.flatnonzero(answered)
        arrays = OutputArrays(
            outputs.vocabulary, outputs.token_ids[kept], outputs.confidences[kept]
        )
        return cls(
            tuple(instance_ids[int(i)] for i in kept),
            arrays,
            tuple(ground_truth[int(i)] for i in kept),
            identified[kept],
            ConfidenceIntervals.from_confidences(arrays.top_confidences, arrays.second_confidences),
            truth_confidence(outputs, ground_truth),
        )

    def entries(self) -> tuple[CalibrationEntry, ...]:
        """The dataset as :class:`CalibrationEntry` objects."""
        return tuple(
            CalibrationEntry(iid, self.outputs.output(r), truth, bool(self.identified[r]))
            for r, (iid, truth) in enumerate(zip(self.instance_ids, self.ground_truth, strict=True))
        )


def truth_confidence(outputs: OutputArrays, truth: Sequence[str]) -> FloatArray:
    """Per row of ``outputs`` (shape ``(n, k)``), the confidence of its true token; 0 if absent.

    A truth the vocabulary has never seen is absent from every answer (the
    vocabulary is read, not grown).
    """
    known = set(outputs.vocabulary.tokens)
    ids = np.array(
        [outputs.vocabulary.id(t) if t in known else NO_TOKEN for t in truth], dtype=np.int64
    )
    match = (outputs.token_ids == ids[:, None]) & (ids[:, None] != NO_TOKEN)
    found = np.where(match, np.nan_to_num(outputs.confidences, nan=0.0), 0.0)
    result: FloatArray = found.max(axis=-1) if found.shape[-1] else np.zeros(len(ids))
    return result


#: Reports are kept this far inside (0, 1) where a density is read.
REPORT_EDGE = 1e-6


@dataclass(frozen=True)
class DetectorFit:
    """How the food-on-fork detector reads a full fork and an empty one: Beta(a, b) each.

    Fitted by the method of moments on the robot's own trials (module doc).
    ``likelihood_ratio(r, q)`` is how much a report r after a failed bite
    favours "the first module's label was wrong" over "it was right": a wrong
    label leaves food on the fork with probability q (the wrong item was
    picked up), a right one whose bite failed leaves the fork empty, so the
    ratio is q · f_full(r)/f_empty(r) + (1 − q).

    >>> fit = DetectorFit((8.0, 2.0), (2.0, 8.0))
    >>> [round(float(fit.likelihood_ratio(np.array([r]), 0.5)[0]), 4) for r in (0.6, 0.5, 0.1)]
    [6.1953, 1.0, 0.5]
    """

    full: tuple[float, float]
    empty: tuple[float, float]

    @classmethod
    def of(cls, reports: FloatArray, on_fork: BoolArray) -> DetectorFit | None:
        """The fit on ``reports`` (full where ``on_fork``); None without two distinct of each."""
        pairs = []
        for kind in (on_fork, ~on_fork):
            values = reports[kind & np.isfinite(reports)]
            if values.size < 2:
                return None
            mean, var = float(values.mean()), float(values.var())
            if not var > 0.0 or not 0.0 < mean < 1.0:
                return None
            common = mean * (1.0 - mean) / var - 1.0
            if not common > 0.0:
                return None
            pairs.append((mean * common, (1.0 - mean) * common))
        return cls(pairs[0], pairs[1])

    def likelihood_ratio(self, reports: FloatArray, wrong_item_on_fork: float) -> FloatArray:
        """q · f_full(r)/f_empty(r) + (1 − q) per report; 1 where there is none (NaN)."""
        # Imported here, not at the top: scipy.stats costs ~1 s of every CLI start.
        from scipy import stats

        known = np.isfinite(reports)
        r = np.clip(np.where(known, reports, 0.5), REPORT_EDGE, 1.0 - REPORT_EDGE)
        log_ratio = stats.beta.logpdf(r, *self.full) - stats.beta.logpdf(r, *self.empty)
        ratio = np.exp(np.clip(log_ratio, -700.0, 700.0))
        q = wrong_item_on_fork
        out: FloatArray = np.where(known, q * ratio + (1.0 - q), 1.0)
        return out


@dataclass(frozen=True)
class ExecutionTrials:
    """Right bites the robot carried out: each one's action and food, and whether it landed."""

    actions: tuple[str, ...]
    foods: tuple[str, ...]
    succeeded: BoolArray
    #: Each trial's food-on-fork report (None: the robot reports none).
    reports: FloatArray | None = None

    def __post_init__(self) -> None:
        if not len(self.actions) == len(self.foods) == self.succeeded.size:
            raise ValueError("every execution trial needs an action, a food and an outcome")
        if self.reports is not None and self.reports.shape != self.succeeded.shape:
            raise ValueError("every execution trial needs its report, or none has one")

    def detector(self) -> DetectorFit | None:
        """How the detector reads a full and an empty fork, from these trials (or None)."""
        return None if self.reports is None else DetectorFit.of(self.reports, self.succeeded)

    def success_rates(self) -> dict[str, float]:
        """Per action tried: (successes + 1) / (trials + 2), the posterior mean (module doc)."""
        actions = np.array(self.actions, dtype=object)
        rates: dict[str, float] = {}
        for action in dict.fromkeys(self.actions):
            landed = self.succeeded[actions == action]
            rates[action] = (float(landed.sum()) + 1.0) / (landed.size + 2.0)
        return rates


@dataclass(frozen=True, init=False)
class CalibrationData:
    """The calibration dataset and confidence intervals of every module, upstream first.

    ``CalibrationData(m1, m2)`` holds the paper's two; a longer pipeline names
    its modules: ``CalibrationData(m1, m2, m3, modules=pipeline)``.
    ``executions`` is the robot's own calibration, right bites carried out and
    counted (:mod:`biteask.robot.execution_trials`; None: none was run, as
    without an execution table).
    """

    datasets: tuple[ModuleCalibration, ...]
    modules: tuple[Module, ...]
    executions: ExecutionTrials | None

    def __init__(
        self,
        *datasets: ModuleCalibration,
        modules: tuple[Module, ...] | None = None,
        executions: ExecutionTrials | None = None,
    ) -> None:
        modules = MODULES if modules is None else modules
        if len(datasets) != len(modules):
            names = ", ".join(m.name for m in modules)
            raise ValueError(f"{len(datasets)} calibration datasets for the modules {names}")
        object.__setattr__(self, "datasets", datasets)
        object.__setattr__(self, "modules", modules)
        object.__setattr__(self, "executions", executions)

    def with_executions(self, executions: ExecutionTrials | None) -> CalibrationData:
        """The same datasets with the robot's own calibration ``executions``."""
        return CalibrationData(*self.datasets, modules=self.modules, executions=executions)

    @property
    def m1(self) -> ConfidenceIntervals:
        """m1's intervals."""
        return self.intervals("m1")

    @property
    def m2(self) -> ConfidenceIntervals:
        """m2's intervals."""
        return self.intervals("m2")

    @property
    def m1_entries(self) -> tuple[CalibrationEntry, ...]:
        """m1's calibration entries."""
        return self.of("m1").entries()

    @property
    def m2_entries(self) -> tuple[CalibrationEntry, ...]:
        """m2's calibration entries."""
        return self.of("m2").entries()

    def of(self, module: Module | str) -> ModuleCalibration:
        """The calibration dataset of ``module`` (an unknown name is a ValueError)."""
        return self.datasets[self.modules.index(module_named(module, self.modules))]

    def intervals(self, module: Module | str) -> ConfidenceIntervals:
        """The intervals of ``module``."""
        return self.of(module).intervals
