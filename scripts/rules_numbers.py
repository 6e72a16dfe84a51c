"""The numbers of docs/results.md's "Rules beyond the paper", computed here and nowhere else.

docs/results.md holds one generated block between ``<!-- rules-numbers:begin -->``
and ``<!-- rules-numbers:end -->``: every rule's SR and questions on the test
dishes (means over seeds 0–199 with the 95% CI of the mean), the questions
each rule needs at the paper's best test SR, the conformal guarantee's terms
on the holdout split, and the repeat-question rate with and without memory.
The Pareto figure (``docs/rules-pareto.png``) is drawn from the same numbers
with ``--plot``.

``--write`` runs the studies (minutes), puts the block into docs/results.md and
keeps what it was rendered from in ``scripts/rules_numbers.json``, with the
same block over seeds 0–1 and the hashes of the code it came from (see
``scripts/numbers_store.py``). ``tests/test_rules_numbers.py`` checks the
block against that file and recomputes only the two seeds.

"Questions at the paper's best SR": the target is the highest mean test SR of
the paper's rules (the baseline included); the best paper rule is the one
that reaches it, and its mean questions are the reference. A conformal rule
is traced over α ∈ ALPHAS (its points joined in order of questions, linearly
interpolated); a rule without a knob is one point, and needs its own
questions if its SR reaches the target, else it does not reach it.

Run: ``python scripts/rules_numbers.py`` (print the block), ``--write``
(docs/results.md and the JSON), ``--check`` (exit 1 if it differs from a full
recomputation), ``--plot PATH``, ``--probe`` (the two-seed block and the code's
hashes, as JSON: what the test runs).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from biteask.protocol.run import ProtocolConfig
from biteask.rules import PAPER_RULES, describe_rule, resolve_rule
from biteask.study import StudyInfo, StudySpec, aggregate, run_seeds
from numbers_store import Reads, probe_output, read_store, run_probe, write_store

#: The references these numbers were measured with: random and the oracle's single point
#: (the policy references thinned_oracle and perfect_blame are not in these blocks).
REFERENCES: tuple[str, ...] = ("random", "oracle")

SCRIPT = Path(__file__).resolve()
#: The page that holds the block (and readme_numbers.py's).
DOC = SCRIPT.parent.parent / "docs" / "results.md"
FIGURE = Path(__file__).resolve().parent.parent / "docs" / "rules-pareto.png"
BEGIN, END = "<!-- rules-numbers:begin -->", "<!-- rules-numbers:end -->"
SEEDS = tuple(range(200))
#: The seeds the test recomputes (the block over these is kept in the JSON).
PROBE_SEEDS = (0, 1)
#: The α of each conformal rule's curve (the default, 0.1, among them).
ALPHAS: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5)
CONFORMAL = ("conformal", "conformal_joint", "conformal_online")
KNOBLESS = ("which_module", "which_module_both", "which_module_m1_first")
#: The rules that see the bite's history (issue 18): a retry asks; expected_cost_bite
#: blames the robot too where it can slip, expected_cost_batch reads the batch, and
#: expected_cost_bite_batch does both (issue 25).
RETRY_RULES = (
    "ask_at_retry",
    "rule_2+retry",
    "conformal+retry",
    "expected_cost",
    "expected_cost_bite",
    "expected_cost_batch",
    "expected_cost_bite_batch",
)
RULES = (*PAPER_RULES, *CONFORMAL, *KNOBLESS, *RETRY_RULES)
MEMORY_RULES = ("rule_2", "conformal", "which_module")
SCOPES = (("m1", "m1 (food item)"), ("m2", "m2 (action)"), ("end_to_end", "end to end"))
#: The profile whose robot fumbles a right bite, measured beside the default (end to end).
SLIPS_PROFILE = "paper-slips"
SLIPS_TITLE = f"end to end, {SLIPS_PROFILE}"


@dataclass(frozen=True)
class Point:
    """One rule at one setting: SR and questions on the test dishes (summaries over seeds)."""

    rule: str
    alpha: float | None
    sr: dict[str, Any]
    questions: dict[str, Any]


def study(
    config: ProtocolConfig, seeds: Sequence[int], profile: str | None = None
) -> dict[str, Any]:
    """``biteask study`` with ``config`` over ``seeds`` (on simulator ``profile``), as
    study.json's dict."""
    spec = StudySpec(config=config, sim_profile=None if profile is None else Path(profile))
    return aggregate(StudyInfo(spec, tuple(seeds)), run_seeds(spec, tuple(seeds)))


