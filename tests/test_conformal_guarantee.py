"""The conformal guarantee, checked over seeds on the holdout split (issue 10).

On data exchangeable with the calibration set, a split-conformal set holds the
truth with probability ≥ 1 − α, so a first decision acts alone and wrong with
probability ≤ α. "Probability" is over the draw of the calibration set and of
the new item, so the check is on the mean over seeds: its 95% CI (Student t)
must reach 1 − α for coverage and α for the autonomous-error rate. Per module
for both conformal rules; end to end for the joint rule, whose one
calibration covers the whole bite (the per-module rule end to end has no
α-guarantee: two sets, each missing with probability ≤ α).
"""

from __future__ import annotations

import pytest

from biteask.protocol.run import ProtocolConfig
from biteask.study import StudyInfo, StudySpec, aggregate, run_seeds

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SEEDS = tuple(range(40))


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.2])
def test_coverage_and_autonomous_error_hold_on_holdout(alpha: float) -> None:
    config = ProtocolConfig(
        rules=("conformal", "conformal_joint"), alpha=alpha, holdout=True, epsilons=(0.05,)
    )
    spec = StudySpec(config=config)
    document = aggregate(StudyInfo(spec, SEEDS), run_seeds(spec, SEEDS))
    conformal = document["conformal"]
    assert conformal["splits"] == ["calibration", "test", "holdout"]
    cells = [
        conformal["modules"][m][r]["holdout"] for m in ("m1", "m2") for r in conformal["rules"]
    ]
    cells.append(conformal["end_to_end"]["conformal_joint"]["holdout"])
    for cell in cells:
        coverage, error = cell["coverage"], cell["autonomous_error"]
        assert coverage["n"] == len(SEEDS)
        assert coverage["mean_ci_high"] >= 1 - alpha, cell
        assert error["mean_ci_low"] <= alpha, cell
        # Acting alone and wrong needs a single set without the truth.
        assert error["mean"] <= 1 - coverage["mean"] + 1e-9
