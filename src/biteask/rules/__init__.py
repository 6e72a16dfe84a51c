"""Querying rules (Section III-B): given a module's outputs and the workload, ask or act.

A rule is a class, in the scikit-learn style: parameters in ``__init__``
(ε), ``fit(calibration)`` learning from the module's calibration data
(``intervals_``), one vectorised decision verb ``decide_many(features,
workload) -> Verdicts``, and ``decide(outputs, workload) -> Decision``, the
same code on one instance. Its name, title, colour and marker are class
attributes. Adding a rule is one file: subclass :class:`Rule` and name it
as ``module:Class`` (``--rules``, :class:`~biteask.protocol.run.ProtocolConfig`).

* ``NeverQuery`` — the paper's baseline: never asks.
* ``AlwaysQuery`` — asks every time (an upper bound on success, the worst workload).
* ``Rule1a`` — asks iff (c* ∉ I_TopConf or c* ∈ I_SecondTopConf) and w < ε.
* ``Rule1b`` — the same with c̄*, the mean top confidence over the batch.
* ``Rule2`` — asks iff G > w·ε, G = (s+ + σ+) − (s* − σ*).

Beyond the paper (``docs/rules.md``):

* ``Conformal`` — asks iff the split-conformal prediction set is not one candidate.
* ``ConformalJoint`` — the same with one calibration for the whole bite.
* ``ConformalOnline`` — ``Conformal`` whose calibration takes in the answers
  over a rolling window (no guarantee).
* ``WhichModule`` — asks none, m1, m2 or both, whichever minimises
  w·Σ costs + (1 − w)·(1 − expected success); ``AskBoth``, ``AskM1First``:
  the same objective over fewer options.
* ``AskAtRetry`` — asks iff attempt ≥ k (k swept like ε); ``NAME+retry``
  (:func:`with_retry`) — any rule on first attempts, asking at every retry.
* ``ExpectedCost`` — asks iff P(wrong) > cost_ratio · (1 + w), P(wrong)
  learned on the calibration set with a prior (cost_ratio swept like ε);
  ``ExpectedCostBite`` — the same planned for the whole bite: a retry's
  failure blamed on the module more likely wrong.

References, not for use with a person (``rules/reference.py``):

* ``Random`` — asks with probability p at each decision (the engine's seeded draws).
* ``Oracle`` — asks exactly when the module is wrong (the engine decides it).
* ``ThinnedOracle`` — the oracle at a random fraction f of the wrong answers.
* ``PerfectBlame`` — asks a module where it was at fault at the last attempt.
"""

from biteask.rules.base import (
    Decision,
    NotFittedError,
    PredictionSet,
    QueryRule,
    Rule,
    RuleTags,
    TimestepFeatures,
    Verdicts,
    check_epsilon,
    tags_of,
)
from biteask.rules.builtin import AlwaysQuery, NeverQuery, Rule1a, Rule1b, Rule2
from biteask.rules.check import CHECKS, RuleCheckError, check_rule
from biteask.rules.conformal import (
    AlphaSchedule,
    Conformal,
    ConformalJoint,
    ConformalOnline,
    conformal_quantile,
)
from biteask.rules.expected_cost import ExpectedCost
from biteask.rules.expected_cost_bite import ExpectedCostBite
from biteask.rules.history import HistoryArrays, ItemHistory
from biteask.rules.reference import Oracle, PerfectBlame, Random, ThinnedOracle
from biteask.rules.registry import (
    BEYOND_PAPER_RULES,
    BUILTIN_RULES,
    PAPER_RULES,
    REFERENCE_RULES,
    RULE_NAMES,
    RULE_TITLES,
    RuleInfo,
    build_rule,
    check_rule_class,
    describe_rule,
    make_rule,
    resolve_rule,
    rule_takes_epsilon,
)
from biteask.rules.retry import AskAtRetry, with_retry
from biteask.rules.runtime import RuleFault, check_verdicts, decide_checked
from biteask.rules.which_module import AskBoth, AskM1First, WhichModule

__all__ = [
    "BEYOND_PAPER_RULES",
    "BUILTIN_RULES",
    "CHECKS",
    "PAPER_RULES",
    "REFERENCE_RULES",
    "RULE_NAMES",
    "RULE_TITLES",
    "AlphaSchedule",
    "AlwaysQuery",
    "AskAtRetry",
    "AskBoth",
    "AskM1First",
    "Conformal",
    "ConformalJoint",
    "ConformalOnline",
    "Decision",
    "ExpectedCost",
    "ExpectedCostBite",
    "HistoryArrays",
    "ItemHistory",
    "NeverQuery",
    "NotFittedError",
    "Oracle",
    "PerfectBlame",
    "PredictionSet",
    "QueryRule",
    "Random",
    "Rule",
    "Rule1a",
    "Rule1b",
    "Rule2",
    "RuleCheckError",
    "RuleFault",
    "RuleInfo",
    "RuleTags",
    "ThinnedOracle",
    "TimestepFeatures",
    "Verdicts",
    "WhichModule",
    "build_rule",
    "check_epsilon",
    "check_rule",
    "check_rule_class",
    "check_verdicts",
    "conformal_quantile",
    "decide_checked",
    "describe_rule",
    "make_rule",
    "resolve_rule",
    "rule_takes_epsilon",
    "tags_of",
    "with_retry",
]