def documents(seeds: Sequence[int]) -> dict[str, Any]:
    """Every study the block reads: all rules, the α sweep (holdout at α = 0.1), memory,
    and all rules on :data:`SLIPS_PROFILE` (``slips``; its conformal rules at α = 0.1).

    The sweep is keyed by α written ``f"{α:g}"`` (a JSON key is a string).
    """
    sweep = {
        f"{alpha:g}": study(
            ProtocolConfig(rules=CONFORMAL, alpha=alpha, epsilons=(0.05,), holdout=alpha == 0.1),
            seeds,
        )
        for alpha in ALPHAS
    }
    return {
        "main": study(ProtocolConfig(rules=(*RULES, *REFERENCES)), seeds),
        "sweep": sweep,
        "memory": study(ProtocolConfig(rules=MEMORY_RULES, memory=True), seeds),
        "slips": study(ProtocolConfig(rules=(*RULES, *REFERENCES)), seeds, SLIPS_PROFILE),
    }


def _cell(document: dict[str, Any], scope: str, rule: str) -> dict[str, Any]:
    if scope == "end_to_end":
        result: dict[str, Any] = document["end_to_end"][rule]["test"]
    else:
        result = document["modules"][scope][rule]["test"]
    return result


def random_curve(docs: dict[str, Any], scope: str) -> list[Point]:
    """Random asking's points on the test dishes, one per p (the main study's frontier)."""
    return [
        Point("random", None, p["sr"], p["questions"])
        for p in docs["main"]["frontier"][scope]["random"]
    ]


def versus_random(docs: dict[str, Any], scope: str, rule: str) -> str:
    """ΔSR against random at the rule's own questions, paired by seed, and the verdict."""
    cell = docs["main"]["versus_random"][scope].get(rule)
    if cell is None:
        return "-"
    d = cell["sr_difference"]
    low, high = d["mean_ci_low"], d["mean_ci_high"]
    return f"{d['mean']:+.3f} ({low:+.3f}–{high:+.3f}): {cell['verdict']}"


def points(docs: dict[str, Any], scope: str) -> dict[str, list[Point]]:
    """Per rule, its points on the test dishes (a conformal rule: one per α)."""
    out: dict[str, list[Point]] = {}
    for rule in RULES:
        if rule in CONFORMAL and "sweep" in docs:
            cells: list[tuple[float | None, dict[str, Any]]] = [
                (float(a), _cell(d, scope, rule)) for a, d in docs["sweep"].items()
            ]
        else:  # (without the α sweep, a conformal rule is its point at α = 0.1)
            cells = [(None, _cell(docs["main"], scope, rule))]
        chosen = [Point(rule, a, c["SR"], c["questions"]) for a, c in cells]
        # A rule with a knob (ε, p, k, cost ratio) also has its frontier: every knob
        # value held fixed on the test dishes. The chosen point stays first.
        frontier = docs["main"].get("frontier", {}).get(scope, {}).get(rule, [])
        out[rule] = chosen + [
            Point(rule, None, f["sr"], f["questions"]) for f in frontier if rule not in CONFORMAL
        ]
    return out


def questions_at(curve: Sequence[Point], target: float) -> float | None:
    """The fewest questions at which the curve's mean SR reaches ``target`` (None: never)."""
    ordered = sorted(curve, key=lambda p: (p.questions["mean"], p.sr["mean"]))
    previous: Point | None = None
    for point in ordered:
        q, sr = point.questions["mean"], point.sr["mean"]
        if sr >= target:
            if previous is None or previous.sr["mean"] >= sr:
                return float(q)
            q0, sr0 = previous.questions["mean"], previous.sr["mean"]
            return float(q0 + (q - q0) * (target - sr0) / (sr - sr0))
        if previous is None or sr > previous.sr["mean"]:
            previous = point
    return None


