"""Python's cycle collector paused over work that builds large heaps of acyclic objects.

Fitting a profile reads tens of thousands of recorded samples and simulates
hundreds of thousands of answers: each one a tree of small objects with no
cycles, freed by reference counting alone. The cycle collector still walks the
whole growing heap again and again as it grows, and finds nothing to free: on
24 recordings the fit took 81.5 s of CPU with it running and 49.0 s paused, at
the same peak memory, 1.37 GiB (`python benchmarks/bench_fit.py --repeats 1
--collector-running`).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["cycle_collection_paused"]


@contextmanager
def cycle_collection_paused() -> Iterator[None]:
    """Pause the cycle collector for the block; resume it after, if it was running."""
    running = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if running:
            gc.enable()
