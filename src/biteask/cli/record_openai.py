"""``biteask record`` on a manifest with an OpenAI-compatible model: the run and its report.

Everything that can be checked without the server is checked first (bad
input must not cost a request); then the recording is locked, a resumed
recording's settings are checked against the state file, and the
:class:`~biteask.record.Recorder` runs through
:class:`~biteask.record.openai_source.OpenAISource`.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn
from rich.text import Text

from biteask.backends.cache import ResponseCache
from biteask.backends.openai import Meter, OpenAIBackend, OpenAIConfig
from biteask.cli.record_options import OpenAIRecordOptions
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, load_catalog
from biteask.modules import OTHER, Example
from biteask.protocol.simulation import SimulationSettings
from biteask.record import Recorder, RecordSummary
from biteask.record.manifest import Manifest, load_manifest, read_json
from biteask.record.openai_source import OpenAISource, recording_settings
from biteask.record.state import RecordState, check_resume
from biteask.record.store import (
    RecordingLock,
    RecordingWriter,
    check_recording_path,
    companion,
    real_recording,
)


class _MeterColumn(ProgressColumn):
    """Calls, tokens and estimated cost, read live from the backend's meter."""

    def __init__(self, meter: Meter) -> None:
        super().__init__()
        self.meter = meter

    def render(self, task: Any) -> Text:
        m = self.meter
        return Text(
            f"calls {m.calls}  tokens {m.tokens:,}  ~${m.cost_usd:.4f}  "
            f"cached {m.samples_cached}  failures {m.failures.total()}  "
            f"skipped {m.skipped.total()}"
        )


def load_examples(path: Path, backend_image: Any) -> tuple[list[Example], list[Example]]:
    """In-context examples from a JSON file (paths relative to it)::

    {"m1": [{"file": "a.png", "answer": "banana\nbrownie"}],
     "m2": [{"file": "a.png", "label": "banana", "answer": "skewer"}]}
    """
    raw = read_json(path, "the examples", "an examples file (JSON)")
    if not isinstance(raw, dict):
        raise BiteaskInputError(str(path), 'must be an object {"m1": [...], "m2": [...]}')
    parsed: dict[str, list[Example]] = {"m1": [], "m2": []}
    for module in ("m1", "m2"):
        for i, entry in enumerate(raw.get(module, [])):
            where = f"{path}: {module}[{i}]"
            if (
                not isinstance(entry, dict)
                or not isinstance(entry.get("file"), str)
                or not isinstance(entry.get("answer"), str)
            ):
                raise BiteaskInputError(where, "needs string fields `file` and `answer`")
            label = entry.get("label")
            if module == "m2" and not isinstance(label, str):
                raise BiteaskInputError(where, "an m2 example needs a string field `label`")
            image = backend_image(path.parent / entry["file"])
            parsed[module].append(Example(image.url, entry["answer"], label))
    return parsed["m1"], parsed["m2"]


def run_openai(
    options: OpenAIRecordOptions, console: Console
) -> tuple[RecordSummary, OpenAIBackend]:
    """Record ``options.manifest`` with the model; the summary and the backend (its meter)."""
    check_recording_path(options.out)
    if (options.price_in is None) != (options.price_out is None):
        given = "--price-in" if options.price_out is None else "--price-out"
        missing = "--price-out" if options.price_out is None else "--price-in"
        raise BiteaskInputError(
            f"option {given}",
            f"needs {missing} too: a price table entry has an input and an output price "
            "(US$ per million tokens)",
        )
    if options.manifest is None:
        raise BiteaskInputError("MANIFEST", "the openai backend records a manifest's images")
    catalog = load_catalog(options.foods)
    loaded = load_manifest(options.manifest, catalog, options.test_dishes)
    _note_manifest(console, loaded)
    # The real file: its lock, state file and cache go with it, whatever name it was given.
    options = replace(options, out=real_recording(options.out))
    with RecordingLock(options.out) as lock:
        return _record_locked(loaded, options, _config(options), catalog, console, lock)