def _mean_ci(summary: dict[str, Any], digits: int) -> str:
    low, high = summary["mean_ci_low"], summary["mean_ci_high"]
    return f"{summary['mean']:.{digits}f} ({low:.{digits}f}–{high:.{digits}f})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(row) + " |" for row in rows),
    ]


def target_of(curves: dict[str, list[Point]]) -> tuple[str, Point]:
    """The paper's rule with the best mean test SR (ties: fewer questions) and its point."""
    best = max(
        PAPER_RULES, key=lambda r: (curves[r][0].sr["mean"], -curves[r][0].questions["mean"])
    )
    return best, curves[best][0]


def equal_success_lines(docs: dict[str, Any], scope: str, title: str) -> list[str]:
    """The table of one scope: each rule at its default and at the paper's best SR."""
    curves = points(docs, scope)
    best, reference = target_of(curves)
    target, reference_q = reference.sr["mean"], reference.questions["mean"]
    header = [
        "Rule",
        "SR",
        "questions",
        "questions at SR ≥ target",
        "× best paper rule's",
        "ΔSR vs random at its questions",
    ]
    rows = []
    for rule in RULES:
        default = next(p for p in curves[rule] if p.alpha in (None, 0.1))
        needed = questions_at(curves[rule], target)
        ratio = "-" if needed is None or reference_q == 0 else f"{needed / reference_q:.2f}"
        # One point: reaching the target with q questions says "at most q".
        one_point = rule in KNOBLESS or (rule in CONFORMAL and "sweep" not in docs)
        bound = "≤ " if one_point else ""
        rows.append(
            [
                row_title(rule, scope),
                _mean_ci(default.sr, 3),
                _mean_ci(default.questions, 2),
                "not reached" if needed is None else f"{bound}{needed:.2f}",
                "-" if ratio == "-" else f"{bound}{ratio}",
                versus_random(docs, scope, rule),
            ]
        )
    rows += reference_rows(docs, scope, target, reference_q)
    said = (
        f"**{title}**: target SR = {target:.3f}, the best paper rule's "
        f"({describe_rule(best).title}, {reference_q:.2f} questions)."
    )
    return [said, "", *_table(header, rows), ""]


#: How a per-module row of the joint conformal rule is titled: it is no module's own rule.
JOINT_NOTE = " (joint bite threshold, not this module's own)"


def row_title(rule: str, scope: str) -> str:
    """The rule's title; ``conformal_joint``'s per-module rows say they hold the joint one."""
    # A NAME+retry rule is known by its title once resolved (a study resolves it; the
    # block rendered from the committed numbers alone must too).
    title = describe_rule(resolve_rule(rule).name).title
    return title + JOINT_NOTE if rule == "conformal_joint" and scope in ("m1", "m2") else title


def reference_rows(
    docs: dict[str, Any], scope: str, target: float, reference_q: float
) -> list[list[str]]:
    """RANDOM (its curve over p) and ORACLE (one point: SR 1) at the same target."""
    rows = []
    for rule in REFERENCES:
        cell = _cell(docs["main"], scope, rule)
        curve = random_curve(docs, scope) if rule == "random" else []
        needed = questions_at(curve, target) if curve else float(cell["questions"]["mean"])
        ratio = "-" if needed is None or reference_q == 0 else f"{needed / reference_q:.2f}"
        rows.append(
            [
                describe_rule(rule).title,
                _mean_ci(cell["SR"], 3),
                _mean_ci(cell["questions"], 2),
                "not reached" if needed is None else f"{needed:.2f}",
                ratio,
                versus_random(docs, scope, rule),
            ]
        )
    return rows


def guarantee_lines(main: dict[str, Any]) -> list[str]:
    """Coverage and autonomous error on the holdout split at α = 0.1 (first timestep)."""
    conformal = main["conformal"]
    header = ["Rule", "scope", "coverage", "autonomous error", "help rate", "set size"]
    rows = []
    for rule in conformal["rules"]:
        for scope, tree in (
            *((m, conformal["modules"][m]) for m in ("m1", "m2")),
            ("end to end", conformal["end_to_end"]),
        ):
            cell = tree[rule]["holdout"]
            size = cell.get("set_size")
            rows.append(
                [row_title(rule, scope), scope]
                + [_mean_ci(cell[k], 3) for k in ("coverage", "autonomous_error", "help_rate")]
                + ["-" if size is None else _mean_ci(size, 2)]
            )
    return [*_table(header, rows), ""]


