"""Learning from answers (beyond the paper): a person's answer is remembered for the meal.

In the offline simulation a meal is one dish (one workload session) of one
run. A question is the pair (module, item): "is this the strawberry?" about
the item, "skewer, scoop or twirl?" about it. An item comes back after a
silent wrong answer (end to end: m1 asked, m2 acted and was wrong), and then
a rule may ask the same question again: a **repeat question**.

With memory (``--memory``, any rule) the answer is retrieved instead: the
module does not ask and is right (it uses the person's answer). That the
remembered answer makes the module right is *our assumption* in the
simulator; judge memory there by the repeat-question rate only. The lookup is
by the item itself, the simulator's exact image; a live session would also
look up a similar image by item position, which the simulator has no use for.

Without memory the repeats are counted, so a study gives the repeat-question
rate with and without it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from biteask.metrics import FirstStep
from biteask.outputs import BoolArray, IntArray


class AnswerMemory:
    """Which (run, instance) each stage has already asked about, and the repeats counted."""

    def __init__(self, n_stages: int, n_runs: int, n_instances: int, enabled: bool) -> None:
        self.enabled = enabled
        self.n_runs = n_runs
        self.asked = np.zeros((n_stages, n_runs, max(n_instances, 1)), dtype=bool)
        self.repeats = np.zeros((n_stages, n_runs), dtype=np.int64)

    def recall(self, stage: int, runs: IntArray, instances: IntArray) -> BoolArray:
        """Per lane: whether this stage's question about the item was answered before."""
        result: BoolArray = self.asked[stage, runs, instances]
        return result

    def note(self, stage: int, runs: IntArray, instances: IntArray, queried: BoolArray) -> None:
        """Record this step's questions; a question asked before is a repeat."""
        again = queried & self.asked[stage, runs, instances]
        self.repeats[stage] += np.bincount(runs[again], minlength=self.n_runs)
        self.asked[stage, runs[queried], instances[queried]] = True

    def repeats_of(self, run: int) -> tuple[int, ...]:
        """The repeat questions of one run, per stage."""
        return tuple(int(x) for x in self.repeats[:, run])

    def with_repeats(self, firsts: list[tuple[FirstStep, ...]]) -> list[tuple[FirstStep, ...]]:
        """Each run's first steps with its repeats (per stage, then all stages together)."""
        out = []
        for r, per_run in enumerate(firsts):
            counts = self.repeats_of(r)
            stages = [replace(f, repeats=n) for f, n in zip(per_run[:-1], counts, strict=True)]
            out.append((*stages, replace(per_run[-1], repeats=sum(counts))))
        return out
