"""Latency of a live session: decision → question on screen, and decision overhead.

Two figures, on the simulated backend and robot, over whole meals (every
test dish, one after another, a fresh log each):

* **decision → question**: from the moment a rule's decision is on disk to
  the moment its question is handed to the front end (target < 200 ms);
* **decision overhead**: from the moment the model call returns to the
  moment the decision is on disk (logging the answers, picking the bite's
  output, the workload, the rule, logging the decision; target < 50 ms).

Both include the log's fsync per event. The front end answers at once
("1"), so nothing waits for a person. The same figures are then taken with
the OpenAI-compatible backend (the official SDK over HTTP) on the local
chat-completions server of ``tests/chat_server.py``, with ``--latency``
seconds added to each request, on a folder of small plate images. Run:
``python benchmarks/bench_live_latency.py [--n-batch 10] [--latency 0.2]``.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from biteask.backends.base import Answer, Backend, Query
from biteask.foods import load_catalog, load_dishes, split_dishes
from biteask.live.questions import Question, Reply
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session


class InstantFront:
    """Answers every question with its first choice, at once."""

    async def ask(self, question: Question) -> Reply:
        return Reply(question.choices[0].value, 0.0, "benchmark")

    async def tell(self, message: str) -> None:
        pass


class TimedBackend:
    """The session's backend, noting when each call returned."""

    def __init__(self, inner: Backend) -> None:
        self.inner = inner
        self.name, self.model, self.simulated = inner.name, inner.model, inner.simulated
        self.returned = 0.0

    def ask(self, query: Query) -> list[Answer]:
        answers = self.inner.ask(query)
        self.returned = time.perf_counter()
        return answers


def _meal(
    db: Path, sources: SessionSources, rule: str, n_batch: int
) -> tuple[list[float], list[float]]:
    settings = SessionSettings(rule_m1=rule, rule_m2=rule, n_batch=n_batch, outcome="person")
    session = open_session(db, InstantFront(), sources, settings)
    timed = TimedBackend(session.backend)
    session.backend = timed
    decided: dict[str, float] = {}
    to_question: list[float] = []
    overhead: list[float] = []

    def on_decision(key: str) -> None:
        decided[key] = time.perf_counter()
        overhead.append(decided[key] - timed.returned)

    def on_question(qid: str) -> None:
        if qid in decided:
            to_question.append(time.perf_counter() - decided[qid])

    session.on_decision, session.on_question = on_decision, on_question
    asyncio.run(session.run())
    session.log.close()
    return to_question, overhead


def _line(name: str, values: list[float], target_ms: float) -> str:
    ms = sorted(v * 1000 for v in values)
    p95 = ms[min(len(ms) - 1, int(0.95 * len(ms)))]
    verdict = "ok" if p95 < target_ms else "OVER TARGET"
    return (
        f"{name:<22} n={len(ms):<4} median {statistics.median(ms):7.2f} ms  p95 {p95:7.2f} ms  "
        f"max {ms[-1]:7.2f} ms  (target < {target_ms:.0f} ms: {verdict})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-batch", type=int, default=10)
    parser.add_argument("--latency", type=float, default=0.2, help="seconds added per request")
    args = parser.parse_args()
    catalog = load_catalog(None)
    dishes = [d.name for d in split_dishes(load_dishes(catalog), "test")]
    for rule in ("always", "rule_2"):
        to_question: list[float] = []
        overhead: list[float] = []
        with tempfile.TemporaryDirectory() as folder:
            for dish in dishes:
                db = Path(folder) / f"{dish}-{rule}.db"
                q, o = _meal(db, SessionSources(dish=dish), rule, args.n_batch)
                to_question += q
                overhead += o
        print(f"simulated backend, rule {rule} on both modules, N_batch {args.n_batch}:")
        if to_question:
            print("  " + _line("decision -> question", to_question, 200.0))
        print("  " + _line("decision overhead", overhead, 50.0))
    _model_server(args.n_batch, args.latency)


def _model_server(n_batch: int, latency: float) -> None:
    """The figures with the OpenAI backend on the local chat-completions server."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    from PIL import Image

    from chat_server import PlateResponder, StubServer, StubState

    state = StubState(PlateResponder(load_catalog(None), {}, seed=0), latency=latency)
    with tempfile.TemporaryDirectory() as folder, StubServer(state) as server:
        plates = Path(folder) / "plates"
        plates.mkdir()
        for i in range(4):
            Image.new("RGB", (64, 48), (40 * i, 120, 200 - 40 * i)).save(plates / f"{i}.png")
        os.environ["OPENAI_BASE_URL"] = server.base_url
        sources = SessionSources(backend="openai:bench", images=str(plates))
        q, o = _meal(Path(folder) / "model.db", sources, "always", n_batch)
    print(
        f"OpenAI backend on the local server ({latency * 1000:.0f} ms added per request), "
        f"rule always, N_batch {n_batch}:"
    )
    print("  " + _line("decision -> question", q, 200.0))
    print("  " + _line("decision overhead", o, 50.0))


if __name__ == "__main__":
    main()
