"""`biteask study --sim-profile a,b,c`: each profile's study, side by side.

The shape is checked (which keys, which files, which lines), not numbers of
today's simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from typer.testing import CliRunner

from biteask.cli.study import register
from biteask.study.profiles import combine_profiles, profiles_markdown

SMALL = ["--rules", "baseline,rule_1a", "--epsilons", "0.2,0.4", "--n-batch", "3"]
SMALL += ["--max-timesteps", "2", "--workers", "1", "--no-plots"]


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        """study only."""

    register(app)
    return app


def test_three_profiles_side_by_side(tmp_path: Path) -> None:
    out = tmp_path / "study"
    result = CliRunner().invoke(
        _app(),
        ["study", "--seeds", "2", "--out", str(out), "--sim-profile",
         "paper,confident-errors,informative", *SMALL],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    names = ["paper", "confident-errors", "informative"]
    for name in names:
        folder = out / "profiles" / name
        assert {"study.json", "study.md", "seeds.csv", "calibration.csv"} <= {
            p.name for p in folder.iterdir()
        }
        own = json.loads((folder / "study.json").read_text("utf-8"))
        assert own["settings"]["sim_profile"] == name
        assert f"profile {name} — " in own["model"]
    doc = json.loads((out / "study.json").read_text("utf-8"))
    # The top level is the first profile's document, as a single-profile study writes it.
    first = json.loads((out / "profiles" / "paper" / "study.json").read_text("utf-8"))
    assert {k: v for k, v in doc.items() if k not in ("profiles", "profile_order")} == first
    assert doc["profile_order"] == names and list(doc["profiles"]) == names
    for name in names:
        profile = doc["profiles"][name]
        assert profile["modules"]["m1"]["rule_1a"]["test"]["SR"]["n"] == 2
        assert profile["sim_profile_description"].endswith(".")
    text = (out / "study.md").read_text("utf-8")
    for name in names:
        assert f"- **{name}** — {doc['profiles'][name]['sim_profile_description']}" in text
    header = "| Rule | paper N_q | paper SR | confident-errors N_q | confident-errors SR |"
    assert text.count(header) == 3  # m1, m2 and end to end
    assert "profile confident-errors" in result.output


def test_one_profile_keeps_the_single_layout(tmp_path: Path) -> None:
    out = tmp_path / "study"
    result = CliRunner().invoke(
        _app(), ["study", "--seeds", "1", "--out", str(out), "--sim-profile", "informative", *SMALL]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "study.json").read_text("utf-8"))
    assert "profiles" not in doc and not (out / "profiles").exists()
    assert doc["settings"]["sim_profile"] == "informative"
    assert "profile informative — A foil" in (out / "study.md").read_text("utf-8")


def _document(sr: float) -> dict[str, object]:
    cell = {"Nq": {"mean": 1.0}, "SR": {"mean": sr, "ci_low": sr - 0.1, "ci_high": sr + 0.1}}
    return {
        "simulated": True,
        "kind": "seeds",
        "selection": "nMCC",
        "seeds": {"count": 3},
        "settings": {"rules": ["baseline"], "max_timesteps": 5, "n_batch": 10},
        "end_to_end": {"baseline": {"test": cell}},
        "modules": {"m1": {"baseline": {"test": cell}}, "m2": {"baseline": {"test": cell}}},
    }


def test_combined_document_and_markdown_by_hand() -> None:
    combined = combine_profiles({"a": _document(0.5), "b": _document(0.25)}, {"a": "A.", "b": ""})
    assert combined["profile_order"] == ["a", "b"]
    assert combined["modules"] == _document(0.5)["modules"]  # the first one's, at the top
    assert combined["profiles"]["b"]["sim_profile_description"] == ""
    text = profiles_markdown(combined)
    assert "- **a** — A." in text and "- **b**\n" in text
    assert "| BASELINE | 1.0 | 0.50 [0.40, 0.60] | 1.0 | 0.25 [0.15, 0.35] |" in text
