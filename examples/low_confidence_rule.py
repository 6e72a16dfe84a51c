"""A querying rule in one file: ask whenever the top confidence c* is below a threshold.

It ignores the workload (so it takes no ε and is not swept) and looks at one
trial per timestep, like Rule 1a. Use it from the command line by its file::

    biteask reproduce --rules baseline,rule_2,examples/low_confidence_rule.py:LowConfidence

or, with this folder on the import path, as ``low_confidence_rule:LowConfidence``;
in Python, pass the class: ``ProtocolConfig(rules=("baseline", LowConfidence))``.
"""

from __future__ import annotations

from biteask.outputs import FloatArray
from biteask.rules import Rule, TimestepFeatures, Verdicts


class LowConfidence(Rule):
    """Ask iff c* < ``threshold`` (percent), whatever the workload."""

    name = "low_confidence"  # its key in --rules, logs and results.json
    title = "LOW CONF"  # how tables and plot legends show it
    colour = "tab:purple"
    marker = "P"

    def __init__(self, threshold: float = 60.0) -> None:
        self.threshold = threshold

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """One verdict per instance; the quantities are written to the decision log."""
        asks = features.c_star < self.threshold
        return Verdicts(asks, {"c_star": features.c_star, **self.common(workload)})
