"""The ``biteask record`` command (registered on the main app by :func:`register`).

Exit codes (every line written so far is kept in all cases):

* 0 — the recording is complete;
* 1 — the server or the model cannot serve the protocol: no logprobs, an HTTP
  error, retries exhausted, no quota left (``insufficient_quota``), or answers
  in a format that never parses;
* 2 — bad input: an option, the manifest, the examples, ``--out`` (a folder,
  in use by another recorder, recorded with other settings); also usage errors;
* 3 — the budget (``--max-calls`` / ``--max-cost``, over the whole recording)
  stopped the run;
* 4 — some samples could not be read (no logprobs, too few ``top_logprobs``, a
  broken body) — rerun the same command to ask for them again.

``python -m biteask.cli_record record …`` runs the command without the rest
of the CLI.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn
from rich.text import Text

from biteask.backends.cache import ResponseCache
from biteask.backends.openai import (
    MAX_IMAGE_SIDE,
    BackendCapabilityError,
    Meter,
    OpenAIBackend,
    OpenAIBackendError,
    OpenAIConfig,
)
from biteask.cli_common import run_alone
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, load_catalog
from biteask.modules import OTHER, Example
from biteask.record import (
    Manifest,
    Recorder,
    RecordingLock,
    RecordingWriter,
    RecordPlan,
    RecordState,
    RecordSummary,
    check_resume,
    companion,
    load_manifest,
    read_json,
    recording_settings,
)

EXIT_SERVER = 1
EXIT_BAD_INPUT = 2
EXIT_BUDGET = 3
EXIT_INCOMPLETE = 4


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


def record(
    manifest: Annotated[Path, typer.Argument(help="JSON manifest of plate images.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Recording (JSON Lines).")] = Path(
        "recording.jsonl"
    ),
    model: Annotated[str, typer.Option(help="Model name on the server.")] = "gpt-4o",
    base_url: Annotated[
        str | None,
        typer.Option(
            help="OpenAI-compatible server, e.g. http://localhost:8000/v1 (default: OpenAI)."
        ),
    ] = None,
    api_key_env: Annotated[
        str, typer.Option(help="Environment variable holding the API key.")
    ] = "OPENAI_API_KEY",
    test_dish: Annotated[
        list[str] | None,
        typer.Option(
            "--test-dish", help="A dish of the test split (repeat); others are calibration."
        ),
    ] = None,
    foods: Annotated[Path | None, typer.Option(help="Food catalog TOML.")] = None,
    timesteps: Annotated[int, typer.Option("--timesteps", "-T", min=1)] = 5,
    batch: Annotated[int, typer.Option("--batch", help="N_batch trials per timestep.", min=1)] = 10,
    cache: Annotated[
        Path | None,
        typer.Option(help="SQLite answer cache (default: OUT with suffix .cache.sqlite)."),
    ] = None,
    no_cache: Annotated[
        bool, typer.Option("--no-cache", help="Ask the model again (answers are still stored).")
    ] = False,
    max_calls: Annotated[
        int | None,
        typer.Option(min=0, help="Stop after this many requests, over every run of OUT."),
    ] = None,
    max_cost: Annotated[
        float | None,
        typer.Option(min=0.0, help="Stop at this estimated cost in US$, over every run of OUT."),
    ] = None,
    temperature: Annotated[float, typer.Option(min=0.0, max=2.0)] = 1.0,
    top_logprobs_m1: Annotated[int, typer.Option(min=1, max=20)] = 5,
    top_logprobs_m2: Annotated[
        int | None, typer.Option(min=1, max=20, help="Default: the size of the action space.")
    ] = None,
    max_n: Annotated[int, typer.Option(min=1, help="Most samples per request (n).")] = 10,
    concurrency: Annotated[int, typer.Option(min=1)] = 8,
    timeout: Annotated[float, typer.Option(help="Seconds per request.")] = 60.0,
    retries: Annotated[int, typer.Option(min=0)] = 5,
    backoff: Annotated[float, typer.Option(help="First backoff wait, seconds.")] = 1.0,
    max_image_side: Annotated[int, typer.Option(min=64)] = MAX_IMAGE_SIDE,
    price_in: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            help="US$ per million input tokens (overrides the built-in table; "
            "give --price-out too).",
        ),
    ] = None,
    price_out: Annotated[
        float | None,
        typer.Option(min=0.0, help="US$ per million output tokens (give --price-in too)."),
    ] = None,
    examples: Annotated[Path | None, typer.Option(help="In-context examples JSON.")] = None,
    keep_context_items: Annotated[
        bool,
        typer.Option(
            "--keep-context-items/--drop-context-items",
            help="Write context-only items (action null/outside the action space) to each "
            "line's `items`, as plate context for the substitute rule.",
        ),
    ] = True,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Record m1 and m2 answers of a real model on plate images, resumably.

    Rerun the same command to resume after a crash, a kill or a budget stop.
    Replay the result with `biteask reproduce --backend replay:OUT`.
    """
    console = Console(stderr=True)
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        summary, backend = _run(
            manifest,
            out,
            model,
            base_url,
            api_key_env,
            test_dish or [],
            foods,
            timesteps,
            batch,
            cache,
            no_cache,
            max_calls,
            max_cost,
            temperature,
            top_logprobs_m1,
            top_logprobs_m2,
            max_n,
            concurrency,
            timeout,
            retries,
            backoff,
            max_image_side,
            price_in,
            price_out,
            examples,
            keep_context_items,
            progress,
            console,
        )
    except BackendCapabilityError as exc:
        _fail(console, f"the server cannot serve this protocol: {exc}", EXIT_SERVER, out)
    except OpenAIBackendError as exc:
        _fail(console, str(exc), EXIT_SERVER, out)
    except BiteaskInputError as exc:
        _fail(console, str(exc), EXIT_BAD_INPUT, None)
    _report(console, summary, backend, out)
    if summary.stopped:
        raise typer.Exit(EXIT_BUDGET)
    if summary.missing_samples:
        raise typer.Exit(EXIT_INCOMPLETE)


