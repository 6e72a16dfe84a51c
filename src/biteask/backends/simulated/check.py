"""How the simulator compares with the paper, as means over many seeds.

One seed is one draw of a whole world (which image-items are systematically
wrong, every call's noise), and the paper is one such draw of GPT-4o's. A
profile is judged by the **mean over seeds** of each statistic, never by
one chosen seed. The targets (from ``paper-tables.json``, Tables I and II
and Section II-A):

* the eight calibration statistics μ*, σ*, μ+, σ+ of m1 and m2, within ±2
  points of the paper's;
* the baseline's (never ask) SR per module on the calibration and test
  dishes, within ±0.08;
* **persistence**: of the items the baseline gets wrong at the first
  timestep, the share still wrong at every later timestep (so wrong at all
  T = 5), within ±0.2. Every m2 failure in the paper is persistent (Table I:
  FN = 20 = 4 items × 5 timesteps on both splits). m1 on the test dishes:
  FN 18, TN 13 over 16 items, so 13 items succeed, 3 never do (15 FN) and 3
  FN fall on items that later recover — on 1 to 3 items, so 4 to 6 items are
  wrong at first, of which 3 persist: 0.50–0.75. m1 on the calibration
  dishes has 14 TN and no FN: no item is wrong at first, so the share is
  undefined; its target is the *count* of items wrong at first, 0 (within
  +0.5 on average, which the SR target of 1.00 ± 0.08 needs anyway).

A seed where no item is wrong at first has no persistence share; the mean
is over the seeds that have one (their number is reported).

Two kinds of targets say whether the confidences carry the signal the
paper's did (issue 17), not just its averages:

* **AUROC**: on the test dishes, first attempts (timestep 1, trial 0), the
  AUROC of −c* as a score for "this answer is wrong", per module, between
  0.55 and 0.80 (the paper's GPT-4o flagged some of its errors, not all:
  Rule 1a on m1 caught 2 of 11 wrong timesteps and 3 of 14 right ones);
* **paper's cells**: at the paper's ε, Rules 1a and 2 on the test dishes,
  per module: the share of seeds whose balanced accuracy
  ``(TP/(TP+FN) + TN/(TN+FP)) / 2`` matches or beats the paper's cell of
  Table I, at least 0.20 — the paper's point is an ordinary draw of the
  simulator, not a lucky one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from biteask.backends.simulated.backend import SimulatedBackend, SimulatorProfile
from biteask.foods import Dish, FoodCatalog
from biteask.metrics import Confusion
from biteask.outputs import FloatArray
from biteask.protocol.config import split_key
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.simulation import DecisionTable
from biteask.report.folder import paper_tables
from biteask.spec import M1, M2, MODULES, Mode, Split

STATISTICS = ("top_mean", "top_std", "second_mean", "second_std")
STATISTIC_NAMES = {"top_mean": "μ*", "top_std": "σ*", "second_mean": "μ+", "second_std": "σ+"}
SPLITS: tuple[Split, ...] = tuple(Split)
#: The rules whose paper cells a profile must reach (Table I, test dishes).
CELL_RULES = ("rule_1a", "rule_2")
AUROC_BAND = (0.55, 0.80)
CELL_SHARE = 0.20
#: The AUROC band each built-in profile is made for (``paper``'s is :data:`AUROC_BAND`).
AUROC_BANDS: dict[str, tuple[float, float]] = {
    "paper": AUROC_BAND,
    "confident-errors": (0.45, 0.55),
    "informative": (0.85, 1.0),
    # paper's answers, plus a robot that fumbles (its [execution] table touches no answer).
    "paper-slips": AUROC_BAND,
}


@dataclass(frozen=True)
class Target:
    """One statistic the simulator should match on average: the paper's value and a band."""

    key: str
    label: str
    paper: float
    low: float
    high: float
    paper_text: str

    def holds(self, mean: float) -> bool:
        """Whether a mean over seeds lands in the band."""
        return self.low - 1e-9 <= mean <= self.high + 1e-9


def paper_targets(
    tables: Mapping[str, Any], auroc_band: tuple[float, float] = AUROC_BAND
) -> list[Target]:
    """The targets of the module docstring, from the paper's tables.

    ``auroc_band`` replaces the paper's AUROC band (for a profile made to
    miss it on purpose, see :data:`AUROC_BANDS`).
    """
    out: list[Target] = []
    for module in (m.name for m in MODULES):
        paper = tables["calibration_intervals"][module]
        for stat in STATISTICS:
            value = float(paper[stat])
            out.append(
                Target(
                    f"{module}.{stat}",
                    f"{module} {STATISTIC_NAMES[stat]}",
                    value,
                    value - 2.0,
                    value + 2.0,
                    f"{value:.2f}",
                )
            )
    for module in (m.name for m in MODULES):
        for split in SPLITS:
            row = tables["modules"][module]["baseline"][split]
            # SR from the counts, not the rounded SR column: 13/31 = 0.419.
            sr = (row["TP"] + row["FP"] + row["TN"]) / (
                row["TP"] + row["FP"] + row["TN"] + row["FN"]
            )
            out.append(
                Target(
                    f"{module}.sr.{split}",
                    f"{module} baseline SR ({split})",
                    sr,
                    sr - 0.08,
                    sr + 0.08,
                    f"{sr:.3f}",
                )
            )
    # Persistence, worked out from Table I in the module docstring.
    m1, m2 = M1.name, M2.name
    out.append(Target(f"{m1}.wrong_first.calibration", f"{m1} wrong at t=1 (calibration)",
                      0.0, 0.0, 0.5, "0 items"))  # fmt: skip
    out.append(
        Target(f"{m1}.persistence.test", f"{m1} persistence (test)", 0.625, 0.3, 0.95, "0.50–0.75")
    )
    for split in SPLITS:
        out.append(
            Target(
                f"{m2}.persistence.{split}", f"{m2} persistence ({split})", 1.0, 0.8, 1.0, "1.00"
            )
        )
    out += auroc_targets(*auroc_band)
    out += cell_targets(tables)
    return out


