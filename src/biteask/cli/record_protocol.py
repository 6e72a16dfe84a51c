"""``biteask record --backend NAME``: record what the protocol asks any backend, as it asks it.

There is one sampling plan, the protocol's own: the calibration samples
(:func:`~biteask.protocol.calibrate.build_calibration`) and the simulation trials of
both splits (:func:`~biteask.protocol.simulation.collect_split_samples`), for the
same seed, T, N_batch, rules and sample sharing as ``biteask reproduce``.
Recording runs that protocol with the backend wrapped in a
:class:`~biteask.backends.recording.RecordingBackend`, so the recording holds
exactly the answers the run was given, and ``biteask reproduce --backend
replay:OUT`` with the same options rebuilds the same report, byte for byte.

A run whose simulated profile has an ``[execution]`` table also carries out
the robot's own calibration, right bites counted per action; no model
answer shows them, so they are written beside the recording
(``OUT.execution.json``, :mod:`biteask.record.execution`), where
``biteask fit-simulator`` finds them to fit the profile's execution table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from biteask.backends.base import Backend
from biteask.backends.recording import RecordingBackend
from biteask.backends.registry import BackendOptions, build_backend
from biteask.cli.common import check_simulator_knobs, parse_rules, pipeline
from biteask.errors import BiteaskInputError
from biteask.foods import Dish, FoodCatalog, load_catalog, load_dishes
from biteask.protocol.run import SAMPLE_SHARING, ProtocolConfig, run_protocol
from biteask.protocol.simulation import SimulationSettings
from biteask.record.execution import execution_trials_path, write_execution_trials
from biteask.record.store import RecordingLock, RecordingWriter, check_recording_path


@dataclass(frozen=True)
class ProtocolRecording:
    """What one protocol recording did: lines before and written, answers left out."""

    lines_before: int
    lines_written: int
    problems: int
    repaired_bytes: int
    #: Where the run's robot calibration trials were written (None: the run had none).
    execution_trials: Path | None = None


def record_protocol(
    backend: Backend,
    dishes: Sequence[Dish],
    catalog: FoodCatalog,
    config: ProtocolConfig,
    out: Path,
) -> ProtocolRecording:
    """Run the protocol on ``dishes`` with ``backend`` and append every answer to ``out``.

    The recording is locked while it is written (a second recorder is refused),
    a torn last line is cut first, and a line already there is not written
    again, so a rerun after a kill completes the file.
    """
    with RecordingLock(out):
        writer = RecordingWriter(out)
        try:
            _check_same_model(writer, backend)
            wrapped = RecordingBackend(backend, writer)
            result = run_protocol(wrapped, dishes, catalog, config)
        finally:
            writer.close()
        trials_path = None
        executions = result.calibration.executions
        if executions is not None:
            # The same draws the run made (keyed by its seed), so a rerun writes the same file.
            trials_path = execution_trials_path(out)
            write_execution_trials(trials_path, executions, config.seed)
    return ProtocolRecording(
        writer.existing, wrapped.written, wrapped.problems, writer.repaired_bytes, trials_path
    )


def _check_same_model(writer: RecordingWriter, backend: Backend) -> None:
    # Answers of another model (or another simulator seed) would be replayed as this one's.
    for number, sample in enumerate(writer.samples.values(), start=1):
        if (sample.backend, sample.model) != (backend.name, backend.model):
            raise BiteaskInputError(
                str(writer.path),
                f"was recorded with {sample.backend} model {sample.model!r} (sample {number}), "
                f"not {backend.name} model {backend.model!r}; a recording holds one model: "
                "record into another file (--out)",
            )


@dataclass(frozen=True)
class ProtocolRecordOptions:
    """The options of ``biteask record --backend NAME`` (those that decide what is asked)."""

    backend: str
    out: Path
    manifest: Path | None
    seed: int
    rules: str
    samples: str
    max_timesteps: int
    n_batch: int
    foods: Path | None
    dishes: Path | None
    sim_difficulty: float
    sim_temperature: float
    sim_profile: Path | None
    modules: Path | None = None

    def config(self) -> ProtocolConfig:
        """The protocol's config; only what decides the samples differs from the defaults."""
        if self.seed < 0:
            raise BiteaskInputError("--seed", f"must be >= 0, got {self.seed}")
        if self.samples not in SAMPLE_SHARING:
            raise BiteaskInputError(
                "--samples", f"expected one of {', '.join(SAMPLE_SHARING)}, got {self.samples!r}"
            )
        check_simulator_knobs(self.sim_difficulty, self.sim_temperature)
        return ProtocolConfig(
            rules=parse_rules(self.rules),
            settings=SimulationSettings(self.max_timesteps, self.n_batch),
            seed=self.seed,
            samples=self.samples,  # type: ignore[arg-type]
        )


def record_protocol_command(options: ProtocolRecordOptions, console: Console) -> None:
    """``biteask record --backend NAME``: check every option, then record the protocol's asks."""
    if options.manifest is not None:
        raise BiteaskInputError(
            "MANIFEST",
            f"only the openai backend records a manifest; {options.backend!r} records its "
            "dishes (--dishes)",
        )
    check_recording_path(options.out)
    config = options.config()
    catalog = load_catalog(options.foods)
    config = replace(config, modules=pipeline(options.modules, catalog))
    backend_options = BackendOptions(
        catalog,
        options.seed,
        options.sim_difficulty,
        options.sim_temperature,
        options.sim_profile,
    )
    backend, brought = build_backend(options.backend, backend_options)
    dishes = brought if brought is not None else load_dishes(catalog, options.dishes)
    done = record_protocol(backend, dishes, catalog, config, options.out)
    if done.repaired_bytes:
        console.print(f"repaired {escape(str(options.out))}: cut a torn last line", highlight=False)
    console.print(
        f"{escape(str(options.out))}: {done.lines_written} samples written "
        f"({done.lines_before} were there) from {backend.name} model {escape(backend.model)}. "
        f"Replay: biteask reproduce --backend replay:{escape(str(options.out))} "
        "with the same --seed, --max-timesteps, --n-batch, --rules, --samples and --modules",
        highlight=False,
    )
    if done.execution_trials is not None:
        console.print(
            f"{escape(str(done.execution_trials))}: the robot's calibration trials "
            "(its \\[execution] table), read by biteask fit-simulator",
            highlight=False,
        )
