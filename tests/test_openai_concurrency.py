"""One semaphore per backend: ``concurrency`` is the most requests ever in flight at once.

The local server counts the requests it is serving (in on arrival, out when
answered) and keeps the maximum. Single-request mode (the n-fallback) over
several images makes many more requests than the limit, asked together.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.backends import batching
from biteask.backends.base import DetectionRequests, Query
from biteask.backends.openai import OpenAIBackend
from biteask.foods import FoodItem, PlateImage, default_catalog
from biteask.outputs import Vocabulary
from biteask.spec import M1, M2
from openai_testkit import backend, make_png, stub

ITEMS = (FoodItem("banana", "skewer"), FoodItem("brownie", "skewer"))


def plates(folder: Path, count: int) -> list[PlateImage]:
    return [
        PlateImage(
            f"img{i}",
            "dessert",
            "calibration",
            ITEMS,
            ITEMS[0],
            make_png(folder / f"{i}.png", color=(30 * i, 90, 40)),
        )
        for i in range(count)
    ]


@pytest.mark.parametrize("concurrency", [1, 2, 4])
def test_requests_in_flight_never_exceed_concurrency(tmp_path: Path, concurrency: int) -> None:
    images = plates(tmp_path, 4)
    # 4 images × 4 trials, one request each (refuse_n: the n-fallback): 16 requests of
    # 50 ms. Before the one semaphore, concurrency 4 had 4 images × 4 singles = 16 at once.
    with stub(refuse_n=True, latency=0.05) as server:
        b = backend(server, concurrency=concurrency)
        requests = DetectionRequests(images, "simulation", 4)
        arrays = batching.detect_foods(b, requests, Vocabulary(list(default_catalog().labels)))
        assert b.n_mode == "single"
        # The first request asked n=4 and was refused; then 16 single requests.
        assert len(server.state.requests) == 1 + 16
        assert server.state.max_in_flight == concurrency
    assert arrays.token_ids.shape[:2] == (4, 4)


def test_m1_and_m2_questions_asked_together_share_the_limit(tmp_path: Path) -> None:
    images = plates(tmp_path, 3)
    with stub(latency=0.05) as server:
        b = backend(server, concurrency=3, use_n=False)
        queries = [Query(img, M1, "simulation", (0, 1, 2)) for img in images]
        queries += [Query(img, M2, "simulation", (0, 1), upstream="banana") for img in images]
        answers = b.ask_many(queries)
        assert len(server.state.requests) == 3 * 3 + 3 * 2
        assert server.state.max_in_flight == 3
    assert [len(a) for a in answers] == [3, 3, 3, 2, 2, 2]
    assert all(a.problem is None and a.outputs for per in answers for a in per)


def test_one_question_of_many_single_samples_runs_them_concurrently(tmp_path: Path) -> None:
    image = plates(tmp_path, 1)[0]
    with stub(latency=0.05) as server:
        b: OpenAIBackend = backend(server, concurrency=4, use_n=False)
        answers = b.ask(Query(image, M1, "simulation", tuple(range(9))))
        # The first request runs alone (the probe), then 8 over 4 slots.
        assert len(server.state.requests) == 9 and server.state.max_in_flight == 4
    assert len(answers) == 9