def _config(o: OpenAIRecordOptions) -> OpenAIConfig:
    config = OpenAIConfig(
        model=o.model,
        base_url=o.base_url,
        api_key_env=o.api_key_env,
        timeout=o.timeout,
        max_retries=o.retries,
        backoff_base=o.backoff,
        max_retry_wait=o.max_retry_wait,
        temperature=o.temperature,
        top_logprobs_m1=o.top_logprobs_m1,
        top_logprobs_m2=o.top_logprobs_m2,
        max_n=o.max_n,
        concurrency=o.concurrency,
        max_image_side=o.max_image_side,
        max_calls=o.max_calls,
        max_cost=o.max_cost,
    )
    if o.price_in is not None and o.price_out is not None:
        config = replace(config, prices={**config.prices, o.model: (o.price_in, o.price_out)})
    return config


def _record_locked(
    loaded: Manifest,
    options: OpenAIRecordOptions,
    config: OpenAIConfig,
    catalog: FoodCatalog,
    console: Console,
    lock: RecordingLock,
) -> tuple[RecordSummary, OpenAIBackend]:
    """The run, while this process holds the recording's lock."""
    out = options.out
    try:
        backend, writer, state = _prepare(loaded, options, config, catalog, console, lock)
    except BaseException:
        # Refused before anything was asked: no empty recording, cache or folder is left.
        lock.discard()
        raise
    store = backend.cache
    try:
        state.save()
        _say_repaired_and_resumed(console, writer, out)
        backend.on_spend = state.save
        plan = SimulationSettings(options.max_timesteps, options.n_batch)
        recorder = Recorder(OpenAISource(backend), writer, plan, options.keep_context_items)
        summary = _run_with_progress(recorder, loaded, backend.meter, options.progress, console)
    finally:
        writer.close()
        if store is not None:
            store.close()
    return summary, backend


def _prepare(
    loaded: Manifest,
    options: OpenAIRecordOptions,
    config: OpenAIConfig,
    catalog: FoodCatalog,
    console: Console,
    lock: RecordingLock,
) -> tuple[OpenAIBackend, RecordingWriter, RecordState]:
    """Every check that needs the lock, then the cache: the backend, the writer, the state.

    Nothing is written here but the cache, made last, once every check has
    passed (the state file is saved by the caller).
    """
    out = options.out
    backend = OpenAIBackend(config, catalog)
    if options.examples is not None:
        m1_ex, m2_ex = load_examples(options.examples, backend.image)
        backend = OpenAIBackend(config, catalog, m1_examples=m1_ex, m2_examples=m2_ex)
    writer = RecordingWriter(out)
    try:
        keep = options.keep_context_items
        state = _resume(out, not lock.created, writer, backend, keep, loaded, console)
        backend.cache = ResponseCache(
            options.cache or out.with_suffix(".cache.sqlite"), read=not options.no_cache
        )
    except BaseException:
        writer.close()
        raise
    return backend, writer, state


def _say_repaired_and_resumed(console: Console, writer: RecordingWriter, out: Path) -> None:
    if writer.repaired_bytes:
        console.print(
            f"[yellow]repaired {escape(str(out))}:[/yellow] cut a torn last line "
            f"({writer.repaired_bytes} bytes) left by an interrupted run",
            highlight=False,
        )
    if writer.existing:
        console.print(
            f"resuming: {writer.existing} samples already in {escape(str(out))}",
            highlight=False,
        )


def _run_with_progress(
    recorder: Recorder, loaded: Manifest, meter: Meter, progress: bool, console: Console
) -> RecordSummary:
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        _MeterColumn(meter),
        console=console,
        disable=not progress,
        transient=False,
    ) as bar:
        task = bar.add_task("images", total=len(loaded.images))
        return recorder.run(loaded, on_image=lambda _img: bar.advance(task))


