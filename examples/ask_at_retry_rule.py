"""A querying rule in one file that reads the item's history: ask at any retry.

The first attempt at an item acts alone; once an attempt has failed
(``attempt >= 2``), the robot asks. The strongest signal the robot has, that
the last try missed, is a feature like any other (``features.attempt``,
``features.failures``, ``features.asked``, ``features.upstream_asked``), filled
the same way by ``reproduce``, ``study`` and a live ``session``::

    biteask reproduce --rules baseline,rule_2,examples/ask_at_retry_rule.py:AskAtRetry
    biteask session --rule-m1 examples/ask_at_retry_rule.py:AskAtRetry ...

Check it as any rule author should: ``biteask.rules.check_rule(AskAtRetry)``.
"""

from __future__ import annotations

import numpy as np

from biteask.outputs import FloatArray
from biteask.rules import Rule, TimestepFeatures, Verdicts


class AskAtRetry(Rule):
    """Ask iff this is a retry of the item (attempt ≥ ``from_attempt``), whatever the workload."""

    # The built-in ``ask_at_retry`` (its k swept like ε) is this rule grown up.
    name = "example_ask_at_retry"
    title = "ASK AT RETRY (EXAMPLE)"
    colour = "tab:gray"
    marker = "x"

    def __init__(self, from_attempt: int = 2) -> None:
        self.from_attempt = from_attempt

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """One verdict per instance; ``attempt`` is logged with c*."""
        if features.attempt is None:
            raise ValueError(f"{self.name} needs the item's history (features.attempt)")
        asks = features.attempt >= self.from_attempt
        quantities = {"c_star": features.c_star, "attempt": features.attempt.astype(np.float64)}
        return Verdicts(asks, {**quantities, **self.common(workload)})
