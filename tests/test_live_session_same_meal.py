"""A meal SIGKILLed several times and resumed is the same meal: the same decisions, byte for byte.

The simulated robot draws each attempt's outcome from the meal's seed and the attempt's key
(``bite-1/t-2/robot``), so a resumed process draws what the killed one would have drawn. On
main's code it restarted its draws with every process, and the meals drifted apart.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path

import pytest

from kill_meal import dishes_file, exported, run_killed, run_whole

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

KILLS = 6


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_meal_killed_and_resumed_exports_the_decisions_of_the_unkilled_meal(
    tmp_path: Path,
) -> None:
    dishes = dishes_file(tmp_path)
    (tmp_path / "whole").mkdir()
    (tmp_path / "killed").mkdir()
    run_whole(tmp_path / "whole" / "meal.db", dishes, seed=0)
    # Killed only while a question waits: nothing is between a goal's send and its report.
    kills = run_killed(
        tmp_path / "killed" / "meal.db", dishes, 0, KILLS, random.Random(6), anywhere=False
    )
    assert kills == KILLS
    whole = exported(tmp_path / "whole" / "meal.db")
    assert len(whole.splitlines()) >= 12  # six bites, two modules each, at least
    assert exported(tmp_path / "killed" / "meal.db") == whole