def _note_manifest(console: Console, loaded: Manifest) -> None:
    for name, count in sorted(loaded.context_items.items()):
        logging.getLogger("biteask.record").info(
            "context only (not a target): %s × %d", name, count
        )
    if loaded.context_items:
        console.print(
            f"context-only items (not targets): {sum(loaded.context_items.values())} "
            f"on the plates ({escape(', '.join(sorted(loaded.context_items)))})",
            highlight=False,
        )
    if loaded.images_without_targets:
        console.print(
            f"{len(loaded.images_without_targets)} images have no target item and are not recorded"
        )
    if not any(image.split == "test" for image in loaded.images):
        # Said before the first request: `biteask reproduce` evaluates on test
        # dishes and refuses a recording that has none.
        dishes = ", ".join(sorted({image.dish for image in loaded.images}))
        console.print(
            "[yellow]warning:[/yellow] no image is in the test split, so every dish is "
            "recorded as calibration and `biteask reproduce` will find no test dishes in "
            f"this recording. Name them with --test-dish (dishes: {escape(dishes)}), or "
            "give manifest entries a `split`; resuming later with another split is refused.",
            highlight=False,
        )


def _resume(
    out: Path,
    existed: bool,
    writer: RecordingWriter,
    backend: OpenAIBackend,
    keep_context: bool,
    loaded: Manifest,
    console: Console,
) -> RecordState:
    """Check a resumed recording's settings; the state to keep (not saved yet), with its spend."""
    now = recording_settings(backend, keep_context)
    path = companion(out, ".state.json")
    # A state file without its recording is left from a recording since deleted.
    state = RecordState.load(path) if existed else None
    samples = list(writer.samples.values())
    check_resume(out, state.settings if state else None, now, samples, loaded)
    if state is None:
        state = RecordState(path, now, backend.meter.prior)
        if samples:
            backend.meter.note(
                f"{out} has no state file ({path.name}): its earlier spend is unknown, so "
                "--max-calls/--max-cost count from this run"
            )
    else:
        state.settings = now
        backend.meter.prior = state.spent
        if state.spent.calls:
            console.print(
                f"spent on {escape(str(out))} so far: {state.spent.calls} calls, "
                f"~${state.spent.cost_usd:.4f}; --max-calls/--max-cost count those too",
                highlight=False,
            )
    return state


def report(console: Console, summary: RecordSummary, backend: OpenAIBackend, out: Path) -> None:
    """What the run did, spent and left to do."""
    m = backend.meter
    total = m.total
    mode = "n choices" if backend.n_mode == "n" else "single requests (server refused n > 1)"
    console.print(
        f"{escape(str(out))}: {summary.lines_written} samples written ({summary.lines_before} "
        f"were there); {m.calls} calls ({m.retries} retries), {m.tokens:,} tokens, "
        f"~${m.cost_usd:.4f}; {m.samples_cached} answers from the cache; samples per "
        f"request: {mode}",
        highlight=False,
    )
    if m.prior.calls:
        console.print(
            f"the whole recording so far: {total.calls} calls, "
            f"{total.prompt_tokens + total.completion_tokens:,} tokens, ~${total.cost_usd:.4f}",
            highlight=False,
        )
    for note in m.notes:
        console.print(f"note: {escape(note)}", highlight=False)
    if summary.failures:
        console.print(
            f"model failures kept as {OTHER!r}: "
            + ", ".join(f"{k} × {v}" for k, v in sorted(summary.failures.items())),
            highlight=False,
        )
    if summary.dropped_items:
        console.print(
            f"items outside the vocabulary or named twice, left out: {summary.dropped_items}"
        )
    if summary.skipped:
        console.print(
            "skipped: " + ", ".join(f"{k} × {v}" for k, v in sorted(summary.skipped.items())),
            highlight=False,
        )
    if summary.stopped:
        console.print(
            f"[yellow]stopped:[/yellow] {escape(summary.stopped)}. Everything answered is "
            "kept; rerun with a larger budget to finish.",
            highlight=False,
        )
    elif summary.missing_samples:
        console.print(
            f"[yellow]incomplete:[/yellow] {summary.missing_samples} samples could not be "
            "read; rerun the same command to ask for them again.",
            highlight=False,
        )
    else:
        console.print(
            f"[green]complete.[/green] Replay: biteask reproduce --backend "
            f"replay:{escape(str(out))}",
            highlight=False,
        )
