"""Python's cycle collector paused over work that builds large heaps of acyclic objects.

Fitting a profile reads tens of thousands of recorded samples and simulates
hundreds of thousands of answers: each one a tree of small objects with no
cycles, freed by reference counting alone. The cycle collector still walks the
whole growing heap again and again as it grows (a third of the fit's time on
24 recordings: `benchmarks/bench_fit.py`), and finds nothing to free. Paused,
the peak memory is the same.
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
