"""The item's history a live rule sees, read from the session's log.

The same history the offline engine gives its rules
(:class:`~biteask.rules.ItemHistory`): the attempt at this bite (1, 2, …),
the earlier attempts the robot or the person reported failed, whether this
module already asked about the bite, and whether the module upstream asked
at this attempt. It is read from the log, so a resumed session sees what the
first walk saw.
"""

from __future__ import annotations

from biteask.live.log import SessionLog
from biteask.live.questions import question_id
from biteask.rules import ItemHistory
from biteask.spec import MODULES, Module


def _asked(log: SessionLog, bite: int, timestep: int, module: str) -> bool:
    decided = log.find(f"{question_id(bite, timestep, module)}/decision")
    return decided is not None and bool(decided.data.get("queried"))


def item_history(log: SessionLog, bite: int, timestep: int, module: Module) -> ItemHistory:
    """The history of bite ``bite`` as ``module`` decides at timestep ``timestep`` (from 1)."""
    failures = sum(
        1
        for event in log.events("outcome")
        if event.data.get("bite") == bite
        and int(event.data.get("timestep", timestep)) < timestep
        and not event.data.get("succeeded")
    )
    index = [m.name for m in MODULES].index(module.name)
    upstream = MODULES[index - 1].name if index > 0 else None
    return ItemHistory(
        attempt=timestep,
        failures=min(failures, timestep - 1),
        asked=any(_asked(log, bite, t, module.name) for t in range(1, timestep)),
        upstream_asked=upstream is not None and _asked(log, bite, timestep, upstream),
    )
