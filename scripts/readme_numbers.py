"""The paper's rules' numbers that docs/results.md publishes, computed here and nowhere else.

docs/results.md holds one generated block between ``<!-- numbers:begin -->`` and
``<!-- numbers:end -->``: Table II and the end-to-end results as means and
intervals over seeds 0–199 of ``biteask study``, and the simulator's targets
(``biteask.backends.simulated.check``) as means over the same seeds. Nothing in it is typed
by hand.

``--write`` runs the studies (minutes), puts the block into docs/results.md and
keeps what it was rendered from in ``scripts/readme_numbers.json``, with the
same block over seeds 0–2 and the hashes of the code it came from (see
``scripts/numbers_store.py``). ``tests/test_readme_numbers.py`` checks the
block against that file and recomputes only the three seeds. (The script's
name is from when the block lived in the README.)

Run: ``python scripts/readme_numbers.py`` (print the block),
``--write`` (docs/results.md and the JSON), ``--check`` (exit 1 if it differs
from a full recomputation), ``--probe`` (the three-seed block and the code's
hashes, as JSON: what the test runs).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.backends.simulated.check import measure_seeds, paper_targets, summarize
from biteask.foods import default_catalog, load_dishes
from biteask.protocol.run import ProtocolConfig, TieBreak, run_protocol
from biteask.report import paper_tables
from biteask.rules import PAPER_RULES, describe_rule
from biteask.spec import MODULES
from biteask.study import StudyInfo, StudySpec, aggregate, run_seeds
from numbers_store import Reads, probe_output, read_store, run_probe, write_store

#: The references these numbers were measured with: random and the oracle's single point
#: (the policy references thinned_oracle and perfect_blame are not in these blocks).
REFERENCES: tuple[str, ...] = ("random", "oracle")

SCRIPT = Path(__file__).resolve()
#: The page that holds the block.
DOC = SCRIPT.parent.parent / "docs" / "results.md"
BEGIN, END = "<!-- numbers:begin -->", "<!-- numbers:end -->"
SEEDS = tuple(range(200))
#: The seeds the test recomputes (the block over these is kept in the JSON).
PROBE_SEEDS = (0, 1, 2)
MODULE_NAMES = {"m1": "m1 (food item)", "m2": "m2 (action)"}
RANDOM_COLUMN = "ΔSR vs random at its questions"


def _cell(summary: dict[str, Any], digits: int) -> str:
    """mean [2.5th, 97.5th percentile]."""
    return (
        f"{summary['mean']:.{digits}f} "
        f"[{summary['ci_low']:.{digits}f}, {summary['ci_high']:.{digits}f}]"
    )


def _mean_ci(summary: dict[str, Any]) -> str:
    """mean (95% CI of the mean)."""
    return (
        f"{summary['mean']:+.3f} ({summary['mean_ci_low']:+.3f} to {summary['mean_ci_high']:+.3f})"
    )


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(row) + " |" for row in rows),
    ]


#: The paper's rules and the two references (random asking, the oracle).
RULES = (*PAPER_RULES, *REFERENCES)


def study_document(seeds: tuple[int, ...], tie_break: TieBreak = "smallest") -> dict[str, Any]:
    """``biteask study`` over ``seeds`` on the built-in defaults (the references beside the
    paper's rules), as study.json's dict."""
    spec = StudySpec(config=ProtocolConfig(rules=RULES, tie_break=tie_break))
    return aggregate(StudyInfo(spec, seeds), run_seeds(spec, seeds))


def tied_sweeps(seeds: tuple[int, ...]) -> dict[str, int]:
    """Sweeps whose top (nMCC, SR) several ε share (``tied``) of all (``total``) over seeds."""
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    tied = total = 0
    for seed in seeds:
        result = run_protocol(
            SimulatedBackend(catalog, seed=seed),
            dishes,
            catalog,
            ProtocolConfig(seed=seed, end_to_end=False),
            keep_tables=False,
        )
        for points in result.sweep.values():
            if len(points) < 2:
                continue  # a rule without ε (the baseline) has nothing to break
            # Rounded as select_best rounds them.
            keys = [
                (round(p.confusion.nmcc, 10), round(p.confusion.success_rate, 10)) for p in points
            ]
            total += 1
            tied += keys.count(max(keys)) > 1
    return {"tied": tied, "total": total}


def tie_break_lines(
    doc: dict[str, Any], largest: dict[str, Any], ties: dict[str, Any]
) -> list[str]:
    """What the tie-break does to the test results (N_q and SR, both modules)."""
    tied, total = ties["tied"], ties["total"]
    rows = []
    for rule in doc["settings"]["rules"]:
        row = [describe_rule(rule).title]
        for module in (m.name for m in MODULES):
            for d in (doc, largest):
                test = d["modules"][module][rule]["test"]
                row.append(f"{test['Nq']['mean']:.1f}, {test['SR']['mean']:.2f}")
        rows.append(row)
    header = ["Rule", "m1 smallest", "m1 largest", "m2 smallest", "m2 largest"]
    smallest = min(doc["settings"]["epsilons"])
    chosen = [
        f"{module} {describe_rule(rule).title} on {counts['counts'][repr(float(smallest))]}"
        for module, by_rule in doc["best_epsilon"].items()
        for rule, counts in by_rule.items()
        if rule in ("rule_1a", "rule_1b")
    ]
    return [
        f"**The tie-break decides much.** In {tied} of {total} calibration sweeps (seeds × "
        "modules × rules with an ε), several ε share the top (nMCC, SR), so the tie-break "
        f"picks the ε. With the default, ε = {smallest:.2f} (where w < ε never holds for "
        f"Rules 1a and 1b) is chosen by {', '.join(chosen)} of the {doc['seeds']['count']} "
        "seeds. Mean N_q and mean SR on the test dishes, same seeds, "
        "`--tie-break smallest` against `--tie-break largest`:",
        "",
        *_table(header, rows),
        "",
    ]


def versus_random(doc: dict[str, Any], scope: str, rule: str) -> str:
    """The rule against random at its own questions: ΔSR (95% CI of the mean), paired by seed."""
    cell = doc.get("versus_random", {}).get(scope, {}).get(rule)
    if cell is None:
        return "-"
    d = cell["sr_difference"]
    return f"{_mean_ci(d)}: {cell['verdict']}"


#: What the column against random is, said once above the tables.
RANDOM_NOTE = (
    f"\"{RANDOM_COLUMN}\": the rule's SR minus random asking's SR at the rule's own "
    "questions on the same seed (random's curve over p of that seed, joined linearly), "
    "mean (95% CI of the mean), and whether that CI lies above 0 (beats random), below "
    "it, or holds 0 (no difference)."
)


def module_lines(doc: dict[str, Any]) -> list[str]:
    """Table II on the test dishes: ours over seeds beside the paper's single run."""
    paper = paper_tables()["modules"]
    lines: list[str] = []
    for module in (m.name for m in MODULES):
        rows = []
        for rule in doc["settings"]["rules"]:
            test = doc["modules"][module][rule]["test"]
            theirs = paper[module].get(rule, {}).get("test")
            rows.append(
                [
                    describe_rule(rule).title,
                    _cell(test["Nq"], 1),
                    _cell(test["nMCC"], 2),
                    _cell(test["SR"], 2),
                    "-"
                    if theirs is None
                    else f"{theirs['Nq']}, {theirs['nMCC']:.2f}, {theirs['SR']:.2f}",
                    versus_random(doc, module, rule),
                ]
            )
        header = ["Rule", "N_q", "nMCC", "SR", "paper (N_q, nMCC, SR)", RANDOM_COLUMN]
        lines += [f"**{MODULE_NAMES[module]}, test dishes**", "", *_table(header, rows), ""]
    return lines


def difference_lines(doc: dict[str, Any]) -> list[str]:
    """Each rule's paired SR gain over the baseline, test dishes, with the CI of its mean."""
    diffs = doc["differences_vs_baseline"]
    rows = []
    for rule in doc["settings"]["rules"]:
        if rule == diffs["baseline"]:
            continue
        row = [describe_rule(rule).title]
        for module in (m.name for m in MODULES):
            d = diffs["modules"][module][rule]["test"]["SR"]
            row.append(f"{_mean_ci(d)}; higher on {d['frac_positive']:.0%} of seeds")
        d = diffs["end_to_end"][rule]["test"]["SR"]
        row.append(_mean_ci(d))
        rows.append(row)
    return [
        "**SR gain over the baseline on the same seed, test dishes** (mean, 95% CI of the mean):",
        "",
        *_table(["Rule", "m1", "m2", "end to end"], rows),
        "",
    ]


def end_to_end_lines(doc: dict[str, Any]) -> list[str]:
    """Both modules together, test dishes."""
    rows = [
        [
            describe_rule(rule).title,
            _cell(doc["end_to_end"][rule]["test"]["Nq"], 1),
            _cell(doc["end_to_end"][rule]["test"]["questions"], 1),
            _cell(doc["end_to_end"][rule]["test"]["SR"], 2),
            versus_random(doc, "end_to_end", rule),
        ]
        for rule in doc["settings"]["rules"]
    ]
    return [
        "**End to end, test dishes** (a timestep succeeds only if every module asked or "
        "was right; N_q counts timesteps with a question, questions every question):",
        "",
        *_table(["Rule", "N_q", "questions", "SR", RANDOM_COLUMN], rows),
        "",
    ]


def simulator_values(seeds: tuple[int, ...]) -> dict[str, list[float]]:
    """Each simulator statistic's value on each seed."""
    catalog = default_catalog()
    measured = measure_seeds(catalog, load_dishes(catalog), seeds)
    return {key: [float(v) for v in values] for key, values in measured.items()}


def simulator_lines(measured: dict[str, Any], n_seeds: int) -> list[str]:
    """The simulator's targets: paper, mean over seeds, 95% CI of the mean, band."""
    values = {key: np.asarray(v, dtype=float) for key, v in measured.items()}
    rows = [
        [
            s.target.label,
            s.target.paper_text,
            f"{s.mean:.3f}",
            f"[{s.ci_low:.3f}, {s.ci_high:.3f}]",
            f"{s.target.low:.3g} to {s.target.high:.3g}",
            "pass" if s.passed else "FAIL",
        ]
        for s in summarize(paper_targets(paper_tables()), values)
    ]
    return [
        f"**The simulator against the paper**, means over the same {n_seeds} seeds "
        "(`python benchmarks/simulator_profile.py`):",
        "",
        *_table(["statistic", "paper", "mean", "95% CI of the mean", "target", ""], rows),
        "",
    ]


def compute(seeds: tuple[int, ...]) -> dict[str, Any]:
    """Everything the block is rendered from, over ``seeds`` (the slow part)."""
    return {
        "study": study_document(seeds),
        "largest": study_document(seeds, "largest"),
        "ties": tied_sweeps(seeds),
        "simulator": simulator_values(seeds),
    }


def render(inputs: dict[str, Any]) -> str:
    """The generated block, markers included, from :func:`compute`'s inputs."""
    doc = inputs["study"]
    n = doc["seeds"]["count"]
    lines = [
        BEGIN,
        "<!-- Generated by `python scripts/readme_numbers.py --write`; "
        "tests/test_readme_numbers.py keeps it current. Do not edit by hand. -->",
        "",
        f"SIMULATED. `biteask study --seeds {n}` on the defaults (T = 5, N_batch = 10, "
        f"{doc['items']['calibration']} calibration and {doc['items']['test']} test items, "
        f"best ε by {doc['selection']}). Each cell is the mean over {n} seeds, then "
        "[2.5th, 97.5th percentile]: where a single run lands 95% of the time. "
        "RANDOM asks with probability p (chosen like ε); ORACLE asks exactly when the "
        f"module is wrong (the engine decides it); both are references. {RANDOM_NOTE}",
        "",
        *module_lines(doc),
        *difference_lines(doc),
        *end_to_end_lines(doc),
        *tie_break_lines(doc, inputs["largest"], inputs["ties"]),
        *simulator_lines(inputs["simulator"], n),
        END,
    ]
    return "\n".join(lines)


def replace_block(text: str, new_block: str) -> str:
    """``text`` with its generated block replaced by ``new_block``."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"{DOC.name} has no {BEGIN} … {END} block")
    return text[:start] + new_block + text[end + len(END) :]


def block(seeds: tuple[int, ...] = SEEDS) -> str:
    """The block computed now over ``seeds`` (minutes for the 200 seeds)."""
    return render(compute(seeds))


def write() -> None:
    """Compute over SEEDS, keep what the block reads (and the probe) in the JSON, write the doc."""
    inputs = Reads(compute(SEEDS))
    new = render(inputs)
    kept = inputs.kept()
    if render(kept) != new:  # pragma: no cover - a renderer that tests keys without reading them
        raise RuntimeError("the block rendered from the kept inputs differs from the full one")
    write_store(SCRIPT, kept, run_probe(SCRIPT))
    DOC.write_text(replace_block(DOC.read_text(encoding="utf-8"), new), encoding="utf-8")


def committed_block() -> str:
    """The block rendered from the committed ``scripts/readme_numbers.json``."""
    return render(read_store(SCRIPT)["inputs"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help="write docs/results.md and the JSON")
    group.add_argument("--check", action="store_true", help="exit 1 if docs/results.md differs")
    group.add_argument("--probe", action="store_true", help="the block over PROBE_SEEDS, as JSON")
    args = parser.parse_args()
    if args.probe:
        print(probe_output(SCRIPT, block(PROBE_SEEDS)))
        return 0
    if args.write:
        write()
        return 0
    new = block()
    if not args.check:
        print(new)
        return 0
    if replace_block(DOC.read_text(encoding="utf-8"), new) != DOC.read_text(encoding="utf-8"):
        print("docs/results.md's numbers are stale: run python scripts/readme_numbers.py --write")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
