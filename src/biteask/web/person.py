"""The person's own settings for the page, kept with their session.

Text size, speech, switch scanning (mode, dwell, repeat suppression) and
auto-continue belong to the person, not to the meal's rules: the page reads
them and they can change them mid-meal. Each change is appended to the
session log as a ``person_settings`` event; the latest one holds, so a
restarted server shows the page as the person left it.

Auto-continue is off by default (WCAG 2.2.1); when on, it waits
``continue_s`` (default 10 s) and the person may set anything up to 300 s,
thirty times the default.

**How often the robot asks** (a server run with ``--target-sr``): ``asking``
holds the person's own target SR per steered scope ("Ask me less" / "Ask me
more" move it by :data:`~biteask.live.operating.ASK_STEP`), and ``operating``
the controller each scope's last meal left
(:meth:`~biteask.live.operating.LiveOperating.record`), updated after every
bite: a new meal of the same server folder starts from the latest person's
settings there, so the next meal starts where the last ended.

After STOP no press of any kind is taken for ``stop_guard_s`` seconds (default
3 s, from 1 to 30): a panicked second press, a tremor's, or a key or switch
press buffered behind STOP must not move the robot again. The server holds
to it too (an answer within the window is refused), not only the page.

>>> PersonSettings().scan, PersonSettings().dwell_s
('off', 2.5)
>>> PersonSettings.from_form({"text_size": "150", "speech": "on", "scan": "auto"}).text_size
150
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from biteask.errors import BiteaskInputError
from biteask.io.jsonl import describe_validation
from biteask.live.log import SessionLog
from biteask.live.questions import STOP_GUARD_S

TEXT_SIZES = (100, 125, 150, 200)
#: The fields no form sets (they carry over when the form is saved).
_NOT_IN_FORM = ("asking", "operating")
SETTINGS_EVENT = "person_settings"
ScanMode = Literal["off", "auto", "step"]


class PersonSettings(BaseModel):
    """How the page looks and listens for one person (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    text_size: int = Field(
        default=125, description="Root text size, percent: 100, 125, 150 or 200."
    )
    speech: bool = Field(default=False, description="Speak each question with the browser's voice.")
    scan: ScanMode = Field(
        default="off", description="Switch scanning: off, auto (one switch), step (two)."
    )
    dwell_s: float = Field(
        default=2.5, ge=0.5, le=30.0, description="Auto-scan: seconds per target."
    )
    repeat_ms: int = Field(
        default=300,
        ge=0,
        le=2000,
        description="Presses closer than this to the last one are ignored.",
    )
    auto_continue: bool = Field(
        default=False, description="Go on by itself after a bite (off: wait)."
    )
    continue_s: float = Field(
        default=10.0, ge=1.0, le=300.0, description="Auto-continue's wait, seconds."
    )
    stop_guard_s: float = Field(
        default=STOP_GUARD_S,
        ge=1.0,
        le=30.0,
        description="After STOP, seconds in which no press is taken (1 to 30).",
    )

    asking: dict[str, float] = Field(
        default_factory=dict,
        description="The person's target SR per steered scope (Ask me less / more); "
        "none: the server's --target-sr.",
    )
    operating: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="Per steered scope, the controller the last meal left (rule, ladder, state).",
    )

    @field_validator("text_size")
    @classmethod
    def _known_size(cls, value: int) -> int:
        if value not in TEXT_SIZES:
            raise ValueError(f"must be one of {', '.join(map(str, TEXT_SIZES))}")
        return value

    @field_validator("asking")
    @classmethod
    def _targets(cls, value: dict[str, float]) -> dict[str, float]:
        for scope, target in value.items():
            if not 0.0 < target < 1.0:
                raise ValueError(f"{scope}'s target must be in (0, 1), got {target}")
        return value

    @classmethod
    def from_form(cls, form: Mapping[str, str]) -> PersonSettings:
        """Settings from a submitted form (checkboxes are present when on); bad → a field error.

        The form does not hold ``asking`` nor ``operating`` (they are the person's presses
        and the meals' state): a form sets neither.
        """
        data: dict[str, Any] = {
            k: v for k, v in form.items() if k in cls.model_fields and k not in _NOT_IN_FORM
        }
        for flag in ("speech", "auto_continue"):
            data[flag] = form.get(flag) in ("on", "true", "1")
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise BiteaskInputError("settings", describe_validation(exc)) from None


def load_person(log: SessionLog) -> PersonSettings:
    """The person's latest settings in ``log`` (the defaults when there are none)."""
    last = log.last(SETTINGS_EVENT)
    return PersonSettings() if last is None else PersonSettings.model_validate(last.data)


def save_person(log: SessionLog, settings: PersonSettings) -> None:
    """Append ``settings`` to the log: from now on they are the person's (a meal opening)."""
    log.append(SETTINGS_EVENT, settings.model_dump())


async def save_person_async(log: SessionLog, settings: PersonSettings) -> None:
    """:func:`save_person`, awaited: the commit is the log's thread's, the loop runs on."""
    await log.append_async(SETTINGS_EVENT, settings.model_dump())
