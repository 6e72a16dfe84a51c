"""Pool the STOP figures of several ``bench_serve_load.py --raw FILE`` runs, by session count.

A load run sees few STOPs (a handful per meal), too few for a p95 of its own;
this prints, per ``--sessions``, how many STOPs the runs saw together and
the STOP POST round trip and the click to the robot's cancel, p50/p95/max
in ms, then the ratio of the STOP POST p95s (the most sessions over one); for runs
with ``--probe``, the probe's STOP POST too, and the ratio of its p95s.
A file of runs at several ``--poll-ms`` is refused (exit 2): they load the server apart;
so is one of several ``--client-loop`` (the load's own STOPs carry its lag).
Run: ``python benchmarks/stop_pool.py FILE``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_web_load import percentile


def main(path: Path) -> int:
    """Print the pooled figures of the runs in ``path``."""
    pooled: dict[int, dict[str, list[float]]] = {}
    runs = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]
    # Runs polled at other rates load the server differently: never pooled into one p95.
    polls = {float(run.get("poll_ms", 20.0)) for run in runs}  # runs before --poll-ms: 20 ms
    if len(polls) > 1:
        print(f"{path}: runs of several --poll-ms ({sorted(polls)}); one file per poll rate")
        return 2
    loops = {str(run.get("client_loop", "asyncio")) for run in runs}  # before: asyncio
    if len(loops) > 1:
        print(f"{path}: runs of several --client-loop ({sorted(loops)}); one file per loop")
        return 2
    for run in runs:
        empty: dict[str, list[float]] = {"post": [], "click": [], "probe": []}
        figures = pooled.setdefault(int(run["sessions"]), empty)
        figures["post"] += run["stop_post_ms"]
        figures["click"] += run["click_to_cancel_ms"]
        figures["probe"] += run.get("probe_stop_post_ms", [])
    p95: dict[str, dict[int, float]] = {"post": {}, "probe": {}}
    names = (("post", "STOP POST"), ("click", "click -> cancel"), ("probe", "probe's STOP"))
    for sessions, figures in sorted(pooled.items()):
        print(f"{sessions} sessions: {len(figures['post'])} STOPs, {len(figures['probe'])} probed")
        for key, name in names:
            values = figures[key]
            if values:
                low, high = percentile(values, 0.5), percentile(values, 0.95)
                print(f"  {name:<16} p50 {low:7.1f}  p95 {high:7.1f}  max {max(values):7.1f}")
                if key in p95:
                    p95[key][sessions] = high
    for key, name in (("post", "STOP POST"), ("probe", "probe's STOP POST")):
        found = p95[key]
        if 1 in found and len(found) > 1:
            most = max(found)
            print(f"{name} p95 ratio, {most} sessions over 1: {found[most] / found[1]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1])))
