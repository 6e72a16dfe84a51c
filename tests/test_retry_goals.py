"""scripts/retry_goals.py on a hand-made study.json in the frontier's documented shape.

Worked by hand (m1, target SR 0.64):
random (0, 0.40) (4, 0.60) (8, 0.80): 4 + 4 · 0.04/0.20 = 4.8 questions;
ask_at_retry (2, 0.55) (3, 0.70): 2 + 1 · 0.09/0.15 = 2.6, 2.6/4.8 = 0.54x random;
oracle (0, 0.40) (2, 0.80): 2 · 0.24/0.40 = 1.2, 2.6/1.2 = 2.17x the oracle;
rule_2 (1, 0.45) (2, 0.50) never reaches 0.64.
CI ends: ask_at_retry's ci_high 2.5 + 1 · 0.6 = 3.1 < random's ci_low 3.5 + 4 · 0.2 = 4.3.
Its frontier: random's SR at 2 is 0.50 < 0.55, at 3 it is 0.55 < 0.70: above.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).parents[1] / "scripts" / "retry_goals.py"


def _load() -> ModuleType:
    if str(SCRIPT.parent) not in sys.path:
        sys.path.insert(0, str(SCRIPT.parent))  # the script imports retry_goals_paired beside it
    spec = importlib.util.spec_from_file_location("retry_goals", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["retry_goals"] = module
    spec.loader.exec_module(module)
    return module


goals = _load()


def _point(knob: float, q: float, sr: float, spread: float = 0.5) -> dict[str, object]:
    return {
        "knob": knob,
        "questions": {"mean": q, "ci_low": q - spread, "ci_high": q + spread},
        "sr": {"mean": sr, "ci_low": sr - 0.05, "ci_high": sr + 0.05},
    }


def _frontier(random_spread: float) -> dict[str, object]:
    return {
        "knobs": {"random": "p", "ask_at_retry": "k", "rule_2": "epsilon", "oracle": None},
        "m1": {
            "random": [
                _point(0.0, 0, 0.40, 0.0),
                _point(0.5, 4, 0.60, random_spread),
                _point(1.0, 8, 0.80, random_spread),
            ],
            "oracle": [_point(0.0, 0, 0.40, 0.0), _point(1.0, 2, 0.80, 0.0)],
            "ask_at_retry": [_point(3, 2, 0.55), _point(2, 3, 0.70)],
            "rule_2": [_point(0.5, 1, 0.45), _point(0.05, 2, 0.50)],
        },
    }


def _study(tmp_path: Path) -> Path:
    conformal = {
        "alpha": "0.1",
        "guarantee_alpha": 0.1,
        "modules": {
            "m1": {
                "conformal+retry": {
                    "holdout": {"coverage": {"mean": 0.92}, "autonomous_error": {"mean": 0.03}}
                }
            }
        },
    }
    document = {
        "profiles": {
            "paper": {"frontier": _frontier(0.5), "conformal": conformal},
            # Random's CI as wide as the rule's questions: fewer, but the CIs overlap.
            "informative": {"frontier": _frontier(3.0)},
        }
    }
    (tmp_path / "study.json").write_text(json.dumps(document), encoding="utf-8")
    return tmp_path


def test_questions_at_the_target_are_interpolated_along_the_frontier() -> None:
    rows = goals.scope_rows(_frontier(0.5), "m1", "study.json")
    assert rows["random"]["mean"] == pytest.approx(4.8)
    assert rows["ask_at_retry"]["mean"] == pytest.approx(2.6)
    assert rows["oracle"]["mean"] == pytest.approx(1.2)
    assert rows["rule_2"]["mean"] is None
    assert rows["ask_at_retry"]["ci_high"] == pytest.approx(3.1)
    assert rows["random"]["ci_low"] == pytest.approx(4.3)
    assert goals.best_rule(rows) == "ask_at_retry"
    assert goals.above_random(rows, "ask_at_retry")


def test_the_oracle_is_the_thinned_oracles_curve_when_the_study_ran_it() -> None:
    # The thinned oracle (0, 0.40) (0.5, 2, 0.70) (1, 3, 1.0): SR 0.64 lies 0.24/0.30 of
    # the way from 0 to 2 questions: 1.6. The line from the baseline (SR 0.40) to the
    # oracle's point (3 questions, SR 1): 3 · 0.24/0.60 = 1.2, kept as oracle_line.
    thinned = [_point(0.0, 0, 0.40, 0.0), _point(0.5, 2, 0.70, 0.0), _point(1.0, 3, 1.0, 0.0)]
    random = [_point(0.0, 0, 0.40, 0.0), _point(1.0, 8, 0.80, 0.0)]
    frontier = {"m1": {"random": random, "thinned_oracle": thinned}}
    test = {"Nq": {"mean": 3.0}, "SR": {"mean": 1.0}}
    document = {"modules": {"m1": {"oracle": {"test": test}}}, "frontier": frontier}
    rows = goals.scope_rows(frontier, "m1", "x", document)
    assert "thinned_oracle" not in rows
    assert rows["oracle"]["mean"] == pytest.approx(1.6)
    assert rows["oracle_line"]["mean"] == pytest.approx(1.2)
    assert goals.best_rule(rows) is None  # references are no candidates


def test_the_report_names_each_goal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert goals.main([str(_study(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "| ask_at_retry | 2.60 | [2.10, 3.10] | 0.54 | 2.17 |" in out
    assert "| rule_2 | - | [-, -] | - | - |" in out
    assert "PASS paper m1: ask_at_retry needs fewer questions than random (CIs apart)" in out
    assert "PASS paper m1: ask_at_retry at 0.542x random (goal <= 0.6)" in out
    # Margins: 0.55 − 0.50 at k 3 (2 questions), 0.70 − 0.55 at k 2 (3 questions).
    assert (
        "PASS paper m1: ask_at_retry's frontier above random's "
        "(smallest SR margin +0.0500 at knob 3; ties within 0.001)" in out
    )
    assert "FAIL informative m1: ask_at_retry needs fewer questions than random" in out
    assert "PASS paper m1: conformal+retry on holdout: coverage 0.920" in out


def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert goals.main([str(tmp_path)]) == 2
    assert "study.json: cannot be read" in capsys.readouterr().err
    (tmp_path / "study.json").write_text(json.dumps({"modules": {}}), encoding="utf-8")
    assert goals.main([str(tmp_path)]) == 2
    assert "has no frontier" in capsys.readouterr().err
    frontier = {"m1": {"ask_at_retry": [_point(2, 2, 0.5)]}}
    (tmp_path / "study.json").write_text(json.dumps({"frontier": frontier}), encoding="utf-8")
    assert goals.main([str(tmp_path)]) == 2
    assert "frontier.m1 has no 'random' rule" in capsys.readouterr().err


# The paired CIs of ``--run`` (scripts/retry_goals_paired.py), on hand-made per-seed curves.
# Random on every seed: (0, 0.4) (8, 0.8), SR 0.6 at 4 questions.
RANDOM_SEED_CURVE = [(0.0, 0.4), (8.0, 0.8)]


def test_the_paired_difference_is_read_on_the_resampled_mean_curves() -> None:
    paired = goals_paired()
    # The rule reaches 0.8 at 2 questions on seed A, never on seed B: the mean curve
    # (0, 0.4) (2, 0.6) reaches 0.6 at 2, so 2 − 4 = −2. A resample of A twice gives
    # 1 − 4 = −3 (1 in 4), A and B −2 (1 in 2), B twice never reaches it (1 in 4).
    mine = [[(0.0, 0.4), (2.0, 0.8)], [(0.0, 0.4), (2.0, 0.4)]]
    cell = paired.paired_difference(mine, [RANDOM_SEED_CURVE] * 2, 0.6)
    assert cell["difference"] == pytest.approx(-2.0)
    assert (cell["ci_low"], cell["ci_high"]) == (pytest.approx(-3.0), pytest.approx(-2.0))
    assert 400 < cell["unreached"] < 600 and cell["resamples"] == 2000


def test_the_report_of_a_run_shows_the_paired_columns_and_uses_them_for_the_goal() -> None:
    # Two seeds, the same curves on both: every resample gives the same difference.
    # At SR 0.64 (0.24 of the way from 0.4 to 0.8): random 8 · 0.6 = 4.8, ask_at_retry
    # 2 · 0.6 = 1.2, the oracle 1 · 0.6 = 0.6; 1.2 − 4.8 = −3.6, 1.2 − 0.6 = +0.6.
    frontier = {
        "m1": {
            "random": [_point(0.0, 0, 0.4, 0.0), _point(1.0, 8, 0.8, 3.0)],
            "oracle": [_point(0.0, 0, 0.4, 0.0), _point(1.0, 1, 0.8, 0.0)],
            "ask_at_retry": [_point(5, 0, 0.4, 0.0), _point(2, 2, 0.8, 3.0)],
        }
    }
    seeds = {
        "m1": {
            "random": [RANDOM_SEED_CURVE] * 2,
            "ask_at_retry": [[(0.0, 0.4), (2.0, 0.8)]] * 2,
            "oracle": [[(0.0, 0.4), (1.0, 0.8)]] * 2,
        }
    }
    text, numbers = goals.report({"paper": {"frontier": frontier}}, "run", {"paper": seeds}, 50)
    row = "| ask_at_retry | 1.20 | [-0.60, 3.00] | 0.25 | 2.00 | -3.60 [-3.60, -3.60] "
    assert row + "| +0.60 [+0.60, +0.60] |" in text
    # Unpaired, its CI's top (3.00) is not below random's bottom (5 · 0.6 = 3.00);
    # paired, the CI of the difference excludes 0.
    assert "PASS paper m1: ask_at_retry needs fewer questions than random (paired CI" in text
    cell = numbers["profiles"]["paper"]["m1"]["rules"]["ask_at_retry"]
    assert cell["ratio_random"] == pytest.approx(0.25)
    assert cell["minus_random"]["difference"] == pytest.approx(-3.6)


def goals_paired() -> ModuleType:
    """scripts/retry_goals_paired.py (imported by the script, beside it)."""
    import retry_goals_paired

    return retry_goals_paired


def test_a_point_within_the_tie_of_random_is_not_below_it() -> None:
    # Random (0, 0.40) (8, 0.80): at 0.02 questions its SR is 0.40 + 0.02 · 0.05 = 0.401.
    # A knob value asking 0.02 questions at SR 0.4005 ties (margin −0.0005, within 0.001);
    # at SR 0.399 it lies below (−0.002).
    random = [_point(0.0, 0, 0.40, 0.0), _point(1.0, 8, 0.80, 0.0)]
    for sr, above in ((0.4005, True), (0.399, False)):
        rule = [_point(0.7, 0.02, sr), _point(0.3, 2, 0.70)]
        rows = goals.scope_rows({"m1": {"random": random, "expected_cost": rule}}, "m1", "x")
        margin = goals.frontier_margin(rows, "expected_cost")
        assert margin is not None and margin[1] == 0.7
        assert margin[0] == pytest.approx(sr - 0.401)
        assert goals.above_random(rows, "expected_cost") is above


def test_run_measures_one_seed_and_writes_its_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, raw = tmp_path / "goals.json", tmp_path / "raw.json"
    args = ["--run", "--seeds", "1", "--sim-profile", "paper", "--rules", "ask_at_retry"]
    assert goals.main([*args, "--resamples", "20", "--json", str(out), "--raw", str(raw)]) == 0
    text = capsys.readouterr().out
    assert "### paper · end_to_end · target SR 0.50" in text
    numbers = json.loads(out.read_text(encoding="utf-8"))
    rules = numbers["profiles"]["paper"]["m2"]["rules"]
    # The oracle is the thinned oracle's curve, beside the old line and perfect blame.
    references = {"random", "oracle", "oracle_line", "perfect_blame"}
    assert set(rules) == {"ask_at_retry", *references} and numbers["seeds"] == 1
    # The report on the kept studies, without running, is the same.
    assert goals.main(["--from-raw", str(raw), "--resamples", "20"]) == 0
    assert capsys.readouterr().out == text


def test_runs_put_side_by_side_must_share_their_seeds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def raw(rule: str, random_sr: float) -> dict[str, object]:
        seeds = {"m1": {"random": [[(0.0, random_sr), (8.0, 0.8)]], rule: [[(2.0, 0.7)]]}}
        frontier = {"m1": {"random": [_point(0, 0, random_sr), _point(1, 8, 0.8)]}}
        frontier["m1"][rule] = [_point(2, 2, 0.7)]
        return {
            "seeds": 1,
            "profiles": {"paper": {"seeds": seeds, "document": {"frontier": frontier}}},
        }

    paths = []
    for name, rule, sr in (
        ("a", "ask_at_retry", 0.4),
        ("b", "expected_cost", 0.4),
        ("c", "x", 0.5),
    ):
        (tmp_path / f"{name}.json").write_text(json.dumps(raw(rule, sr)), encoding="utf-8")
        paths.append(str(tmp_path / f"{name}.json"))
    assert goals.main(["--from-raw", ",".join(paths[:2]), "--resamples", "10"]) == 0
    out = capsys.readouterr().out
    assert "| ask_at_retry |" in out and "| expected_cost |" in out
    assert goals.main(["--from-raw", f"{paths[0]},{paths[2]}"]) == 2
    assert "random differs between the files" in capsys.readouterr().err
    assert goals.main(["--run", "--seeds", "1", "--sim-profile", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def test_the_results_goals_tables_are_the_committed_measurements() -> None:
    # docs/results.md's tables at the paper's and at the hard targets, row by row, from
    # scripts/retry_goals.json and retry_goals_hard.json (the 200-seed runs): the best
    # rule, random, the thinned oracle, × random, × the thinned oracle.
    root = Path(__file__).resolve().parents[1]
    results = (root / "docs" / "results.md").read_text(encoding="utf-8")
    for name in ("retry_goals.json", "retry_goals_hard.json"):
        measured = json.loads((root / "scripts" / name).read_text(encoding="utf-8"))
        for profile, scopes in measured["profiles"].items():
            cells = []
            for scope in ("m1", "m2", "end_to_end"):
                rules = scopes[scope]["rules"]
                best = rules[scopes[scope]["best"]]
                q = [best["questions"], rules["random"]["questions"], rules["oracle"]["questions"]]
                ratios = f"({best['ratio_random']:.2f}×; {best['ratio_oracle']:.2f}×)"
                cells.append(", ".join(f"{x:.2f}" for x in q) + f" {ratios}")
            assert f"| {profile} | {' | '.join(cells)} |" in results, (name, profile)


def test_targets_are_a_named_set_or_scope_pairs_and_bad_ones_are_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    goals = _load()
    assert goals.parse_targets("hard") == {"m1": 0.80, "m2": 0.95, "end_to_end": 0.70}
    assert goals.parse_targets("paper") == {"m1": 0.64, "m2": 0.58, "end_to_end": 0.50}
    assert goals.parse_targets("m2=0.9, end_to_end=0.6") == {"m2": 0.9, "end_to_end": 0.6}
    for bad in ("m3=0.5", "m1=1.5", "m1=high", ","):
        with pytest.raises(goals.GoalsInputError, match="--targets"):
            goals.parse_targets(bad)
    assert goals.main(["some-folder", "--targets", "m1=0"]) == 2
    assert "--targets" in capsys.readouterr().err