def _fail(console: Console, message: str, code: int, out: Path | None) -> NoReturn:
    # Messages hold user text and server text ("pip install 'biteask[openai]'",
    # a model's answer '["banana"]'): escaped, or rich takes [..] for markup and drops it.
    console.print(f"[red]error:[/red] {escape(message)}", highlight=False)
    if out is not None and out.is_file() and out.stat().st_size:
        console.print(
            f"Everything recorded so far is kept in {escape(str(out))}; rerun to resume.",
            highlight=False,
        )
    raise typer.Exit(code)


def _run(
    manifest: Path,
    out: Path,
    model: str,
    base_url: str | None,
    api_key_env: str,
    test_dishes: list[str],
    foods: Path | None,
    timesteps: int,
    batch: int,
    cache_path: Path | None,
    no_cache: bool,
    max_calls: int | None,
    max_cost: float | None,
    temperature: float,
    top_m1: int,
    top_m2: int | None,
    max_n: int,
    concurrency: int,
    timeout: float,
    retries: int,
    backoff: float,
    max_image_side: int,
    price_in: float | None,
    price_out: float | None,
    examples: Path | None,
    keep_context: bool,
    progress: bool,
    console: Console,
) -> tuple[RecordSummary, OpenAIBackend]:
    # Everything that can be checked without the server is checked first: bad
    # input must not cost a request.
    _check_out(out)
    if (price_in is None) != (price_out is None):
        given = "--price-in" if price_out is None else "--price-out"
        missing = "--price-out" if price_out is None else "--price-in"
        raise BiteaskInputError(
            f"option {given}",
            f"needs {missing} too: a price table entry has an input and an output price "
            "(US$ per million tokens)",
        )
    catalog = load_catalog(foods)
    loaded = load_manifest(manifest, catalog, test_dishes)
    _note_manifest(console, loaded)
    config = OpenAIConfig(
        model=model,
        base_url=base_url,
        api_key_env=api_key_env,
        timeout=timeout,
        max_retries=retries,
        backoff_base=backoff,
        temperature=temperature,
        top_logprobs_m1=top_m1,
        top_logprobs_m2=top_m2,
        max_n=max_n,
        concurrency=concurrency,
        max_image_side=max_image_side,
        max_calls=max_calls,
        max_cost=max_cost,
    )
    if price_in is not None and price_out is not None:
        config = replace(config, prices={**config.prices, model: (price_in, price_out)})
    with RecordingLock(out):
        return _record_locked(
            loaded,
            out,
            config,
            catalog,
            cache_path,
            no_cache,
            examples,
            keep_context,
            RecordPlan(timesteps, batch),
            progress,
            console,
        )


def _record_locked(
    loaded: Manifest,
    out: Path,
    config: OpenAIConfig,
    catalog: FoodCatalog,
    cache_path: Path | None,
    no_cache: bool,
    examples: Path | None,
    keep_context: bool,
    plan: RecordPlan,
    progress: bool,
    console: Console,
) -> tuple[RecordSummary, OpenAIBackend]:
    """The run, while this process holds the recording's lock."""
    existed = out.exists()
    store = ResponseCache(cache_path or out.with_suffix(".cache.sqlite"), read=not no_cache)
    try:
        backend = OpenAIBackend(config, catalog, store)
        if examples is not None:
            m1_ex, m2_ex = load_examples(examples, backend.image)
            backend = OpenAIBackend(config, catalog, store, m1_examples=m1_ex, m2_examples=m2_ex)
        writer = RecordingWriter(out)
    except BaseException:
        store.close()
        raise
    try:
        state = _resume(out, existed, writer, backend, keep_context, loaded, console)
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
        backend.on_spend = state.save
        recorder = Recorder(backend, writer, plan, keep_context)
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            _MeterColumn(backend.meter),
            console=console,
            disable=not progress,
            transient=False,
        ) as bar:
            task = bar.add_task("images", total=len(loaded.images))
            summary = recorder.run(loaded, on_image=lambda _img: bar.advance(task))
    finally:
        writer.close()
        store.close()
    return summary, backend


def _check_out(out: Path) -> None:
    if out.is_dir():
        raise BiteaskInputError(
            "option --out",
            f"{out} is a folder; name the recording file, e.g. {out / 'recording.jsonl'}",
        )
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise BiteaskInputError(
                    "option --out", f"cannot create {out}: {parent} is a file, not a folder"
                )
            break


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
    """Check a resumed recording's settings; the state to keep, with what was spent."""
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
    state.save()
    return state


def _report(console: Console, summary: RecordSummary, backend: OpenAIBackend, out: Path) -> None:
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


def register(app: typer.Typer) -> None:
    """Add the ``record`` command to ``app``."""
    app.command("record")(record)


def main() -> None:
    """Run ``record`` as its own program (``python -m biteask.cli_record record …``)."""
    run_alone("record", register)


if __name__ == "__main__":
    main()
