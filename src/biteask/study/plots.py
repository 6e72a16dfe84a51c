"""Plots of a study (needs the ``plots`` extra: matplotlib).

* ``distributions.png`` — per rule, the distribution over seeds (box: quartiles,
  whiskers: 2.5th–97.5th percentiles, the study's ``ci_low``/``ci_high``;
  triangle: mean) of SR and N_q on the test dishes, for m1, m2 and end to end.
* ``tradeoff.png`` — SR against questions on the test dishes, one point per
  rule at the means; thin bars: 2.5th–97.5th percentiles over seeds; thick
  bars: the 95% CI of the mean; lines: each rule's frontier (its knob held
  fixed at each value, study.json ``frontier``), random's bold; the oracle a
  star (it asks exactly at the wrong answers: SR 1).
* ``reliability.png`` (a study beyond the paper's rules) — per module, the
  pooled reliability diagram of the calibration sets' top confidences.

The same study writes the same bytes (fixed metadata, as :mod:`biteask.report.plots`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from biteask.report.plots import _pyplot
from biteask.rules import describe_rule
from biteask.spec import Mode
from biteask.study.runs import SeedMetrics
from biteask.study.summary import end_to_end_values, module_values, study_modules


def _suffix(document: dict[str, Any]) -> str:
    over = "bootstrap resamples" if document["kind"] == "bootstrap" else "seeds"
    source = "SIMULATED backend" if document["simulated"] else str(document["backend"])
    return f" — {document['seeds']['count']} {over} ({source})"


def _panels(document: dict[str, Any]) -> list[tuple[str, str]]:
    """(key, title) of every panel row: m1, m2 and, if run, end to end."""
    rows = [(name, name) for name, _ in study_modules(document)]
    if document["end_to_end"]:
        rows.append((Mode.END_TO_END.value, "end to end"))
    return rows


def plot_distributions(
    document: dict[str, Any], per_seed: Sequence[SeedMetrics], path: Path
) -> Path:
    """Box plots of SR and N_q per rule over seeds (test dishes)."""
    plt = _pyplot()
    rules = document["settings"]["rules"]
    rows = _panels(document)
    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 3.2 * len(rows)), squeeze=False)
    for r, (key, title) in enumerate(rows):
        for c, (metric, label) in enumerate((("SR", "SR"), ("Nq", "N_q"))):
            ax = axes[r][c]
            data = [
                end_to_end_values(per_seed, rule, "test", metric)
                if key == Mode.END_TO_END
                else module_values(per_seed, key, rule, "test", metric)
                for rule in rules
            ]
            boxes = ax.boxplot(
                data, whis=(2.5, 97.5), showmeans=True, patch_artist=True, showfliers=False
            )
            for patch, rule in zip(boxes["boxes"], rules, strict=True):
                patch.set_facecolor(describe_rule(rule).colour)
                patch.set_alpha(0.5)
            # Set ticks by hand: the keyword for box labels changed name in matplotlib 3.9.
            ax.set_xticks(range(1, len(rules) + 1), [describe_rule(x).title for x in rules])
            if metric == "SR":
                ax.set_ylim(-0.02, 1.02)
            else:
                # Questions per run are whole numbers.
                from matplotlib.ticker import MaxNLocator

                ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_title(f"{title}: {label} on test dishes")
            ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Spread over runs" + _suffix(document))
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def _cell(document: dict[str, Any], key: str, rule: str) -> dict[str, Any]:
    """The test-dish summaries of ``rule`` in panel ``key`` (a module or end to end)."""
    if key == Mode.END_TO_END:
        cell: dict[str, Any] = document["end_to_end"][rule]["test"]
    else:
        cell = document["modules"][key][rule]["test"]
    return cell


def _interval_bars(ax: Any, x: dict[str, Any], y: dict[str, Any], colour: str) -> None:
    """Thin: 2.5th–97.5th percentiles; thick: the CI of the mean; drawn from end to end.

    A percentile interval need not hold the mean (49 seeds at SR 1 and one at
    0: the mean is 0.98, the 2.5th percentile 1), so the bars are segments
    between the interval's ends, not error bars around the mean (which would
    need a negative length there).
    """
    for low, high, width in (("ci_low", "ci_high", 1.0), ("mean_ci_low", "mean_ci_high", 3.0)):
        if x[low] is None or y[low] is None:
            continue
        ax.plot([x[low], x[high]], [y["mean"]] * 2, color=colour, linewidth=width, alpha=0.8)
        ax.plot([x["mean"]] * 2, [y[low], y[high]], color=colour, linewidth=width, alpha=0.8)


def _frontier_curves(ax: Any, document: dict[str, Any], key: str) -> None:
    """Each rule's frontier (knob fixed at each value): random's bold, the others faint."""
    frontier = document.get("frontier", {}).get(key, {})
    for rule, points in frontier.items():
        info = describe_rule(rule)
        ordered = sorted(points, key=lambda p: p["questions"]["mean"])
        reference = rule == "random"
        ax.plot(
            [p["questions"]["mean"] for p in ordered],
            [p["sr"]["mean"] for p in ordered],
            color=info.colour,
            linewidth=1.6 if reference else 0.8,
            linestyle="-" if reference else ":",
            marker=info.marker if reference else None,
            markersize=4,
            alpha=0.9 if reference else 0.5,
            zorder=2,
            label=f"{info.title} over {document['frontier']['knobs'][rule]}" if reference else None,
        )


def plot_tradeoff(document: dict[str, Any], path: Path) -> Path:
    """SR against questions (test dishes) per rule, with intervals, and the frontiers."""
    plt = _pyplot()
    rules = document["settings"]["rules"]
    rows = _panels(document)
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 4.2), squeeze=False)
    for ax, (key, title) in zip(axes[0], rows, strict=True):
        _frontier_curves(ax, document, key)
        for rule in rules:
            cell = _cell(document, key, rule)
            x, y = cell["questions"], cell["SR"]
            info = describe_rule(rule)
            _interval_bars(ax, x, y, info.colour)
            # A legend, not labels by the points: rules often sit on top of each other.
            ax.scatter(
                [x["mean"]],
                [y["mean"]],
                s=90 if rule == "oracle" else 50,
                color=info.colour,
                marker=info.marker,
                edgecolors="black" if rule == "oracle" else None,
                zorder=3,
                label=info.title,
            )
        ax.legend(fontsize=8, loc="lower right")
        ax.set_xlabel("questions on test dishes (mean)")
        ax.set_ylabel("SR (mean)")
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{title}: success against questions")
        ax.grid(alpha=0.3)
    fig.suptitle(
        "Thin: 95% of runs (2.5th–97.5th percentile); thick: 95% CI of the mean; "
        "lines: knob held fixed" + _suffix(document),
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path


def plot_reliability(document: dict[str, Any], path: Path) -> Path:
    """``reliability.png``: per module, accuracy against confidence in the pooled bins.

    The calibration sets of every seed pooled (``calibration_error`` of
    study.json): bars at each bin's accuracy, dots at its mean confidence, the
    diagonal where they would meet if the confidences were calibrated.
    """
    plt = _pyplot()
    error = document["calibration_error"]
    names = [name for name, _ in study_modules(document)]
    fig, axes = plt.subplots(1, len(names), figsize=(4.6 * len(names), 4.2), squeeze=False)
    for ax, module in zip(axes[0], names, strict=True):
        bins = [b for b in error[module]["reliability"] if b["count"]]
        width = 1.0 / error["bins"]
        ax.bar(
            [b["low"] for b in bins],
            [b["accuracy"] for b in bins],
            width=width,
            align="edge",
            color="tab:blue",
            alpha=0.6,
            edgecolor="black",
            label="accuracy",
        )
        ax.scatter(
            [b["confidence"] for b in bins],
            [b["accuracy"] for b in bins],
            color="black",
            s=12,
            zorder=3,
            label="mean confidence",
        )
        ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=0.8)
        ece = error[module]["ece_pooled"]
        ax.set_title(f"{module}: top confidence, ECE {ece:.3f} (pooled)")
        ax.set_xlabel("top confidence / 100 (calibration set)")
        ax.set_ylabel("share right")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.05)
        ax.legend(fontsize=8, loc="upper left")
        ax.grid(alpha=0.3)
    fig.suptitle("Reliability of the confidences" + _suffix(document), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path