def auroc_targets(low: float, high: float) -> list[Target]:
    """First-attempt AUROC of −c* for "wrong" on the test dishes, per module, in [low, high]."""
    return [
        Target(f"{m.name}.auroc.test", f"{m.name} AUROC −c* vs wrong (test)", math.nan,
               low, high, "—")
        for m in MODULES
    ]  # fmt: skip


def cell_targets(tables: Mapping[str, Any]) -> list[Target]:
    """Per module and rule of :data:`CELL_RULES`: share of seeds reaching the paper's cell."""
    out = []
    for module in (m.name for m in MODULES):
        for rule in CELL_RULES:
            cell = tables["modules"][module][rule]
            paper = balanced_accuracy(_confusion(cell["test"]))
            out.append(
                Target(
                    f"{module}.{rule}.reaches_paper",
                    f"{module} {rule} ε={cell['best_epsilon']:g} ≥ paper",
                    paper,
                    CELL_SHARE,
                    1.0,
                    f"bal {paper:.3f}",
                )
            )
    return out


def _confusion(row: Mapping[str, int]) -> Confusion:
    return Confusion(tp=row["TP"], tn=row["TN"], fp=row["FP"], fn=row["FN"])


def balanced_accuracy(c: Confusion) -> float:
    """``(TP/(TP+FN) + TN/(TN+FP)) / 2``; a side with no decisions counts 0.5."""
    tpr = c.tp / (c.tp + c.fn) if c.tp + c.fn else 0.5
    tnr = c.tn / (c.tn + c.fp) if c.tn + c.fp else 0.5
    return (tpr + tnr) / 2.0


def first_attempt_auroc(result: ProtocolResult, module: str, split: Split) -> float:
    """AUROC of −c* (trial 0, first timestep) as a score for "the answer is wrong".

    Mann–Whitney's U over (wrong, right) pairs, ties counting one half (what
    ``sklearn.metrics.roc_auc_score`` gives); NaN when every answer is right or
    every one wrong.
    """
    # Imported here, not at the top: scipy.stats costs ~1 s of every CLI start.
    from scipy import stats

    features = result.samples[split_key(split)].features(module)
    score = -np.asarray(features.features.c_star[:, 0], dtype=np.float64)
    wrong = ~np.asarray(features.correct_single[:, 0], dtype=bool)
    n_wrong, n_right = int(wrong.sum()), int((~wrong).sum())
    if n_wrong == 0 or n_right == 0:
        return math.nan
    u = stats.mannwhitneyu(score[wrong], score[~wrong], alternative="two-sided").statistic
    return float(u) / (n_wrong * n_right)


def baseline_table(result: ProtocolResult, module: str, split: str) -> DecisionTable:
    """The baseline's per-module decision table of ``module`` on ``split``."""
    for table in result.tables:
        if (table.mode, table.module, table.rule, table.split) == (
            Mode.MODULE,
            module,
            "baseline",
            split,
        ):
            return table
    raise ValueError(f"no baseline table for {module} on the {split} dishes")


def persistence(table: DecisionTable, max_timesteps: int) -> tuple[int, int]:
    """(items wrong at the first timestep, of those wrong at all ``max_timesteps``).

    An item is one (dish, position); the baseline never asks, so an item is
    wrong at every timestep exactly when it has ``max_timesteps`` rows and
    none of them is correct.
    """
    item = table.dish * (int(table.position.max(initial=0)) + 1) + table.position
    first = table.timestep == 1
    wrong_first = set(item[first & ~table.correct].tolist())
    rows = np.bincount(item)
    rights = np.bincount(item, weights=table.correct.astype(np.float64), minlength=len(rows))
    persistent = {i for i in wrong_first if rows[i] == max_timesteps and rights[i] == 0}
    return len(wrong_first), len(persistent)