def memory_lines(docs: dict[str, Any]) -> list[str]:
    """End to end, test dishes: repeat-question rate, questions and SR, without and with memory."""
    header = [
        "Rule",
        "repeat rate",
        "questions",
        "SR",
        "repeat rate (memory)",
        "questions (memory)",
        "SR (memory)",
    ]
    rows = []
    for rule in MEMORY_RULES:
        cells = []
        for doc in (docs["main"], docs["memory"]):
            repeat = doc["repeat_questions"]["end_to_end"][rule]["test"]["rate"]
            e2e = doc["end_to_end"][rule]["test"]
            cells += [_mean_ci(repeat, 3), _mean_ci(e2e["questions"], 2), _mean_ci(e2e["SR"], 3)]
        rows.append([describe_rule(rule).title, *cells])
    return [*_table(header, rows), ""]


def _alphas() -> str:
    return ", ".join(f"{a:g}" for a in ALPHAS)


def block(docs: dict[str, Any]) -> str:
    """The generated block, markers included, from :func:`documents`."""
    n_seeds = docs["main"]["seeds"]["count"]
    lines = [
        BEGIN,
        "<!-- Generated by `python scripts/rules_numbers.py --write`; "
        "tests/test_rules_numbers.py keeps it current. Do not edit by hand. -->",
        "",
        f"SIMULATED. `biteask study --seeds {n_seeds}` on the defaults, test dishes; "
        "each cell: mean over seeds (95% CI of the mean). Conformal rules at α = 0.1; "
        f'their "questions at SR ≥ target" interpolate over α ∈ {{{_alphas()}}}; a rule '
        "with another knob (ε, k, cost ratio) over its frontier (each knob value held "
        "fixed on the test dishes); a rule "
        "without a knob reaches the target at most with its own questions (≤). RANDOM "
        "(asks with probability p; its row at the p chosen like ε, its questions at the "
        "target over its curve in p) and ORACLE (asks exactly when the module is wrong) "
        "are references. \"ΔSR vs random at its questions\": the rule's SR minus random's "
        "at the rule's own questions on the same seed (random's curve of that seed joined "
        "linearly), mean (95% CI of the mean) and whether the CI lies above 0, below, or "
        "holds it.",
        "",
    ]
    for scope, title in SCOPES:
        lines += equal_success_lines(docs, scope, title)
    lines += [
        f"On `{SLIPS_PROFILE}` (`paper` plus the robot's published execution rates: a right "
        "bite slips, and the item is retried; conformal rules at α = 0.1 only):",
        "",
        *equal_success_lines({"main": docs["slips"]}, "end_to_end", SLIPS_TITLE),
    ]
    lines += [
        "**The guarantee on `holdout`** (a fresh draw of the calibration dishes), α = 0.1, "
        "first-timestep decisions:",
        "",
        *guarantee_lines(docs["sweep"]["0.1"]),
        "**Repeat questions, end to end** (a question the same module asked before in the meal), "
        "without and with `--memory`:",
        "",
        *memory_lines(docs),
        END,
    ]
    return "\n".join(lines)


