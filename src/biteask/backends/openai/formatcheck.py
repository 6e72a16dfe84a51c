"""The format check: a module whose first answers all name nothing usable stops the run.

A refusal or an off-list answer is a wrong answer, kept as ``other``. But
when a module's first ``limit`` fresh answers are all unusable, the answer
format (or the server's chat template) is probably wrong, and asking on
would spend the budget on answers that cannot be used. Unusable answers wait
until the check has passed (then they are kept) or failed (then they are
dropped, never cached).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import TypeVar

from biteask.backends.openai.errors import AnswerFormatError
from biteask.backends.openai.samples import Sample
from biteask.modules import OTHER
from biteask.spec import Module

_Id = TypeVar("_Id")


class FormatCheck:
    """Which modules passed the check, and the unusable answers each gave before it did."""

    def __init__(self, limit: int, where: str) -> None:
        self.limit = limit
        self.where = where
        self._passed: set[str] = set()
        self._unusable: dict[str, list[str]] = {}
        self._lock = threading.Lock()

    def trust(self, module: Module | str) -> None:
        """Let ``module`` skip the check (its answers were usable before)."""
        with self._lock:
            self._passed.add(str(module))

    def passed(self, module: Module) -> bool:
        """Whether ``module``'s answers need no more checking."""
        with self._lock:
            return self.limit <= 0 or module.name in self._passed

    def admit(
        self,
        module: Module,
        expected: tuple[str, str],
        sid: _Id,
        sample: Sample,
        held: list[tuple[_Id, Sample]],
    ) -> list[tuple[_Id, Sample]]:
        """Which answers may be kept now; :class:`AnswerFormatError` when the check fails.

        ``held`` holds this question's answers that wait for the check.
        ``expected`` says, for the error, what an unusable answer names
        (``"no food of the vocabulary"``) and what a usable one looks like.
        """
        with self._lock:
            if self.limit <= 0 or module.name in self._passed:
                return [(sid, sample)]
            if sample.usable:
                self._passed.add(module.name)
                ready = [*held, (sid, sample)]
                held.clear()
                return ready
            seen = self._unusable.setdefault(module.name, [])
            seen.append(sample.text)
            held.append((sid, sample))
            if len(seen) < self.limit:
                return []
            kept = len(seen) - len(held)
        raise self._error(module, expected, seen, kept)

    def _error(
        self, module: Module, expected: tuple[str, str], texts: Sequence[str], kept: int
    ) -> AnswerFormatError:
        lists, wanted = expected
        shown = "; ".join(repr(t[:100]) for t in texts)
        recorded = (
            "None of them was recorded."
            if kept == 0
            else f"{kept} of them were recorded (as {OTHER!r}) before the check could tell."
        )
        return AnswerFormatError(
            self.where,
            f"{module.name}'s first {len(texts)} answers name {lists}, so the answer format (or "
            f"the server's chat template) is probably wrong, and asking on would spend the "
            f"budget on answers that cannot be used. The model answered: {shown}. "
            f"Expected: {wanted}. {recorded} Fix the prompt (--examples), the model or the "
            "server, then rerun.",
        )
