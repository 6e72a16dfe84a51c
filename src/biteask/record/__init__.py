"""Recording real models: ``biteask record``.

* :mod:`~biteask.record.recorder` — the :class:`Recorder` and its plan per image;
* :mod:`~biteask.record.source` — where samples come from: any backend
  (:class:`ProtocolSource`) or the OpenAI adapter (:mod:`~biteask.record.openai_source`);
* :mod:`~biteask.record.manifest` — the manifest of plate images (pydantic);
* :mod:`~biteask.record.store` — append-only writer, torn-tail repair, one recorder per file;
* :mod:`~biteask.record.state` — ``OUT.state.json``: settings and spend across resumes.
"""

from __future__ import annotations

from biteask.record.manifest import (
    UNKNOWN_ACTION,
    Manifest,
    ManifestEntry,
    ManifestImage,
    load_manifest,
    read_json,
)
from biteask.record.openai_source import (
    OpenAISource,
    recording_settings,
)
from biteask.record.recorder import (
    Recorder,
    RecordPlan,
    RecordSummary,
)
from biteask.record.source import (
    ProtocolSource,
    SampleBatch,
    SampleId,
    SampleSource,
    Tally,
)
from biteask.record.state import (
    RECORD_STATE_SCHEMA,
    SETTING_NAMES,
    RecordState,
    check_resume,
)
from biteask.record.store import (
    RecordingBusy,
    RecordingLock,
    RecordingWriter,
    companion,
    repair_torn_tail,
)

__all__ = [
    "RECORD_STATE_SCHEMA",
    "SETTING_NAMES",
    "UNKNOWN_ACTION",
    "Manifest",
    "ManifestEntry",
    "ManifestImage",
    "OpenAISource",
    "ProtocolSource",
    "RecordPlan",
    "RecordState",
    "RecordSummary",
    "Recorder",
    "RecordingBusy",
    "RecordingLock",
    "RecordingWriter",
    "SampleBatch",
    "SampleId",
    "SampleSource",
    "Tally",
    "check_resume",
    "companion",
    "load_manifest",
    "read_json",
    "recording_settings",
    "repair_torn_tail",
]
