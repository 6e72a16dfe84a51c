"""The person's settings: defaults, limits, the form's errors naming the field, kept in the log."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from biteask.errors import BiteaskInputError
from biteask.live.log import SessionLog
from biteask.web.person import PersonSettings, load_person, save_person


def test_the_defaults_are_the_contracts() -> None:
    assert PersonSettings().model_dump() == {
        "text_size": 125,
        "speech": False,
        "scan": "off",
        "dwell_s": 2.5,
        "repeat_ms": 300,
        "auto_continue": False,  # WCAG 2.2.1: nothing moves on by itself unless asked
        "continue_s": 10.0,
        # After STOP no press is taken for 3 s: a panicked second press is within it.
        "stop_guard_s": 3.0,
        # How often the robot asks: the server's --target-sr until the person presses.
        "asking": {},
        "operating": {},
    }


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("text_size", 100),
        ("text_size", 200),
        ("dwell_s", 0.5),
        ("dwell_s", 30.0),
        ("repeat_ms", 0),
        ("repeat_ms", 2000),
        ("continue_s", 1.0),
        ("continue_s", 300.0),  # 30 times the default of 10 s (2.2.1 asks at least 10 times)
        ("scan", "step"),
        ("stop_guard_s", 1.0),
        ("stop_guard_s", 30.0),
    ],
)
def test_the_limits_themselves_are_allowed(field: str, value: object) -> None:
    assert getattr(PersonSettings.model_validate({field: value}), field) == value


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("text_size", "130", "100, 125, 150, 200"),
        ("text_size", "99", "100, 125, 150, 200"),
        ("dwell_s", "0.1", "greater than or equal to 0.5"),
        ("dwell_s", "30.5", "less than or equal to 30"),
        ("dwell_s", "soon", "number"),
        ("dwell_s", "nan", "30"),
        ("repeat_ms", "-1", "greater than or equal to 0"),
        ("repeat_ms", "2001", "less than or equal to 2000"),
        ("repeat_ms", "2.5", "integer"),
        ("continue_s", "0.9", "greater than or equal to 1"),
        ("continue_s", "301", "less than or equal to 300"),
        ("scan", "sideways", "'off', 'auto' or 'step'"),
        # No window shorter than a second: a double press comes within 0.4 to 0.8 s.
        ("stop_guard_s", "0.5", "greater than or equal to 1"),
        ("stop_guard_s", "0", "greater than or equal to 1"),
        ("stop_guard_s", "31", "less than or equal to 30"),
        ("stop_guard_s", "nan", "30"),
    ],
)
def test_a_bad_form_value_is_an_error_naming_its_field(field: str, value: str, says: str) -> None:
    with pytest.raises(BiteaskInputError) as caught:
        PersonSettings.from_form({field: value, "csrf": "abc"})
    assert caught.value.where == "settings"
    assert caught.value.problem.startswith(f"field `{field}`:")
    assert says in caught.value.problem


def test_the_form_reads_checkboxes_and_ignores_its_other_fields() -> None:
    form = {"text_size": "150", "speech": "on", "scan": "auto", "dwell_s": "1.5", "csrf": "x"}
    settings = PersonSettings.from_form(form)
    assert (settings.text_size, settings.speech, settings.scan, settings.dwell_s) == (
        150,
        True,
        "auto",
        1.5,
    )
    # A checkbox left unticked is absent from the form: off, even if it was on before.
    assert PersonSettings.from_form({}).speech is False
    assert PersonSettings.from_form({"auto_continue": "on"}).auto_continue is True
    assert PersonSettings.from_form({"auto_continue": "yes please"}).auto_continue is False


def test_settings_are_frozen_and_refuse_unknown_fields() -> None:
    with pytest.raises(ValidationError, match="extra"):
        PersonSettings.model_validate({"font": "huge"})
    with pytest.raises(ValidationError, match="frozen"):
        PersonSettings().dwell_s = 1.0


def test_the_latest_settings_in_the_log_are_the_persons(tmp_path: Path) -> None:
    with SessionLog.create(tmp_path / "meal.db", {}) as log:
        assert load_person(log) == PersonSettings()
        save_person(log, PersonSettings(text_size=200))
        save_person(log, PersonSettings(scan="step", dwell_s=4.0))
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert load_person(log) == PersonSettings(scan="step", dwell_s=4.0)
        assert [e.data["text_size"] for e in log.events("person_settings")] == [200, 125]
