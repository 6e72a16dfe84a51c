"""biteask: decide when a robot driven by foundation models should ask its user for help.

The public API, following Sections II–IV of Palempalli et al., "Human-in-the-loop
Foundation Model Failure Recovery for Robot-Assisted Bite Acquisition":

>>> from biteask import Candidate, ModuleOutput, ConfidenceIntervals, Rule1a
>>> rule = Rule1a(ConfidenceIntervals(93.62, 12.51, 5.82, 11.66), epsilon=0.4)
>>> answer = ModuleOutput((Candidate("banana", 62.0), Candidate("pineapple", 30.0)))
>>> rule.decide([answer], workload=0.35).queried
True
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from biteask.calibration import ConfidenceIntervals, SuccessRateIntervals
    from biteask.metrics import Confusion
    from biteask.outputs import Candidate, ModuleOutput
    from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
    from biteask.rules import (
        AlwaysQuery,
        Decision,
        NeverQuery,
        Rule,
        Rule1a,
        Rule1b,
        Rule2,
        describe_rule,
        resolve_rule,
    )
    from biteask.workload import DecayingWorkload, WorkloadModel

#: Where each public name lives. They are imported when first used (PEP 562), so that
#: ``import biteask.rules`` or ``import biteask.spec`` does not load the whole protocol.
_HOMES = {
    "ConfidenceIntervals": "biteask.calibration",
    "SuccessRateIntervals": "biteask.calibration",
    "Confusion": "biteask.metrics",
    "Candidate": "biteask.outputs",
    "ModuleOutput": "biteask.outputs",
    "ProtocolConfig": "biteask.protocol.run",
    "ProtocolResult": "biteask.protocol.run",
    "run_protocol": "biteask.protocol.run",
    "AlwaysQuery": "biteask.rules",
    "Decision": "biteask.rules",
    "NeverQuery": "biteask.rules",
    "Rule": "biteask.rules",
    "Rule1a": "biteask.rules",
    "Rule1b": "biteask.rules",
    "Rule2": "biteask.rules",
    "describe_rule": "biteask.rules",
    "resolve_rule": "biteask.rules",
    "DecayingWorkload": "biteask.workload",
    "WorkloadModel": "biteask.workload",
}


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'biteask' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


__version__ = "0.1.0"

__all__ = [
    "AlwaysQuery",
    "Candidate",
    "ConfidenceIntervals",
    "Confusion",
    "DecayingWorkload",
    "Decision",
    "ModuleOutput",
    "NeverQuery",
    "ProtocolConfig",
    "ProtocolResult",
    "Rule",
    "Rule1a",
    "Rule1b",
    "Rule2",
    "SuccessRateIntervals",
    "WorkloadModel",
    "__version__",
    "describe_rule",
    "resolve_rule",
    "run_protocol",
]
