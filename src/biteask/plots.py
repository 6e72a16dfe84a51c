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
#: One marker per rule, so rules whose lines coincide stay told apart.
RULE_MARKERS = {"baseline": "s", "always": "D", "rule_1a": "o", "rule_1b": "^", "rule_2": "v"}
#: Per-rule horizontal offset (in ε units) in the sweep: coinciding points sit side by side.
_SWEEP_OFFSET = 0.004


def _title_suffix(result: ProtocolResult) -> str:
    return " (SIMULATED backend)" if result.simulated else f" ({result.backend_name})"


def _integer_ticks(ax: Any) -> None:
    ax.yaxis.set_major_locator(_integer_locator())


def plot_sweeps(result: ProtocolResult, path: Path) -> Path:
    """nMCC, SR and N_q against ε per rule and module; the chosen ε is ringed."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.8), sharex=True)
    rules = result.config.rules
    for row, module in enumerate(("m1", "m2")):
        for col, (metric, label) in enumerate(
            (("nmcc", "nMCC"), ("success_rate", "SR"), ("n_queries", "N_q"))
        ):
            ax = axes[row][col]
            for k, rule in enumerate(rules):
                points = result.sweep[(module, rule)]
                colour, marker = RULE_COLOURS[rule], RULE_MARKERS[rule]
                if rule_takes_epsilon(rule):
                    shift = (k - (len(rules) - 1) / 2) * _SWEEP_OFFSET
                    xs = [(p.epsilon or 0.0) + shift for p in points]
                    ys = [getattr(p.confusion, metric) for p in points]
                    ax.plot(
                        xs,
                        ys,
                        marker=marker,
                        markersize=5,
                        color=colour,
                        alpha=0.85,
                        label=RULE_TITLES[rule],
                    )
                    best = result.best_epsilon[(module, rule)]
                    at = next(i for i, p in enumerate(points) if p.epsilon == best)
                    ax.scatter(
                        [xs[at]], [ys[at]], s=150, facecolors="none", edgecolors=colour, lw=1.8
                    )
                else:
                    ax.axhline(
                        getattr(points[0].confusion, metric),
                        linestyle="--",
                        color=colour,
                        label=RULE_TITLES[rule],
                    )
            ax.set_title(f"{module}: {label} on calibration dishes")
            ax.set_xlabel("ε")
            if metric == "n_queries":
                ax.set_ylim(bottom=0)
                _integer_ticks(ax)
            else:
                ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(
        "ε sweep" + _title_suffix(result) + f"; ring = chosen ε ({result.config.tie_break} ties)"
    )
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def plot_tradeoff(result: ProtocolResult, path: Path) -> Path:
    """SR against N_q on the test dishes, every rule, both modules.

    Rules that land on the same point are fanned out side by side; names go
    in a legend (with each rule's chosen ε), so no label covers a point.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    for ax, module in zip(axes, ("m1", "m2"), strict=True):
        at: dict[tuple[int, float], list[str]] = {}
        for rule in result.config.rules:
            c = result.results[(module, rule, "test")]
            at.setdefault((c.n_queries, round(c.success_rate, 6)), []).append(rule)
        most = 0
        for (n_q, sr), group in sorted(at.items()):
            most = max(most, n_q)
            for k, rule in enumerate(group):
                shift = (k - (len(group) - 1) / 2) * 0.2
                ax.scatter(
                    [n_q + shift],
                    [sr],
                    s=70,
                    color=RULE_COLOURS[rule],
                    marker=RULE_MARKERS[rule],
                    edgecolors="white",
                    linewidths=0.6,
                    zorder=3,
                    label=RULE_TITLES[rule] + _eps_note(result.best_epsilon[(module, rule)]),
                )
        handles, labels = ax.get_legend_handles_labels()
        order = sorted(
            range(len(labels)),
            key=lambda i: result.config.rules.index(
                next(r for r in result.config.rules if labels[i].startswith(RULE_TITLES[r]))
            ),
        )
        ax.legend(
            [handles[i] for i in order], [labels[i] for i in order], fontsize=8, loc="lower right"
        )
        ax.set_xlabel("N_q (queries on test dishes)")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 1.05)
        ax.set_xlim(-0.8, most + 0.8)
        ax.xaxis.set_major_locator(_integer_locator())
        ax.set_title(f"{module}: success rate against queries")
        ax.grid(alpha=0.3)
    fig.suptitle("Task success vs. workload" + _title_suffix(result))
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def _eps_note(epsilon: float | None) -> str:
    return "" if epsilon is None else f" (ε {epsilon:.2f})"


def _integer_locator() -> Any:
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True)