def plot(docs: dict[str, Any], path: Path) -> Path:
    """SR against questions per rule and scope, with the CIs of the means: the Pareto figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SCOPES), figsize=(5.2 * len(SCOPES), 4.4))
    for ax, (scope, title) in zip(axes, SCOPES, strict=True):
        curves = points(docs, scope)
        _references(ax, docs, scope)
        _, reference = target_of(curves)
        ax.axhline(reference.sr["mean"], color="grey", linestyle="--", linewidth=0.8)
        for rule, curve in curves.items():
            info = describe_rule(rule)
            ordered = sorted(curve, key=lambda p: p.questions["mean"])
            xs = [p.questions["mean"] for p in ordered]
            ys = [p.sr["mean"] for p in ordered]
            ax.errorbar(
                xs,
                ys,
                xerr=[
                    [p.questions["mean"] - p.questions["mean_ci_low"] for p in ordered],
                    [p.questions["mean_ci_high"] - p.questions["mean"] for p in ordered],
                ],
                yerr=[
                    [p.sr["mean"] - p.sr["mean_ci_low"] for p in ordered],
                    [p.sr["mean_ci_high"] - p.sr["mean"] for p in ordered],
                ],
                fmt=("--" if rule == "conformal_joint" else "-" if len(curve) > 1 else "")
                + info.marker,
                color=info.colour,
                label=info.title,
                markersize=5,
                linewidth=1,
                capsize=2,
            )
        ax.set_title(f"{title}: SR against questions (test)")
        ax.set_xlabel("questions (mean over seeds)")
        ax.set_ylabel("SR (mean over seeds)")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    # Two rows: one row of every rule ran off the figure's edge.
    fig.legend(handles, labels, loc="lower center", ncol=(len(labels) + 1) // 2, fontsize=8)
    fig.suptitle(
        "SIMULATED: every rule (conformal rules over α), 95% CIs of the means; random "
        "asking over p; the oracle; grey dashes: the paper's best SR"
    )
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return path


def _references(ax: Any, docs: dict[str, Any], scope: str) -> None:
    """Random asking's curve over p (bold line) and the oracle's point (a star)."""
    info = describe_rule("random")
    curve = sorted(random_curve(docs, scope), key=lambda p: p.questions["mean"])
    ax.plot(
        [p.questions["mean"] for p in curve],
        [p.sr["mean"] for p in curve],
        color=info.colour,
        marker=info.marker,
        linewidth=1.8,
        markersize=5,
        label=f"{info.title} (over p)",
        zorder=2,
    )
    oracle = describe_rule("oracle")
    cell = _cell(docs["main"], scope, "oracle")
    ax.scatter(
        [cell["questions"]["mean"]],
        [cell["SR"]["mean"]],
        s=120,
        marker=oracle.marker,
        color=oracle.colour,
        edgecolors="black",
        label=oracle.title,
        zorder=4,
    )


def replace_block(text: str, new_block: str) -> str:
    """``text`` with the block between the markers (markers included) replaced."""
    start, end = text.index(BEGIN), text.index(END) + len(END)
    return text[:start] + new_block + text[end:]


def write(seeds: Sequence[int], figure: Path | None) -> None:
    """Compute, keep what the block (and the figure) read in the JSON, write the doc."""
    docs = Reads(documents(seeds))
    new_block = block(docs)
    if figure is not None:
        plot(docs, figure)
    kept = docs.kept()
    if block(kept) != new_block:  # pragma: no cover - a renderer testing keys it does not read
        raise RuntimeError("the block rendered from the kept inputs differs from the full one")
    write_store(SCRIPT, kept, run_probe(SCRIPT))
    DOC.write_text(replace_block(DOC.read_text(encoding="utf-8"), new_block), "utf-8")


def committed_block() -> str:
    """The block rendered from the committed ``scripts/rules_numbers.json``."""
    return block(read_store(SCRIPT)["inputs"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help="write docs/results.md and the JSON")
    group.add_argument("--check", action="store_true", help="exit 1 if docs/results.md differs")
    group.add_argument("--probe", action="store_true", help="the block over PROBE_SEEDS, as JSON")
    parser.add_argument("--plot", type=Path, help="also draw the Pareto figure here")
    group.add_argument(
        "--replot", type=Path, help="only draw the figure here, from the stored numbers"
    )
    parser.add_argument("--seeds", type=int, default=len(SEEDS), help="seeds 0…N−1 (default 200)")
    args = parser.parse_args()
    if args.replot is not None:
        plot(read_store(SCRIPT)["inputs"], args.replot)
        return 0
    if args.probe:
        print(probe_output(SCRIPT, block(documents(PROBE_SEEDS))))
        return 0
    seeds = tuple(range(args.seeds))
    if args.write:
        write(seeds, args.plot)
        return 0
    docs = documents(seeds)
    new_block = block(docs)
    if args.plot is not None:
        plot(docs, args.plot)
    if args.check:
        text = DOC.read_text(encoding="utf-8")
        return 0 if replace_block(text, new_block) == text else 1
    sys.stdout.write(new_block + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
