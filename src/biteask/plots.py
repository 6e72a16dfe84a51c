"""Plots of a protocol run (needs the ``plots`` extra: matplotlib).

* ``sweep.png`` — nMCC, SR and N_q against ε on the calibration dishes, one
  line per rule, one row per module.
* ``tradeoff.png`` — SR against N_q on the test dishes for every rule.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from biteask.experiment import ProtocolResult
from biteask.rules import RULE_TITLES, rule_takes_epsilon


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise RuntimeError(
            "plots need matplotlib: pip install 'biteask[plots]' (or pass --no-plots)"
        ) from exc
    # Fixed metadata so the same run writes the same bytes.
    matplotlib.rcParams["svg.hashsalt"] = "biteask"
    return plt


#: One colour per rule in every plot.
RULE_COLOURS = {
    "baseline": "grey",
    "always": "black",
    "rule_1a": "tab:blue",
    "rule_1b": "tab:orange",
    "rule_2": "tab:green",
}


def _title_suffix(result: ProtocolResult) -> str:
    return " (SIMULATED backend)" if result.simulated else f" ({result.backend_name})"


def plot_sweeps(result: ProtocolResult, path: Path) -> Path:
    """nMCC, SR and N_q against ε per rule and module."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    for row, module in enumerate(("m1", "m2")):
        for col, (metric, label) in enumerate(
            (("nmcc", "nMCC"), ("success_rate", "SR"), ("n_queries", "N_q"))
        ):
            ax = axes[row][col]
            for rule in result.config.rules:
                points = result.sweep[(module, rule)]
                if rule_takes_epsilon(rule):
                    xs = [p.epsilon for p in points]
                    ys = [getattr(p.confusion, metric) for p in points]
                    ax.plot(xs, ys, marker="o", color=RULE_COLOURS[rule], label=RULE_TITLES[rule])
                else:
                    ax.axhline(
                        getattr(points[0].confusion, metric),
                        linestyle="--",
                        color=RULE_COLOURS[rule],
                        label=RULE_TITLES[rule],
                    )
            ax.set_title(f"{module}: {label} on calibration dishes")
            ax.set_xlabel("ε")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle("ε sweep" + _title_suffix(result))
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def plot_tradeoff(result: ProtocolResult, path: Path) -> Path:
    """SR against N_q on the test dishes, every rule, both modules."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, module in zip(axes, ("m1", "m2"), strict=True):
        for rule in result.config.rules:
            c = result.results[(module, rule, "test")]
            ax.scatter([c.n_queries], [c.success_rate], s=60, color=RULE_COLOURS[rule])
            ax.annotate(
                RULE_TITLES[rule],
                (c.n_queries, c.success_rate),
                textcoords="offset points",
                xytext=(5, 5),
            )
        ax.set_xlabel("N_q (queries on test dishes)")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{module}: success rate against queries")
        ax.grid(alpha=0.3)
    fig.suptitle("Task success vs. workload" + _title_suffix(result))
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path
