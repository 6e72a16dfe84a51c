"""Learning from answers (issue 10): a question answered in the meal is not asked again.

An item comes back after a silent wrong answer; end to end, m1 may then ask
"is this the strawberry?" a second time. Without memory that is a repeat
question; with memory the answer is retrieved and the module is right.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.answer_memory import AnswerMemory
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.spec import END_TO_END


def test_memory_counts_repeats_by_hand() -> None:
    # Two runs, three instances. Step 1: run 0 asks about 0 and 1, run 1 about 0.
    # Step 2: run 0 asks about 0 again (a repeat) and about 2; run 1 about 0 again.
    memory = AnswerMemory(1, 2, 3, enabled=True)
    runs, inst = np.array([0, 0, 1]), np.array([0, 1, 0])
    memory.note(0, runs, inst, np.array([True, True, True]))
    runs, inst = np.array([0, 0, 1]), np.array([0, 2, 0])
    assert memory.recall(0, runs, inst).tolist() == [True, False, True]
    memory.note(0, runs, inst, np.array([True, True, True]))
    assert memory.repeats_of(0) == (1,)
    assert memory.repeats_of(1) == (1,)


def run(rule: str, memory: bool, seed: int, keep_tables: bool = False) -> ProtocolResult:
    catalog = default_catalog()
    config = ProtocolConfig(rules=(rule,), memory=memory, alpha=0.2)
    return run_protocol(
        SimulatedBackend(catalog, seed=seed),
        load_dishes(catalog),
        catalog,
        config,
        keep_tables=keep_tables,
    )


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_memory_removes_exactly_the_repeat_questions(seed: int) -> None:
    # The conformal rule at a constant α ignores the workload, so memory
    # changes nothing but the repeats: each becomes a retrieved answer (a
    # success, as a question is), and every other decision stays the same.
    without, with_memory = run("conformal", False, seed), run("conformal", True, seed)
    for split in ("calibration", "test"):
        plain, kept = (
            without.end_to_end_of("conformal", split),
            with_memory.end_to_end_of("conformal", split),
        )
        repeats = without.first_step[(END_TO_END, "conformal", split)].repeats
        assert plain.questions - kept.questions == repeats
        assert plain.timesteps == kept.timesteps
        assert plain.successes == kept.successes
        assert with_memory.first_step[(END_TO_END, "conformal", split)].repeats == 0


def test_repeats_happen_without_memory_over_seeds() -> None:
    repeats = sum(
        run("conformal", False, seed).first_step[(END_TO_END, "conformal", "test")].repeats
        for seed in range(8)
    )
    assert repeats > 0


def test_a_remembered_answer_is_logged_as_not_asked_and_right() -> None:
    result = run("always", True, 0, keep_tables=True)
    tables = [t for t in result.tables if t.mode == "end_to_end"]
    # "always" asks both modules at t = 1, so every item is done there: no repeat.
    for table in tables:
        assert (table.timestep == 1).all()
        assert (table.quantities["remembered"] == 0.0).all()
    result = run("conformal", True, 2, keep_tables=True)
    retrieved = 0
    for table in (t for t in result.tables if t.mode == "end_to_end"):
        known = table.quantities["remembered"] == 1.0
        assert not table.queried[known].any()
        assert table.correct[known].all()
        retrieved += int(known.sum())
    assert retrieved > 0  # seed 2 has four retrieved answers
