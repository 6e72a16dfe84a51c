"""``repeats_failure``: a rule sees that its answer is one the robot already acted on and missed.

Offline the engine fills it (with and without tables), live the session reads
it from the log's robot commands; in one module alone a repeated answer is
wrong for sure, and ``expected_cost_bite`` decides each module in turn with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import default_catalog, load_dishes
from biteask.live.history import item_history
from biteask.live.log import SessionLog
from biteask.outputs import FloatArray
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.protocol.tried import TriedAnswers, chain, roots
from biteask.rules import ItemHistory, Rule, TimestepFeatures, Verdicts
from biteask.spec import M1, M2
from live_testkit import missed_once


class RepeatSpy(Rule):
    """Asks iff the answer repeats a failed one (so its decisions depend on it); logs it."""

    name = "repeat_spy"
    title = "REPEAT SPY"
    colour = "tab:olive"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert features.repeats_failure is not None
        repeats = features.repeats_failure
        quantities = {"repeats": repeats.astype(np.float64), **self.common(workload)}
        return Verdicts(repeats.copy(), quantities)


class AskFirstSpy(RepeatSpy):
    """m1 asks at the first attempt (m2, told the person's label, acts), then as RepeatSpy:
    a retry after m2 failed follows an attempt at which m1 asked and tried nothing."""

    name = "ask_first_spy"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        spied = super().decide_many(features, workload)
        assert features.attempt is not None and features.upstream_asked is not None
        first = (features.attempt == 1) & ~features.upstream_asked
        return Verdicts(spied.queried | first, spied.quantities)


def _protocol(keep_tables: bool = True, seed: int = 2, spy: type[Rule] = RepeatSpy) -> object:
    catalog = default_catalog()
    config = ProtocolConfig(rules=(spy,), seed=seed)
    backend = SimulatedBackend(catalog, seed=seed)
    return run_protocol(backend, load_dishes(catalog), catalog, config, keep_tables=keep_tables)


@pytest.fixture(scope="module")
def spied() -> object:
    return _protocol()


def _by_item(table: object) -> dict[tuple[int, int], list[int]]:
    rows: dict[tuple[int, int], list[int]] = {}
    for r, key in enumerate(zip(table.dish, table.position, strict=True)):  # type: ignore[attr-defined]
        rows.setdefault((int(key[0]), int(key[1])), []).append(r)
    return rows


def test_alone_a_module_repeats_exactly_the_answers_it_acted_on_and_they_are_wrong(
    spied: object,
) -> None:
    tables = [t for t in spied.tables if t.mode == "module"]  # type: ignore[attr-defined]
    assert {t.module for t in tables} == {"m1", "m2"}
    seen_repeat = False
    for table in tables:
        repeats = table.quantities["repeats"].astype(bool)
        for rows in _by_item(table).values():
            for k, r in enumerate(rows):
                earlier = [e for e in rows[:k] if not table.queried[e]]
                assert repeats[r] == any(table.answer[e] == table.answer[r] for e in earlier)
        # The point of the feature: alone, a repeated answer is wrong (the item is the same).
        assert not (repeats & table.correct).any()
        seen_repeat |= bool(repeats.any())
    assert seen_repeat


@pytest.mark.parametrize("spy", [RepeatSpy, AskFirstSpy])
def test_end_to_end_m1_repeats_its_answers_and_m2_the_pair(spy: type[Rule]) -> None:
    result = _protocol(spy=spy)
    ends = [t for t in result.tables if t.mode == "end_to_end"]  # type: ignore[attr-defined]
    m1, m2 = ends[0], ends[1]
    assert (m1.module, m2.module) == ("m1", "m2")
    rep1, rep2 = (t.quantities["repeats"].astype(bool) for t in (m1, m2))
    for rows in _by_item(m1).values():
        for k, r in enumerate(rows):
            acted = [e for e in rows[:k] if not m1.queried[e]]
            assert rep1[r] == any(m1.answer[e] == m1.answer[r] for e in acted)
            # m2 repeats only an action it acted on, told the label m1 acted on then:
            # where m1 acted both times on the same label, the pair decides.
            for e in rows[:k]:
                same_label = (
                    not m1.queried[e] and not m1.queried[r] and m1.answer[e] == m1.answer[r]
                )
                if same_label and not m2.queried[e] and m2.answer[e] == m2.answer[r]:
                    assert rep2[r]
            if rep2[r]:
                assert any(not m2.queried[e] and m2.answer[e] == m2.answer[r] for e in rows[:k])
    assert rep2.any()
    if spy is AskFirstSpy:
        # m1 asked at every first attempt: at a second attempt it has tried nothing yet.
        second = m1.timestep == 2
        assert second.any() and not rep1[second].any()
    else:
        assert rep1.any()


def test_metrics_only_runs_see_the_same_repeats(spied: object) -> None:
    lean = _protocol(keep_tables=False)
    assert lean.results == spied.results  # type: ignore[attr-defined]
    assert lean.end_to_end == spied.end_to_end  # type: ignore[attr-defined]


def test_the_keys_of_a_chain() -> None:
    # Two lanes of one stage: lane 0 acts on answer 3 at t = 0, lane 1 asks.
    tried = TriedAnswers(1, 2, 5)
    lanes = np.array([0, 1])
    key = chain(roots(2), np.array([3, 3]))
    assert not tried.repeats(0, lanes, 0, key).any()
    tried.note(0, lanes, 0, key, np.array([True, False]))
    assert tried.repeats(0, lanes, 1, key).tolist() == [True, False]
    assert tried.repeats(0, lanes, 1, chain(roots(2), np.array([4, 4]))).tolist() == [False, False]
    # The same action told another label is another try.
    skewer_banana = chain(chain(roots(1), np.array([3])), np.array([0]))
    skewer_grape = chain(chain(roots(1), np.array([5])), np.array([0]))
    assert skewer_banana[0] != skewer_grape[0]


def _failed_attempt(log: SessionLog, m1_asked: bool, m2_asked: bool) -> None:
    for module, asked in (("m1", m1_asked), ("m2", m2_asked)):
        log.append(
            "decision",
            {"bite": 1, "timestep": 1, "module": module, "queried": asked},
            key=f"bite-1/t-1/{module}/decision",
        )
    command = {"robot": "sim", "food": "banana", "action": "skewer", "bite": 1}
    log.append("robot_command", command, key="bite-1/t-1/robot")
    log.append(
        "outcome",
        {"bite": 1, "timestep": 1, "succeeded": False, "source": "person"},
        key="bite-1/t-1/robot/outcome",
    )


def test_live_the_log_says_which_answers_repeat_a_failed_attempt(tmp_path: Path) -> None:
    with SessionLog.create(tmp_path / "meal.db", {"kind": "test"}) as log:
        _failed_attempt(log, m1_asked=False, m2_asked=False)
        banana, apple = ((M1, "banana"),), ((M1, "apple"),)
        assert item_history(log, 1, 2, M1, "banana", banana).repeats_failure is True
        assert item_history(log, 1, 2, M1, "apple", apple).repeats_failure is False
        skewer = (*banana, (M2, "skewer"))
        assert item_history(log, 1, 2, M2, "banana", skewer).repeats_failure is True
        assert (
            item_history(log, 1, 2, M2, "banana", (*banana, (M2, "scoop"))).repeats_failure is False
        )
        assert (
            item_history(log, 1, 2, M2, "apple", (*apple, (M2, "skewer"))).repeats_failure is False
        )
        # Without the answers tried the history does not say (a rule takes a retry to repeat).
        assert item_history(log, 1, 2, M1, "banana").repeats_failure is None
        # A first attempt repeats nothing.
        assert item_history(log, 1, 1, M1, "banana", banana).repeats_failure is False
    with SessionLog.create(tmp_path / "asked.db", {"kind": "test"}) as log:
        # m1 asked at the failed attempt: "banana" was the person's label, not m1's try.
        _failed_attempt(log, m1_asked=True, m2_asked=False)
        assert item_history(log, 1, 2, M1, "banana", banana).repeats_failure is False
        assert item_history(log, 1, 2, M2, "banana", skewer).repeats_failure is True


def test_item_history_needs_a_failure_to_repeat() -> None:
    with pytest.raises(ValueError, match="repeats_failure"):
        ItemHistory(attempt=1, failures=0, repeats_failure=True)


def test_expected_cost_bite_decides_in_turn_in_a_session(tmp_path: Path) -> None:
    decided = missed_once(tmp_path, "expected_cost_bite")
    m1, m2 = decided["bite-1/t-2/m1/decision"], decided["bite-1/t-2/m2/decision"]
    # m1 decided with first (the bite's plan: J and its option), m2 with second (the gain).
    assert {"J", "option", "p_wrong_m2"} <= set(m1["quantities"])
    assert m1["queried"] == (m1["quantities"]["option"] in (1.0, 3.0))
    q2 = m2["quantities"]
    assert {"gain", "p_wrong_m1"} <= set(q2)
    assert m2["queried"] == (q2["gain"] > q2["cost_ask"])
    # m1's J is its option's: a question costs cost_ask each, acting the risk left.
    q1 = m1["quantities"]
    if q1["option"] == 3.0:
        assert q1["J"] == pytest.approx(2 * q1["cost_ask"], abs=1e-9)
    # The person confirmed m1's label at the retry ("1": m1's own guess) and m2 gave the
    # action that failed: the failure was m2's, so its risk is persistence (0.8) or more.
    first_m2 = decided["bite-1/t-1/m2/decision"]
    assert m1["queried"] and m2["answer"] == first_m2["answer"]
    assert q2["p_wrong"] >= 0.8
