"""Plots of a protocol run (needs the ``plots`` extra: matplotlib).

* ``sweep.png`` — nMCC, SR and N_q against ε on the calibration dishes, one
  line per rule, one row per module.
* ``tradeoff.png`` — SR against N_q on the test dishes for every rule.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from biteask.protocol.run import ProtocolResult
from biteask.report.results import ResultRow, Results, as_results
from biteask.spec import Split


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


#: Per-rule horizontal offset (in ε units) in the sweep: coinciding points sit side by side.
_SWEEP_OFFSET = 0.004


def _title_suffix(rows_of: Results) -> str:
    return " (SIMULATED backend)" if rows_of.run.simulated else f" ({rows_of.run.backend})"


def _integer_ticks(ax: Any) -> None:
    ax.yaxis.set_major_locator(_integer_locator())


def _sweep_panel(ax: Any, rows_of: Results, module: str, metric: str) -> None:
    """One panel of the sweep: every rule's calibration ``metric`` against ε."""
    rules = rows_of.rules
    for k, rule in enumerate(rules):
        points = rows_of.sweep(module, rule)
        # Colour, marker and title from describe_rule: any registered rule is drawn.
        info = rows_of.rule_info(rule)
        if rows_of.takes_epsilon(rule):
            shift = (k - (len(rules) - 1) / 2) * _SWEEP_OFFSET
            xs = [(p.epsilon or 0.0) + shift for p in points]
            ys = [getattr(p.confusion, metric) for p in points]
            ax.plot(
                xs,
                ys,
                marker=info.marker,
                markersize=5,
                color=info.colour,
                alpha=0.85,
                label=info.title,
            )
            at = next(i for i, p in enumerate(points) if p.best)
            ax.scatter([xs[at]], [ys[at]], s=150, facecolors="none", edgecolors=info.colour, lw=1.8)
        else:
            ax.axhline(
                getattr(points[0].confusion, metric),
                linestyle="--",
                color=info.colour,
                label=info.title,
            )


def plot_sweeps(result: ProtocolResult | Results, path: Path) -> Path:
    """nMCC, SR and N_q against ε per rule and module; the chosen ε is ringed."""
    rows_of = as_results(result)
    plt = _pyplot()
    n = len(rows_of.modules)
    fig, axes = plt.subplots(n, 3, figsize=(12, 3.4 * n), sharex=True, squeeze=False)
    for row, module in enumerate(rows_of.modules):
        for col, (metric, label) in enumerate(
            (("nmcc", "nMCC"), ("success_rate", "SR"), ("n_queries", "N_q"))
        ):
            ax = axes[row][col]
            _sweep_panel(ax, rows_of, module, metric)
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
        "ε sweep" + _title_suffix(rows_of) + f"; ring = chosen ε ({rows_of.run.tie_break} ties)"
    )
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def _tradeoff_panel(ax: Any, rows_of: Results, module: str) -> int:
    """SR against N_q of every rule's test row; returns the largest N_q."""
    at: dict[tuple[int, float], list[ResultRow]] = {}
    for rule in rows_of.rules:
        row = rows_of.best(module, rule, Split.TEST)
        c = row.confusion
        at.setdefault((c.n_queries, round(c.success_rate, 6)), []).append(row)
    most = 0
    for (n_q, sr), group in sorted(at.items(), key=lambda kv: kv[0]):
        most = max(most, n_q)
        for k, row in enumerate(group):
            info = rows_of.rule_info(row.rule)
            shift = (k - (len(group) - 1) / 2) * 0.2
            ax.scatter(
                [n_q + shift],
                [sr],
                s=70,
                color=info.colour,
                marker=info.marker,
                edgecolors="white",
                linewidths=0.6,
                zorder=3,
                label=info.title + _eps_note(row.epsilon),
            )
    # The legend in the tables' rule order (points were drawn in N_q order).
    handles, labels = ax.get_legend_handles_labels()
    titles = [rows_of.rule_info(r).title for r in rows_of.rules]
    order = sorted(
        range(len(labels)),
        key=lambda i: titles.index(next(t for t in titles if labels[i].startswith(t))),
    )
    ax.legend(
        [handles[i] for i in order], [labels[i] for i in order], fontsize=8, loc="lower right"
    )
    return most


def plot_tradeoff(result: ProtocolResult | Results, path: Path) -> Path:
    """SR against N_q on the test dishes, every rule, both modules.

    Rules that land on the same point are fanned out side by side; names go
    in a legend (with each rule's chosen ε), so no label covers a point.
    """
    rows_of = as_results(result)
    plt = _pyplot()
    n = len(rows_of.modules)
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 4.6), squeeze=False)
    for ax, module in zip(axes[0], rows_of.modules, strict=True):
        most = _tradeoff_panel(ax, rows_of, module)
        ax.set_xlabel("N_q (queries on test dishes)")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 1.05)
        ax.set_xlim(-0.8, most + 0.8)
        ax.xaxis.set_major_locator(_integer_locator())
        ax.set_title(f"{module}: success rate against queries")
        ax.grid(alpha=0.3)
    fig.suptitle("Task success vs. workload" + _title_suffix(rows_of))
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def _eps_note(epsilon: float | None) -> str:
    return "" if epsilon is None else f" (ε {epsilon:.2f})"


def _integer_locator() -> Any:
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True)
