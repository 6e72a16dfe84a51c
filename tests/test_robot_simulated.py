"""The simulated robot: seeded outcomes checked by hand, cancel, disconnect, bad input."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from biteask.errors import BiteaskInputError
from biteask.robot import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    Robot,
    RobotDisconnected,
)
from biteask.robot.simulated import SimulatedRobot, SuccessModel, attempt_draw

S = AcquisitionStatus

# numpy.random.default_rng(0).random(6) = 0.637, 0.270, 0.041, 0.017, 0.813, 0.913;
# an attempt succeeds when its draw is below p (0.9 for the food's own action, 0.1 otherwise).
ATTEMPTS = [
    ("strawberry", "skewer", S.SUCCESS),  # 0.637 < 0.9
    ("strawberry", "twirl", S.MOTION_FAILED),  # 0.270 >= 0.1
    ("spaghetti", "skewer", S.SUCCESS),  # 0.041 < 0.1: a lucky wrong action
    ("oatmeal", "scoop", S.SUCCESS),  # 0.017 < 0.9
    ("spaghetti", "twirl", S.SUCCESS),  # 0.813 < 0.9
    ("oatmeal", "twirl", S.MOTION_FAILED),  # 0.913 >= 0.1
]


def run_all(robot: SimulatedRobot, attempts: list[tuple[str, str]]) -> list[AcquisitionStatus]:
    async def go() -> list[AcquisitionStatus]:
        return [(await robot.acquire(food, action)).status for food, action in attempts]

    return asyncio.run(go())


def test_the_simulated_robot_speaks_the_robot_protocol() -> None:
    assert isinstance(SimulatedRobot(), Robot)


def test_seed_0_gives_the_hand_checked_outcomes() -> None:
    statuses = run_all(SimulatedRobot(seed=0), [(f, a) for f, a, _ in ATTEMPTS])
    assert statuses == [expected for _, _, expected in ATTEMPTS]


def test_same_seed_same_outcomes_and_a_passed_generator_is_used() -> None:
    attempts = [("grape", "skewer"), ("oatmeal", "skewer")] * 20
    first = run_all(SimulatedRobot(seed=7), attempts)
    assert first == run_all(SimulatedRobot(seed=7), attempts)
    assert first == run_all(SimulatedRobot(rng=np.random.default_rng(7)), attempts)
    assert first != run_all(SimulatedRobot(seed=8), attempts)


def test_overrides_replace_the_probability_of_one_pair() -> None:
    model = SuccessModel(overrides={("strawberry", "skewer"): 0.5})
    assert model.probability("strawberry", "skewer") == 0.5
    assert model.probability("banana", "skewer") == 0.9
    # the first draw of seed 0 is 0.637: a success at p = 0.9, a miss at p = 0.5
    assert run_all(SimulatedRobot(seed=0, model=model), [("strawberry", "skewer")]) == [
        S.MOTION_FAILED
    ]


def test_an_unknown_food_gets_the_wrong_action_probability() -> None:
    assert SuccessModel().probability("dragon fruit", "skewer") == 0.1


def test_always_and_never_succeeding_models() -> None:
    attempts = [("strawberry", "twirl"), ("spaghetti", "twirl")] * 5
    always = run_all(SimulatedRobot(model=SuccessModel(right=1.0, wrong=1.0)), attempts)
    never = SimulatedRobot(model=SuccessModel(right=0.0, wrong=0.0), failure_status=S.UNKNOWN)
    assert always == [S.SUCCESS] * 10
    assert run_all(never, attempts) == [S.UNKNOWN] * 10


def test_the_outcome_says_what_was_tried() -> None:
    outcome = asyncio.run(SimulatedRobot(seed=0).acquire("strawberry", "skewer", item_id="3"))
    assert outcome == AcquisitionOutcome(S.SUCCESS, "skewer strawberry (item 3): acquired (p=0.9)")
    assert outcome.succeeded


def test_cancel_ends_an_attempt_in_flight_with_canceled() -> None:
    async def go() -> tuple[AcquisitionOutcome, bool, bool]:
        robot = SimulatedRobot(seed=0, latency=30.0)
        attempt = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        await asyncio.sleep(0.01)
        busy = (await robot.status()).busy
        await robot.cancel()
        outcome = await asyncio.wait_for(attempt, 5.0)
        return outcome, busy, (await robot.status()).busy

    outcome, busy_during, busy_after = asyncio.run(go())
    assert outcome.status is S.CANCELED and not outcome.succeeded
    assert busy_during and not busy_after


def test_a_cancelled_attempt_uses_its_draw_so_later_outcomes_do_not_shift() -> None:
    async def go() -> list[AcquisitionStatus]:
        robot = SimulatedRobot(seed=0, latency=30.0)
        attempt = asyncio.create_task(robot.acquire("strawberry", "skewer"))
        await asyncio.sleep(0.01)
        await robot.cancel()
        await attempt
        robot.latency = 0.0
        return [(await robot.acquire(f, a)).status for f, a, _ in ATTEMPTS[1:]]

    assert asyncio.run(go()) == [expected for _, _, expected in ATTEMPTS[1:]]


def test_disconnect_after_n_attempts_raises_robot_disconnected() -> None:
    robot = SimulatedRobot(disconnect_after=2)
    assert len(run_all(robot, [("grape", "skewer")] * 2)) == 2
    with pytest.raises(RobotDisconnected):
        run_all(robot, [("grape", "skewer")])
    assert not asyncio.run(robot.status()).connected


def test_bad_input_names_where() -> None:
    with pytest.raises(BiteaskInputError, match=r"^action: unknown action 'stab'"):
        run_all(SimulatedRobot(), [("grape", "stab")])
    with pytest.raises(BiteaskInputError, match=r"^right: a probability must be in \[0, 1\]"):
        SuccessModel(right=1.5)
    with pytest.raises(BiteaskInputError, match=r"^latency: "):
        SimulatedRobot(latency=-1.0)


def test_an_attempts_draw_is_keyed_by_the_seed_and_the_attempt_alone() -> None:
    keys = ["bite-1/t-1/robot", "bite-1/t-2/robot", "bite-2/t-1/robot-2"]
    p = 0.5  # a success when the draw is below 0.5

    def outcomes(robot: SimulatedRobot, order: list[str]) -> dict[str, AcquisitionStatus]:
        async def go() -> dict[str, AcquisitionStatus]:
            got = {}
            for key in order:
                outcome = await robot.acquire("strawberry", "skewer", attempt=Attempt(key))
                got[key] = outcome.status
            return got

        return asyncio.run(go())

    model = SuccessModel(overrides={("strawberry", "skewer"): p})
    draws = {key: attempt_draw(3, key) for key in keys}
    expected = {key: S.SUCCESS if draws[key] < p else S.MOTION_FAILED for key in keys}
    # The same outcomes in any order and from a fresh robot (a resumed process), ...
    assert outcomes(SimulatedRobot(seed=3, model=model), keys) == expected
    assert outcomes(SimulatedRobot(seed=3, model=model), keys[::-1]) == expected
    # ... even after unkeyed calls have used the robot's own generator.
    robot = SimulatedRobot(seed=3, model=model)
    run_all(robot, [("banana", "skewer")] * 5)
    assert outcomes(robot, keys[1:]) == {key: expected[key] for key in keys[1:]}
    # Another seed, other draws; and each draw is a number in [0, 1).
    assert [attempt_draw(4, key) for key in keys] != list(draws.values())
    assert all(0.0 <= d < 1.0 for d in draws.values())


def test_a_keyed_attempt_says_its_goal_went_out() -> None:
    sent: list[str] = []
    attempt = Attempt("bite-1/t-1/robot", lambda: sent.append("sent"))
    asyncio.run(SimulatedRobot(seed=0).acquire("strawberry", "skewer", attempt=attempt))
    assert sent == ["sent"]
