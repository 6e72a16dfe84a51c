"""The paper's protocol (Section IV): calibrate, sweep ε, pick the best, test.

1. Build the calibration datasets and confidence intervals of m1 and m2 on the
   calibration dishes (Section II-A).
2. For every rule and module, simulate the calibration dishes at every ε of
   the grid (0.05 … 0.50).
3. Pick the best ε by nMCC, then SR; remaining ties go to the **smallest**
   ε by default (``tie_break="largest"`` flips it). The paper picks
   ε = 0.05 for Rule 2 in both modules, which on a flat calibration sweep
   only a smallest-ε tie-break gives; and ties are the rule, not the
   exception (several ε share the top nMCC and SR in most sweeps).
4. Simulate the test dishes at the best ε, per module, and end to end (both
   modules at their best ε; a timestep succeeds only if every module asked
   or was right, see :class:`~biteask.metrics.EndToEndOutcome`).

Samples: by default (``samples="shared"``) the model answers of a split are
drawn once and shared by every rule and ε, so rule comparisons are paired.
``samples="per-rule"`` draws fresh answers for each rule, as the paper did
(its Table I rows differ in ways shared samples cannot produce): rule k of
``rules`` reads trial block k of ``len(rules)·T·N_batch`` trials per instance.

Randomness: one ``numpy.random.Generator`` seeded with ``seed`` draws the
substitutes of the calibration set, then those of the calibration dishes'
simulation, then those of the test dishes' (a backend draws its own answers
from the same seed). The same seed gives the same tables and logs, byte for
byte.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from biteask.backends.base import Backend
from biteask.foods import Dish, FoodCatalog
from biteask.protocol.chunks import (
    Spill,
    SplitView,
    check_splits,
)
from biteask.protocol.config import (
    DEFAULT_SEED,
    EPSILON_GRID,
    SAMPLE_SHARING,
    TIE_BREAKS,
    Progress,
    ProtocolConfig,
    ProtocolResult,
    RuleSpec,
    SampleSharing,
    SplitKey,
    SweepPoint,
    TieBreak,
    progress_steps,
    select_best,
)
from biteask.protocol.metrics_only import metrics_only
from biteask.protocol.runner import ProtocolRun
from biteask.protocol.with_tables import run_with_tables
from biteask.spec import Split
from biteask.workload import DecayingWorkload, WorkloadModel

__all__ = [
    "DEFAULT_SEED",
    "EPSILON_GRID",
    "KEPT_FEATURES_ITEMS",
    "SAMPLE_SHARING",
    "TIE_BREAKS",
    "Progress",
    "ProtocolConfig",
    "ProtocolResult",
    "RuleSpec",
    "SampleSharing",
    "SplitKey",
    "SplitView",
    "SweepPoint",
    "TieBreak",
    "progress_steps",
    "run_protocol",
    "select_best",
]

CALIBRATION, TEST = Split.CALIBRATION, Split.TEST
#: Calibration instances whose features a metrics-only run keeps in memory for its
#: end-to-end pass (about 1 KB each with shared samples); beyond, they are
#: spilled to a temporary file.
KEPT_FEATURES_ITEMS = 131_072


def run_protocol(
    backend: Backend,
    dishes: Sequence[Dish],
    catalog: FoodCatalog,
    config: ProtocolConfig | None = None,
    workload: WorkloadModel | None = None,
    progress: Progress | None = None,
    keep_tables: bool = True,
) -> ProtocolResult:
    """Run the paper's protocol on ``dishes`` with answers from ``backend``.

    ``progress(label, steps)`` is called as work is done (for progress bars).
    Each rule is built as ``cls(epsilon=ε)`` (or ``cls()``) and fitted on the
    module's calibration data, per module and ε.

    With ``keep_tables=False`` the result holds no decision tables and no
    samples (``tables == []``, ``samples == {}``), only the metrics: that is
    what a study of many seeds or a very large run needs. The samples are then
    drawn, turned into features and simulated one chunk of dishes at a time
    (``config.chunk_items``), so memory does not grow with the number of
    items; the numbers are the same as with ``keep_tables=True``. The
    calibration features wait for the end-to-end pass (which needs the best
    ε) in memory up to :data:`KEPT_FEATURES_ITEMS` instances, beyond that in
    an anonymous temporary file; the calibration datasets are reduced to
    their intervals.
    """
    config = config or ProtocolConfig()
    run = ProtocolRun(
        backend,
        catalog,
        config,
        workload or DecayingWorkload(),
        progress or (lambda _label, _steps: None),
        np.random.default_rng(config.seed),
        kept_features_items=KEPT_FEATURES_ITEMS,  # read when used: a test may patch it
    )
    if keep_tables:
        calibration_dishes = tuple(SplitView(dishes, CALIBRATION))
        test_dishes = tuple(SplitView(dishes, TEST))
        check_splits(bool(calibration_dishes), bool(test_dishes))
        run.calibrate(calibration_dishes, keep_datasets=True)
        return run_with_tables(run, calibration_dishes, test_dishes)
    # Dishes are read as they are needed, never all held at once: a lazy
    # sequence of a million items stays lazy.
    calibration_view, test_view = SplitView(dishes, CALIBRATION), SplitView(dishes, TEST)
    check_splits(bool(calibration_view), bool(test_view))
    run.calibrate(calibration_view, keep_datasets=False)
    spill = Spill()
    try:
        return metrics_only(run, calibration_view, test_view, spill)
    finally:
        spill.close()
