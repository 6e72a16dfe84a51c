"""Where the seeds of a study run: this process, a local process pool, or a Ray cluster.

Every executor returns the per-seed metrics **in seed order**, whatever the
order in which seeds finish, so the study's files do not depend on the
executor or the number of workers. Seeds travel in chunks (a few per task,
so that scheduling costs little next to the work), and every worker builds
its :class:`~biteask.study.StudyContext` — catalog, dishes, backend — once
and keeps it for all the chunks it runs; a task returns only compact
:class:`~biteask.study.SeedMetrics`, never decision tables.

Ray (``pip install 'biteask[ray]'``) is imported only when asked for.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Protocol

from biteask.errors import BiteaskInputError
from biteask.plugins.files import Portable
from biteask.rules.runtime import RuleFault
from biteask.study import SeedMetrics, StudyContext, StudySpec

#: Called with the number of seeds just finished (for progress bars).
Advance = Callable[[int], None]
EXECUTORS: tuple[str, ...] = ("local", "serial", "process", "ray")


class Executor(Protocol):
    """Runs the seeds of a study and returns their metrics in seed order."""

    def run(self, spec: StudySpec, seeds: Sequence[int], advance: Advance) -> list[SeedMetrics]:
        """Metrics of every seed, in the order of ``seeds``."""


def chunked(seeds: Sequence[int], workers: int) -> list[tuple[int, ...]]:
    """Seeds cut into consecutive chunks: about four per worker, at most 64 seeds each.

    Several chunks per worker keep every worker busy to the end; a bound on
    their size keeps progress moving.

    >>> chunked(range(10), 2)
    [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9)]
    """
    size = max(1, min(64, math.ceil(len(seeds) / (4 * max(1, workers)))))
    return [tuple(seeds[i : i + size]) for i in range(0, len(seeds), size)]


class WorkerInputError(BiteaskInputError):
    """Bad input found in a worker: a :class:`BiteaskInputError` that survives pickling.

    (An exception is pickled as its class and ``args``; BiteaskInputError's
    ``args`` is the joined message, which its two-argument constructor
    cannot take back.)
    """

    def __reduce__(self) -> tuple[type[WorkerInputError], tuple[str, str]]:
        return (type(self), (self.where, self.problem))


# One context per worker process and study (a worker may serve several studies).
_CONTEXTS: dict[StudySpec, StudyContext] = {}


def run_chunk(shipped: Portable[StudySpec], seeds: Sequence[int]) -> list[SeedMetrics]:
    """Run ``seeds`` in this process, building the study's context on first use.

    The spec comes :class:`Portable`: the rule (and backend) files the parent
    loaded are loaded here first, so the config's classes unpickle.
    """
    spec = shipped.value
    try:
        context = _CONTEXTS.get(spec)
        if context is None:
            _CONTEXTS.clear()
            context = _CONTEXTS[spec] = StudyContext(spec)
        return [context.run(seed) for seed in seeds]
    except BiteaskInputError as exc:
        raise WorkerInputError(exc.where, exc.problem) from None


class SerialExecutor:
    """Every seed in this process, one after the other (``--workers 1``)."""

    def run(self, spec: StudySpec, seeds: Sequence[int], advance: Advance) -> list[SeedMetrics]:
        """Metrics of every seed, in order."""
        context = StudyContext(spec)
        out = []
        for seed in seeds:
            out.append(context.run(seed))
            advance(1)
        return out


class ProcessExecutor:
    """Seeds on ``workers`` local processes (``concurrent.futures``).

    Workers are started with ``spawn``: a fresh interpreter per worker, so no
    thread or lock of the parent (such as a progress bar's) is copied into
    it; each pays the import once, not per seed.
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise BiteaskInputError("--workers", f"must be >= 1, got {workers}")
        self.workers = workers

    def run(self, spec: StudySpec, seeds: Sequence[int], advance: Advance) -> list[SeedMetrics]:
        """Metrics of every seed, in seed order (chunks are put back in place)."""
        chunks = chunked(seeds, self.workers)
        if self.workers == 1 or len(chunks) == 1:
            return SerialExecutor().run(spec, seeds, advance)
        results: list[list[SeedMetrics] | None] = [None] * len(chunks)
        context = multiprocessing.get_context("spawn")
        shipped = Portable(spec)
        with ProcessPoolExecutor(min(self.workers, len(chunks)), mp_context=context) as pool:
            pending: dict[Future[list[SeedMetrics]], int] = {
                pool.submit(run_chunk, shipped, chunk): k for k, chunk in enumerate(chunks)
            }
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    k = pending.pop(future)
                    results[k] = future.result()
                    advance(len(chunks[k]))
        return [metrics for part in results if part is not None for metrics in part]


class RayExecutor:
    """Seeds as Ray tasks, on a cluster (``address``) or a local Ray instance.

    With no ``address`` (and no ``RAY_ADDRESS`` in the environment) Ray
    starts locally with ``num_cpus`` CPUs. Workers on a cluster need biteask
    installed, as the driver has it.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self.address = address
        self.num_cpus = num_cpus

    def run(self, spec: StudySpec, seeds: Sequence[int], advance: Advance) -> list[SeedMetrics]:
        """Metrics of every seed, in seed order (``ray.get`` keeps the order of the tasks)."""
        ray = import_ray()
        started = not ray.is_initialized()
        if started:
            local = self.address is None and "RAY_ADDRESS" not in os.environ
            folders = rule_folders(spec)
            if folders:
                # The driver's own PYTHONPATH stays first: workers import the same biteask.
                inherited = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
                folders = list(dict.fromkeys([*inherited, *folders]))
            ray.init(
                address=self.address,
                num_cpus=self.num_cpus if local else None,
                include_dashboard=False,
                log_to_driver=False,
                logging_level="ERROR",
                # A local Ray's workers find the user's rule where this process
                # did; a cluster's workers need the rule's module installed.
                runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(folders)}}
                if local and folders
                else None,
            )
        try:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            chunks = chunked(seeds, cpus)
            task = ray.remote(run_chunk)
            shared = ray.put(Portable(spec))
            refs = [task.remote(shared, chunk) for chunk in chunks]
            size = {ref: len(chunk) for ref, chunk in zip(refs, chunks, strict=True)}
            remaining = list(refs)
            try:
                while remaining:
                    done, remaining = ray.wait(remaining, num_returns=1)
                    for ref in done:
                        advance(size[ref])
                parts: list[list[SeedMetrics]] = ray.get(refs)
            except ray.exceptions.RayTaskError as exc:
                # Bad input found on a worker: the same clear error as locally.
                if isinstance(exc.cause, BiteaskInputError):
                    raise BiteaskInputError(exc.cause.where, exc.cause.problem) from None
                if isinstance(exc.cause, RuleFault):
                    raise RuleFault(exc.cause.rule, exc.cause.file, exc.cause.problem) from None
                raise
        finally:
            if started:
                ray.shutdown()
        return [metrics for part in parts for metrics in part]


def rule_folders(spec: StudySpec) -> list[str]:
    """Import-path folders of the study's rules from outside biteask (their modules' roots)."""
    folders: list[str] = []
    for cls in spec.config.rule_classes:
        name = cls.__module__
        file = getattr(sys.modules.get(name), "__file__", None)
        if file is None or name.partition(".")[0] == "biteask":
            continue
        path = Path(file).resolve()
        # a.b.c lives in ROOT/a/b/c.py; package a.b in ROOT/a/b/__init__.py.
        root = path.parents[name.count(".") + (path.name == "__init__.py")]
        if str(root) not in folders:
            folders.append(str(root))
    return folders


def import_ray() -> Any:
    """The ``ray`` module, or a clear error naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise BiteaskInputError(
            "--executor",
            "ray is not installed; install it with pip install 'biteask[ray]' "
            "(or use --executor local)",
        ) from None
    return ray


def make_executor(
    name: str, workers: int | None, ray_address: str | None = None
) -> SerialExecutor | ProcessExecutor | RayExecutor:
    """The executor named by ``--executor`` (``workers`` defaults to every local core).

    ``local`` is ``serial`` with one worker, else ``process``; a rule named as
    ``module:Class`` reaches process and Ray workers by reference (its module
    must be importable there: local processes inherit the import path).
    """
    count = workers if workers is not None else (os.cpu_count() or 1)
    if count < 1:
        raise BiteaskInputError("--workers", f"must be >= 1, got {count}")
    if name == "serial" or (name == "local" and count == 1):
        return SerialExecutor()
    if name in ("local", "process"):
        return ProcessExecutor(count)
    if name == "ray":
        import_ray()
        return RayExecutor(ray_address, count if workers is not None else None)
    raise BiteaskInputError(
        "--executor", f"unknown executor {name!r}; expected one of {', '.join(EXECUTORS)}"
    )