def measure_result(result: ProtocolResult) -> dict[str, float]:
    """Every baseline target's statistic on one protocol run (NaN where undefined)."""
    out: dict[str, float] = {}
    for module in (m.name for m in MODULES):
        out[f"{module}.auroc.test"] = first_attempt_auroc(result, module, Split.TEST)
        ci = result.calibration.intervals(module)
        for stat in STATISTICS:
            out[f"{module}.{stat}"] = float(getattr(ci, stat))
        for split in SPLITS:
            out[f"{module}.sr.{split}"] = result.confusion(module, "baseline", split).success_rate
            wrong, persistent = persistence(
                baseline_table(result, module, split), result.config.settings.max_timesteps
            )
            out[f"{module}.wrong_first.{split}"] = float(wrong)
            out[f"{module}.persistence.{split}"] = persistent / wrong if wrong else math.nan
    return out


def measure_seed(
    catalog: FoodCatalog,
    dishes: Sequence[Dish],
    seed: int,
    profile: SimulatorProfile | None = None,
    difficulty_scale: float = 1.0,
    temperature_scale: float = 1.0,
    cells: bool = True,
) -> dict[str, float]:
    """Run the protocol (baseline only, per module) at ``seed`` and measure it.

    With ``cells``, also Rules 1a and 2 at the paper's ε (:func:`measure_cells`).
    """
    backend = SimulatedBackend(catalog, profile, seed, difficulty_scale, temperature_scale)
    config = ProtocolConfig(rules=("baseline",), seed=seed, end_to_end=False)
    out = measure_result(run_protocol(backend, dishes, catalog, config))
    if cells:
        out.update(measure_cells(backend, catalog, dishes, seed, paper_tables()))
    return out


def measure_cells(
    backend: SimulatedBackend,
    catalog: FoodCatalog,
    dishes: Sequence[Dish],
    seed: int,
    tables: Mapping[str, Any],
) -> dict[str, float]:
    """Per module and rule of :data:`CELL_RULES`, at the paper's ε: 1.0 if the test
    dishes' balanced accuracy matches or beats the paper's cell, else 0.0."""
    out: dict[str, float] = {}
    for rule in CELL_RULES:
        by_epsilon: dict[float, list[str]] = {}
        for module in (m.name for m in MODULES):
            epsilon = float(tables["modules"][module][rule]["best_epsilon"])
            by_epsilon.setdefault(epsilon, []).append(module)
        for epsilon, modules in by_epsilon.items():
            config = ProtocolConfig(rules=(rule,), epsilons=(epsilon,), seed=seed, end_to_end=False)
            result = run_protocol(backend, dishes, catalog, config, keep_tables=False)
            for module in modules:
                paper = balanced_accuracy(_confusion(tables["modules"][module][rule]["test"]))
                got = balanced_accuracy(result.confusion(module, rule, Split.TEST))
                out[f"{module}.{rule}.reaches_paper"] = float(got >= paper - 1e-12)
    return out


def measure_seeds(
    catalog: FoodCatalog,
    dishes: Sequence[Dish],
    seeds: Iterable[int],
    profile: SimulatorProfile | None = None,
    cells: bool = True,
) -> dict[str, FloatArray]:
    """Every statistic, one value per seed (NaN where undefined)."""
    rows = [measure_seed(catalog, dishes, s, profile, cells=cells) for s in seeds]
    return {key: np.array([row[key] for row in rows]) for key in rows[0]}


@dataclass(frozen=True)
class Summary:
    """One target against the seeds: mean, 95% interval of the mean, pass or fail."""

    target: Target
    mean: float
    ci_low: float
    ci_high: float
    n: int

    @property
    def passed(self) -> bool:
        """Whether the mean lands in the target's band."""
        return self.n > 0 and self.target.holds(self.mean)


def summarize(targets: Sequence[Target], values: Mapping[str, FloatArray]) -> list[Summary]:
    """Mean and Student-t 95% interval of the mean per target (over defined seeds)."""
    # Imported here, not at the top: scipy.stats costs ~1 s of every CLI start.
    from scipy import stats

    out = []
    for target in targets:
        x = values[target.key]
        x = x[np.isfinite(x)]
        n = len(x)
        mean = float(x.mean()) if n else math.nan
        half = (
            float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
        )
        out.append(Summary(target, mean, mean - half, mean + half, n))
    return out


def format_summary(summaries: Sequence[Summary], n_seeds: int) -> str:
    """The summaries as a fixed-width table (one line per target)."""
    lines = [
        f"{'target':34} {'paper':>10} {'mean':>8} {'95% CI of the mean':>20} {'seeds':>6}  result",
    ]
    for s in summaries:
        t = s.target
        ci = f"[{s.ci_low:.3f}, {s.ci_high:.3f}]"
        band = f"(band {_short(t.low)}…{_short(t.high)})"
        lines.append(
            f"{t.label:34} {t.paper_text:>10} {s.mean:8.3f} {ci:>20} {s.n:>6}  "
            f"{'PASS' if s.passed else 'FAIL'} {band}"
        )
    lines.append(f"over {n_seeds} seeds; persistence is averaged over the seeds that define it")
    return "\n".join(lines)


def _short(value: float) -> str:
    """A band edge with at most three decimals and no trailing zeros."""
    return f"{value:.3f}".rstrip("0").rstrip(".")
