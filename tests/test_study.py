"""`biteask study`: the seeds parser, hand-checked aggregation, study.json's schema, the CLI.

No number of today's simulator is pinned: aggregation is checked on per-seed
metrics typed in here, and real runs are checked for shape and consistency.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from biteask.calibration import ConfidenceIntervals
from biteask.cli.study import register
from biteask.errors import BiteaskInputError
from biteask.foods import Split
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.protocol.run import ProtocolConfig
from biteask.protocol.simulation import SimulationSettings
from biteask.study import (
    STUDY_SCHEMA,
    SeedMetrics,
    StudyInfo,
    StudySpec,
    aggregate,
    parse_seeds,
    run_seeds,
    seed_ranges,
    seeds_csv,
    study_markdown,
    summarize,
    write_study,
)

# ----------------------------------------------------------------- seeds ---


def test_seeds_count_range_and_lists() -> None:
    assert parse_seeds("200") == tuple(range(200))
    assert parse_seeds("0-199") == tuple(range(200))
    assert parse_seeds(" 5 - 7 ") == (5, 6, 7)
    assert parse_seeds("1") == (0,)
    assert parse_seeds("20-21,0-1") == (0, 1, 20, 21)  # sorted: the same seeds, the same study
    assert parse_seeds("4-4") == (4,)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", "expected a count"),
        ("abc", "expected a count"),
        ("-3", "expected a count"),
        ("1.5", "expected a count"),
        ("0", "must be >= 1"),
        ("9-3", "ends before it starts"),
        ("1,,2", "expected a count"),
        ("3,1-2", "seed 1 is named more than once"),
    ],
)
def test_bad_seeds_name_the_option(text: str, problem: str) -> None:
    with pytest.raises(BiteaskInputError, match=problem) as caught:
        parse_seeds(text)
    assert "--seeds" in str(caught.value)


def test_seed_ranges_are_exact() -> None:
    assert seed_ranges([0, 1, 2, 5, 7, 8]) == [[0, 2], [5, 5], [7, 8]]
    assert seed_ranges(list(range(1000))) == [[0, 999]]


# ----------------------------------------------------------- aggregation ---


def test_summary_by_hand() -> None:
    s = summarize([1.0, 2.0, 3.0, 4.0])
    assert s["n"] == 4
    assert s["mean"] == 2.5
    # numpy's linear percentile: position p/100 · (n − 1) between order statistics.
    # 2.5%: 0.075 → 1 + 0.075 · (2 − 1) = 1.075; 97.5%: 2.925 → 3 + 0.925 · 1 = 3.925.
    assert s["ci_low"] == 1.075
    assert s["ci_high"] == 3.925
    # std (ddof 1) = √((2.25 + 0.25 + 0.25 + 2.25) / 3) = √(5/3) = 1.290994;
    # t(0.975, 3) = 3.182446; half width = 3.182446 · 1.290994 / √4 = 2.054260.
    assert s["std"] == pytest.approx(1.290994, abs=1e-6)
    assert s["mean_ci_low"] == pytest.approx(2.5 - 2.054260, abs=1e-6)
    assert s["mean_ci_high"] == pytest.approx(2.5 + 2.054260, abs=1e-6)
    assert (s["min"], s["max"]) == (1.0, 4.0)


def test_summary_of_one_value_and_of_constants() -> None:
    one = summarize([0.7])
    assert (one["mean"], one["ci_low"], one["ci_high"]) == (0.7, 0.7, 0.7)
    assert one["std"] is one["mean_ci_low"] is one["mean_ci_high"] is None
    flat = summarize([0.5] * 10)
    assert flat["mean_ci_low"] == flat["mean_ci_high"] == 0.5
    assert json.dumps(summarize([-1e-12, 1e-12]))  # no "-0.0" and no NaN
    assert "-0.0" not in json.dumps(summarize([-1e-12, 1e-12]))
    with pytest.raises(ValueError):
        summarize([])


CONFIG = ProtocolConfig(rules=("baseline", "rule_1a"), epsilons=(0.1, 0.2))
# m1, rule 1a, test, per seed (TP, TN, FP, FN) over 4 timesteps:
# SR = (TP + FP + TN) / 4 = 0.25, 0.5, 0.75, 1.0 and N_q = TP + FP = 0, 1, 2, 2.
RULE_1A_TEST = [
    Confusion(0, 1, 0, 3),
    Confusion(1, 1, 0, 2),
    Confusion(1, 1, 1, 1),
    Confusion(2, 2, 0, 0),
]
BASELINE_TEST = Confusion(tp=0, tn=1, fp=0, fn=3)  # SR 0.25, N_q 0 on every seed
CALIBRATION = Confusion(tp=0, tn=4, fp=0, fn=0)
BEST = [0.1, 0.2, 0.2, 0.1]
TOP_MEAN = [90.0, 92.0, 94.0, 96.0]


def hand_seeds() -> list[SeedMetrics]:
    out = []
    for s in range(4):
        confusions: dict[tuple[str, str, Split], Confusion] = {}
        for module in ("m1", "m2"):
            for rule in CONFIG.rules:
                confusions[(module, rule, "calibration")] = CALIBRATION
                confusions[(module, rule, "test")] = BASELINE_TEST
        confusions[("m1", "rule_1a", "test")] = RULE_1A_TEST[s]
        # End to end: 4 timesteps, questions 0, 2, 4, 6, successes 1, 2, 3, 4.
        e2e = EndToEndOutcome(Confusion(tp=min(s, 4), tn=4 - min(s, 4), fp=0, fn=0), s + 1, 2 * s)
        base = EndToEndOutcome(Confusion(0, 1, 0, 3), 1, 0)
        out.append(
            SeedMetrics(
                seed=s,
                confusions=confusions,
                best_epsilon={
                    ("m1", "baseline"): None,
                    ("m2", "baseline"): None,
                    ("m1", "rule_1a"): BEST[s],
                    ("m2", "rule_1a"): 0.2,
                },
                end_to_end={
                    ("baseline", "calibration"): base,
                    ("baseline", "test"): base,
                    ("rule_1a", "calibration"): e2e,
                    ("rule_1a", "test"): e2e,
                },
                intervals={
                    "m1": ConfidenceIntervals(TOP_MEAN[s], 10.0, 5.0, 2.0, 24),
                    "m2": ConfidenceIntervals(93.0, 11.0, 6.0, 3.0, 24),
                },
                n_items={"calibration": 4, "test": 4},
                backend_name="simulated",
                backend_model="hand",
                simulated=True,
            )
        )
    return out


def hand_document() -> dict[str, Any]:
    return aggregate(StudyInfo(StudySpec(config=CONFIG), (0, 1, 2, 3)), hand_seeds())


def test_aggregation_by_hand() -> None:
    doc = hand_document()
    sr = doc["modules"]["m1"]["rule_1a"]["test"]["SR"]
    # SR 0.25, 0.5, 0.75, 1.0: mean 0.625; 2.5%: 0.25 + 0.075 · 0.25 = 0.26875;
    # 97.5%: 0.75 + 0.925 · 0.25 = 0.98125; std = √(0.3125 / 3) = 0.322749;
    # half width of the t interval = 3.182446 · 0.322749 / 2 = 0.513565.
    assert (sr["mean"], sr["ci_low"], sr["ci_high"]) == (0.625, 0.26875, 0.98125)
    assert sr["mean_ci_low"] == pytest.approx(0.625 - 0.513565, abs=1e-6)
    assert sr["mean_ci_high"] == pytest.approx(0.625 + 0.513565, abs=1e-6)
    nq = doc["modules"]["m1"]["rule_1a"]["test"]["Nq"]
    # N_q 0, 1, 2, 2: mean 1.25; 2.5%: 0 + 0.075 · 1; 97.5%: between 2 and 2.
    assert (nq["mean"], nq["ci_low"], nq["ci_high"]) == (1.25, 0.075, 2.0)
    assert doc["modules"]["m1"]["rule_1a"]["test"]["questions"] == nq
    nmcc = doc["modules"]["m1"]["rule_1a"]["test"]["nMCC"]
    assert nmcc["mean"] == pytest.approx(sum(c.nmcc for c in RULE_1A_TEST) / 4, abs=1e-6)
    base = doc["modules"]["m1"]["baseline"]["test"]["SR"]
    assert (base["mean"], base["ci_low"], base["ci_high"], base["std"]) == (0.25, 0.25, 0.25, 0.0)


def test_paired_differences_by_hand() -> None:
    diff = hand_document()["differences_vs_baseline"]
    assert diff["baseline"] == "baseline"
    sr = diff["modules"]["m1"]["rule_1a"]["test"]["SR"]
    # Rule 1a − baseline per seed: 0, 0.25, 0.5, 0.75.
    assert (sr["mean"], sr["ci_low"], sr["ci_high"]) == (0.375, 0.01875, 0.73125)
    assert (sr["frac_positive"], sr["frac_negative"]) == (0.75, 0.0)
    same = diff["modules"]["m2"]["rule_1a"]["test"]["SR"]
    assert (same["mean"], same["frac_positive"], same["frac_negative"]) == (0.0, 0.0, 0.0)
    e2e = diff["end_to_end"]["rule_1a"]["test"]["questions"]
    assert e2e["mean"] == 3.0  # 0, 2, 4, 6 minus 0


def test_end_to_end_best_epsilon_and_calibration_by_hand() -> None:
    doc = hand_document()
    e2e = doc["end_to_end"]["rule_1a"]["test"]
    assert e2e["questions"]["mean"] == 3.0  # 0, 2, 4, 6
    assert e2e["Nq"]["mean"] == 1.5  # timesteps with a question (TP + FP): 0, 1, 2, 3
    assert e2e["SR"]["mean"] == 0.625  # successes 1, 2, 3, 4 of 4 timesteps
    best = doc["best_epsilon"]["m1"]
    assert "baseline" not in best
    assert best["rule_1a"]["counts"] == {"0.1": 2, "0.2": 2}
    assert best["rule_1a"]["mode"] == 0.1  # a tie goes to the smallest ε
    assert best["rule_1a"]["summary"]["mean"] == 0.15
    top = doc["calibration_intervals"]["m1"]["top_mean"]
    assert (top["mean"], top["min"], top["max"]) == (93.0, 90.0, 96.0)
    assert doc["seeds"] == {"count": 4, "ranges": [[0, 3]]}
    assert doc["items"] == {"calibration": 4, "test": 4}


def test_aggregation_needs_seed_order() -> None:
    seeds = hand_seeds()
    with pytest.raises(ValueError, match="seed order"):
        aggregate(StudyInfo(StudySpec(config=CONFIG), (0, 1, 2, 3)), seeds[::-1])


def test_without_a_baseline_there_are_no_differences() -> None:
    config = ProtocolConfig(rules=("rule_1a",), epsilons=(0.1, 0.2))
    seeds = hand_seeds()
    doc = aggregate(StudyInfo(StudySpec(config=config), (0, 1, 2, 3)), seeds)
    assert doc["differences_vs_baseline"] == {"baseline": None, "modules": {}, "end_to_end": {}}
    assert set(doc["modules"]["m1"]) == {"rule_1a"}


def test_per_seed_csv_and_markdown() -> None:
    seeds = hand_seeds()
    rows = list(csv.DictReader(io.StringIO(seeds_csv(seeds))))
    # Per seed: 2 modules × 2 rules × 2 splits, plus 2 rules × 2 splits end to end.
    assert len(rows) == 4 * (8 + 4)
    first = next(
        r
        for r in rows
        if (r["seed"], r["module"], r["rule"], r["split"]) == ("2", "m1", "rule_1a", "test")
    )
    assert (first["TP"], first["FP"], first["TN"], first["FN"], first["Nq"]) == (
        "1",
        "1",
        "1",
        "1",
        "2",
    )
    assert first["SR"] == "0.750000" and first["best_epsilon"] == "0.2"
    text = study_markdown(hand_document())
    assert "SIMULATED" in text
    assert "0.62 [0.27, 0.98]" in text  # m1 rule 1a test SR: mean [2.5%, 97.5%]


# ---------------------------------------------------- study.json schema ---

SUMMARY_KEYS = {
    "mean",
    "std",
    "ci_low",
    "ci_high",
    "mean_ci_low",
    "mean_ci_high",
    "min",
    "max",
    "n",
}
SMALL = ProtocolConfig(
    rules=("baseline", "rule_1a", "rule_2"),
    epsilons=(0.2, 0.4),
    settings=SimulationSettings(3, 4),
)


def test_study_json_schema_of_a_real_run(tmp_path: Path) -> None:
    spec = StudySpec(config=SMALL)
    seeds = (3, 4, 5)
    document, written = write_study(
        StudyInfo(spec, seeds), run_seeds(spec, seeds), tmp_path, plots=False
    )
    assert {p.name for p in written} == {"study.json", "study.md", "seeds.csv", "calibration.csv"}
    doc = json.loads((tmp_path / "study.json").read_text())
    assert doc == document
    assert doc["schema"] == STUDY_SCHEMA
    assert set(doc) == {
        "schema",
        "simulated",
        "note",
        "kind",
        "backend",
        "model",
        "settings",
        "selection",
        "intervals",
        "seeds",
        "items",
        "modules",
        "end_to_end",
        "calibration_intervals",
        "best_epsilon",
        "differences_vs_baseline",
        "frontier",
    }
    # Each rule with a knob at every value of its grid, on the test dishes (no random: no
    # versus_random).
    assert doc["frontier"]["knobs"] == {"rule_1a": "epsilon", "rule_2": "epsilon"}
    for scope in ("m1", "m2", "end_to_end"):
        points = doc["frontier"][scope]["rule_2"]
        assert [p["knob"] for p in points] == [0.2, 0.4]
        assert set(points[0]["sr"]) == SUMMARY_KEYS and points[0]["questions"]["n"] == 3
    assert doc["simulated"] is True and "SIMULATED" in doc["note"] and doc["kind"] == "seeds"
    assert doc["seeds"] == {"count": 3, "ranges": [[3, 5]]}
    assert doc["settings"]["rules"] == list(SMALL.rules)
    for module in ("m1", "m2"):
        for rule in SMALL.rules:
            for split in ("calibration", "test"):
                cell = doc["modules"][module][rule][split]
                assert set(cell) == {"Nq", "questions", "nMCC", "SR"}
                for summary in cell.values():
                    assert set(summary) == SUMMARY_KEYS and summary["n"] == 3
                    assert summary["min"] <= summary["ci_low"] <= summary["mean"] <= summary["max"]
                    assert summary["ci_high"] <= summary["max"]
                assert set(doc["end_to_end"][rule][split]) == {"Nq", "questions", "SR"}
        assert set(doc["calibration_intervals"][module]) == {
            "top_mean",
            "top_std",
            "second_mean",
            "second_std",
        }
        assert set(doc["best_epsilon"][module]) == {"rule_1a", "rule_2"}
        assert sum(doc["best_epsilon"][module]["rule_2"]["counts"].values()) == 3
    diff = doc["differences_vs_baseline"]
    assert set(diff["modules"]["m1"]) == {"rule_1a", "rule_2"}
    assert set(diff["modules"]["m1"]["rule_2"]["test"]["SR"]) == SUMMARY_KEYS | {
        "frac_positive",
        "frac_negative",
    }
    assert set(diff["end_to_end"]) == {"rule_1a", "rule_2"}


def test_a_seed_of_a_study_is_that_seed_of_reproduce() -> None:
    from biteask.backends.simulated.backend import SimulatedBackend
    from biteask.foods import default_catalog, load_dishes
    from biteask.protocol.run import run_protocol

    (metrics,) = run_seeds(StudySpec(config=SMALL), [6])
    catalog = default_catalog()
    config = ProtocolConfig(
        rules=SMALL.rules, epsilons=SMALL.epsilons, settings=SMALL.settings, seed=6
    )
    direct = run_protocol(SimulatedBackend(catalog, seed=6), load_dishes(catalog), catalog, config)
    assert metrics.confusions == direct.results
    assert metrics.best_epsilon == direct.best_epsilon
    assert metrics.end_to_end == direct.end_to_end
    assert metrics.intervals["m1"] == direct.calibration.m1


# ------------------------------------------------------------------- CLI ---


def study_app() -> typer.Typer:
    app = typer.Typer(add_completion=False)

    @app.callback()
    def _root() -> None:
        """Test root."""

    register(app)
    return app


SMALL_ARGS = ["--rules", "baseline,rule_1a", "--epsilons", "0.2,0.4", "--n-batch", "3"]
SMALL_ARGS += ["--max-timesteps", "2", "--workers", "1", "--no-references"]


@pytest.mark.slow
def test_every_study_runs_random_and_oracle_beside_the_rules(tmp_path: Path) -> None:
    # References by default: the rules' rows and frontiers, then random's and oracle's.
    small = [a for a in SMALL_ARGS if a != "--no-references"]
    out = tmp_path / "study"
    done = CliRunner().invoke(study_app(), ["study", "--seeds", "2", "--out", str(out), *small])
    assert done.exit_code == 0, done.output
    doc = json.loads((out / "study.json").read_text())
    references = ["random", "oracle", "thinned_oracle", "perfect_blame"]
    assert doc["settings"]["rules"] == ["baseline", "rule_1a", *references]
    assert {"rule_1a", "random", "thinned_oracle", "perfect_blame"} <= set(doc["frontier"]["m1"])
    off = tmp_path / "off"
    done = CliRunner().invoke(
        study_app(), ["study", "--seeds", "2", "--out", str(off), *SMALL_ARGS]
    )
    assert done.exit_code == 0, done.output
    assert json.loads((off / "study.json").read_text())["settings"]["rules"] == [
        "baseline",
        "rule_1a",
    ]


@pytest.mark.slow
def test_cli_study_with_a_few_seeds(tmp_path: Path) -> None:
    out = tmp_path / "study"
    result = CliRunner().invoke(
        study_app(), ["study", "--seeds", "2-4", "--out", str(out), *SMALL_ARGS]
    )
    assert result.exit_code == 0, result.output
    assert "SIMULATED" in result.output
    assert "3 seeds" in result.output
    names = {p.name for p in out.iterdir()}
    assert {"study.json", "study.md", "seeds.csv", "calibration.csv"} <= names
    doc = json.loads((out / "study.json").read_text())
    assert doc["seeds"]["ranges"] == [[2, 4]] and doc["settings"]["n_batch"] == 3
    assert doc["settings"]["max_timesteps"] == 2
    seeds_rows = (out / "seeds.csv").read_text().splitlines()
    assert len(seeds_rows) == 1 + 3 * (2 * 2 * 2 + 2 * 2)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return
    assert {"distributions.png", "tradeoff.png"} <= names


def test_cli_no_end_to_end_and_no_plots(tmp_path: Path) -> None:
    out = tmp_path / "study"
    result = CliRunner().invoke(
        study_app(),
        ["study", "--seeds", "2", "--out", str(out), "--no-end-to-end", "--no-plots", *SMALL_ARGS],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "study.json").read_text())
    assert doc["end_to_end"] == {} and doc["differences_vs_baseline"]["end_to_end"] == {}
    assert not (out / "tradeoff.png").exists()


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--seeds", "ten"], "--seeds"),
        (["--seeds", "5-1"], "--seeds"),
        (["--workers", "0"], "--workers"),
        (["--executor", "dask"], "--executor"),
        (["--n-batch", "0"], "--n-batch"),
        (["--rules", "rule_9"], "--rules"),
        (["--tie-break", "middle"], "--tie-break"),
        (["--backend", "replay:"], "--backend"),
        (["--sim-difficulty", "nan"], "--sim-difficulty"),
        (["--sim-temperature", "0"], "--sim-temperature"),
        (["--sim-profile", "papr"], "--sim-profile"),
        (["--sim-profile", "paper,,informative"], "--sim-profile"),
        (["--sim-profile", "paper,paper"], "--sim-profile"),
        (["--sim-profile", "paper,papr"], "--sim-profile"),
    ],
)
def test_cli_bad_options_are_named_before_any_run(
    tmp_path: Path, args: list[str], option: str
) -> None:
    out = tmp_path / "study"
    result = CliRunner().invoke(study_app(), ["study", "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    assert option in result.output
    assert not out.exists()


def test_cli_out_is_checked_before_the_run(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    result = CliRunner().invoke(study_app(), ["study", "--seeds", "1", "--out", str(blocker)])
    assert result.exit_code == 2
    assert "--out" in result.output and "is a file" in result.output
