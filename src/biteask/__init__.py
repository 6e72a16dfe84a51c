"""biteask: decide when a robot driven by foundation models should ask its user for help.

The public API, following Sections II–IV of Palempalli et al., "Human-in-the-loop
Foundation Model Failure Recovery for Robot-Assisted Bite Acquisition":

>>> from biteask import Candidate, ModuleOutput, ConfidenceIntervals, Rule1a
>>> rule = Rule1a(ConfidenceIntervals(93.62, 12.51, 5.82, 11.66), epsilon=0.4)
>>> answer = ModuleOutput((Candidate("banana", 62.0), Candidate("pineapple", 30.0)))
>>> rule.decide([answer], workload=0.35).queried
True
"""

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
