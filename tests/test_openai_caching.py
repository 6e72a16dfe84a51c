"""Caching as a wrapper around any backend: a second run asks nothing."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from biteask.backends import batching
from biteask.backends.base import Answer, Backend, DetectionRequests, Query
from biteask.backends.cache import CachingBackend, ResponseCache, identity_key
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import FoodItem, PlateImage, default_catalog, load_dishes
from biteask.outputs import Vocabulary
from biteask.spec import M1, M2
from openai_testkit import backend, make_png, stub

CATALOG = default_catalog()
LABELS = Vocabulary(list(CATALOG.labels))


class Counting:
    """A backend that counts the trials it is asked for."""

    def __init__(self, inner: Backend) -> None:
        self.inner = inner
        self.name, self.model, self.simulated = inner.name, inner.model, inner.simulated
        self.trials = 0

    def ask(self, query: Query) -> list[Answer]:
        self.trials += len(query.trials)
        return self.inner.ask(query)


def test_the_simulator_behind_a_cache_gives_its_answers_and_is_asked_once(
    tmp_path: Path,
) -> None:
    images = [img for dish in load_dishes(CATALOG)[:2] for img in dish.images]
    queries = [Query(img, M1, "simulation", (0, 1, 2)) for img in images]
    queries.append(Query(images[0], M2, "calibration", (0,), upstream="banana"))
    simulator = SimulatedBackend(CATALOG, seed=3)
    direct = [simulator.ask(q) for q in queries]
    path = tmp_path / "cache.sqlite"
    first = Counting(SimulatedBackend(CATALOG, seed=3))
    with ResponseCache(path) as cache:
        cached = CachingBackend(first, cache).ask_many(queries)
        assert len(cache) == sum(len(q.trials) for q in queries)
    again = Counting(SimulatedBackend(CATALOG, seed=3))
    with ResponseCache(path) as cache:
        replayed = CachingBackend(again, cache).ask_many(queries)
    assert first.trials == sum(len(q.trials) for q in queries) and again.trials == 0
    assert [[a.outputs for a in per] for per in cached] == [
        [a.outputs for a in per] for per in direct
    ]
    assert [[a.outputs for a in per] for per in replayed] == [
        [a.outputs for a in per] for per in direct
    ]
    # The simulator has no request to hash: its trials are keyed by what they ask.
    key = CachingBackend(again, ResponseCache(tmp_path / "k.sqlite")).key(queries[0], 1)
    assert key == identity_key(again, queries[0], 1)


def test_a_cache_around_the_openai_backend_makes_the_second_run_free(tmp_path: Path) -> None:
    items = (FoodItem("banana", "skewer"), FoodItem("brownie", "skewer"))
    images = [
        PlateImage(
            f"img{i}",
            "d",
            "calibration",
            items,
            items[0],
            make_png(tmp_path / f"{i}.png", color=(50 * i, 9, 9)),
        )
        for i in range(2)
    ]
    path = tmp_path / "cache.sqlite"
    requests = DetectionRequests(images, "simulation", 3)
    with stub() as server:
        with ResponseCache(path) as cache:
            inner = backend(server)
            first = batching.detect_foods(CachingBackend(inner, cache), requests, LABELS)
            asked = len(server.state.requests)
            # The wrapper keys a trial as the backend's own cache would: the request sent.
            query = Query(images[0], M1, "simulation", (0, 1, 2))
            assert CachingBackend(inner, cache).key(query, 2) == inner.cache_key(query, 2)
        with ResponseCache(path) as cache:
            second = batching.detect_foods(CachingBackend(backend(server), cache), requests, LABELS)
        assert len(server.state.requests) == asked == 2  # one n=3 request per image, then none
    assert (first.token_ids == second.token_ids).all()
    assert ((first.confidences == second.confidences) | (first.token_ids < 0)).all()


def test_unreadable_samples_are_not_cached(tmp_path: Path) -> None:
    items = (FoodItem("banana", "skewer"),)
    image = PlateImage("img", "d", "test", items, items[0], make_png(tmp_path / "p.png"))
    with stub() as server, ResponseCache(tmp_path / "c.sqlite") as cache:
        wrapped = CachingBackend(backend(server), cache)
        wrapped.ask(Query(image, M1, "simulation", (0,)))  # the probe passes
        server.state.faults.append("no_logprobs")
        broken = wrapped.ask(Query(image, M1, "simulation", (1,)))
        again = wrapped.ask(Query(image, M1, "simulation", (1,)))
        assert len(server.state.requests) == 3  # asked again: the problem was not kept
        assert len(cache) == 2  # trials 0 and 1, the second only once it could be read
    assert broken[0].problem is not None and again[0].problem is None
    assert again[0].usage is not None and again[0].usage["cached"] == 0.0


def test_another_image_under_the_same_id_is_asked_again(tmp_path: Path) -> None:
    image = load_dishes(CATALOG)[0].images[0]
    edited = replace(image, sha256="0" * 64)
    counting = Counting(SimulatedBackend(CATALOG, seed=3))
    with ResponseCache(tmp_path / "cache.sqlite") as cache:
        wrapped = CachingBackend(counting, cache)
        wrapped.ask(Query(image, M1, "simulation", (0,)))
        wrapped.ask(Query(image, M1, "simulation", (0,)))
        assert counting.trials == 1  # the same image: a hit
        wrapped.ask(Query(edited, M1, "simulation", (0,)))
        assert counting.trials == 2  # same instance id, other bytes: a miss
