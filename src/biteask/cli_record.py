"""The ``biteask record`` command (registered on the main app by :func:`register`).

Exit codes: 0 the recording is complete; 1 bad input or a server error (all
lines written so far are kept); 3 the budget (``--max-calls`` /
``--max-cost``) stopped the run; 4 some samples were skipped (refusals,
unusable answers) — rerun the same command to ask for them again.

``python -m biteask.cli_record record …`` runs the command without the rest
of the CLI.
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn
from rich.text import Text

from biteask.backends.cache import ResponseCache
from biteask.backends.openai import (
    MAX_IMAGE_SIDE,
    BackendCapabilityError,
    Meter,
    OpenAIBackend,
    OpenAIConfig,
)
from biteask.errors import BiteaskInputError
from biteask.foods import load_catalog
from biteask.modules import Example
from biteask.record import Recorder, RecordingWriter, RecordPlan, RecordSummary, load_manifest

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
            f"cached {m.samples_cached}  skipped {sum(m.skipped.values())}"
        )


def load_examples(path: Path, backend_image: Any) -> tuple[list[Example], list[Example]]:
    """In-context examples from a JSON file (paths relative to it)::

    {"m1": [{"file": "a.png", "answer": "banana\nbrownie"}],
     "m2": [{"file": "a.png", "label": "banana", "answer": "skewer"}]}
    """
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise BiteaskInputError(str(path), f"cannot read the examples ({exc})") from None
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
    max_calls: Annotated[int | None, typer.Option(help="Stop after this many requests.")] = None,
    max_cost: Annotated[
        float | None, typer.Option(help="Stop at this estimated cost, US$.")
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
        typer.Option(help="US$ per million input tokens (overrides the built-in table)."),
    ] = None,
    price_out: Annotated[float | None, typer.Option(help="US$ per million output tokens.")] = None,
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
        console.print(f"[red]error:[/red] the server cannot serve this protocol: {exc}")
        raise typer.Exit(1) from None
    except BiteaskInputError as exc:
        console.print(f"[red]error:[/red] {exc}")
        console.print(f"Everything recorded so far is kept in {out}; rerun to resume.")
        raise typer.Exit(1) from None
    _report(console, summary, backend, out)
    if summary.stopped:
        raise typer.Exit(EXIT_BUDGET)
    if summary.missing_samples:
        raise typer.Exit(EXIT_INCOMPLETE)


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
    catalog = load_catalog(foods)
    loaded = load_manifest(manifest, catalog, test_dishes)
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
    if price_in is not None or price_out is not None:
        prices = dict(config.prices)
        prices[model] = (price_in or 0.0, price_out or 0.0)
        config = replace(config, prices=prices)
    store = ResponseCache(cache_path or out.with_suffix(".cache.sqlite"), read=not no_cache)
    backend = OpenAIBackend(config, catalog, store)
    if examples is not None:
        m1_ex, m2_ex = load_examples(examples, backend.image)
        backend = OpenAIBackend(config, catalog, store, m1_examples=m1_ex, m2_examples=m2_ex)
    for name, count in sorted(loaded.context_items.items()):
        logging.getLogger("biteask.record").info(
            "context only (not a target): %s × %d", name, count
        )
    if loaded.context_items:
        console.print(
            f"context-only items (not targets): {sum(loaded.context_items.values())} "
            f"on the plates ({', '.join(sorted(loaded.context_items))})"
        )
    if loaded.images_without_targets:
        console.print(
            f"{len(loaded.images_without_targets)} images have no target item and are not recorded"
        )
    writer = RecordingWriter(out)
    if writer.repaired_bytes:
        console.print(
            f"[yellow]repaired {out}:[/yellow] cut a torn last line "
            f"({writer.repaired_bytes} bytes) left by an interrupted run"
        )
    if writer.existing:
        console.print(f"resuming: {writer.existing} samples already in {out}")
    recorder = Recorder(backend, writer, RecordPlan(timesteps, batch), keep_context)
    try:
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


def _report(console: Console, summary: RecordSummary, backend: OpenAIBackend, out: Path) -> None:
    m = backend.meter
    console.print(
        f"{out}: {summary.lines_written} samples written ({summary.lines_before} were there); "
        f"{m.calls} calls ({m.retries} retries), {m.tokens:,} tokens, ~${m.cost_usd:.4f}; "
        f"{m.samples_cached} answers from the cache; samples per request: "
        f"{'n choices' if backend.n_mode == 'n' else 'single requests (server refused n > 1)'}"
    )
    for note in m.notes:
        console.print(f"note: {note}")
    if m.skipped:
        console.print("skipped: " + ", ".join(f"{k} × {v}" for k, v in sorted(m.skipped.items())))
    if summary.stopped:
        console.print(
            f"[yellow]stopped:[/yellow] {summary.stopped}. Everything answered is "
            "kept; rerun with a larger budget to finish."
        )
    elif summary.missing_samples:
        console.print(
            f"[yellow]incomplete:[/yellow] {summary.missing_samples} samples were "
            "skipped; rerun the same command to ask for them again."
        )
    else:
        console.print(f"[green]complete.[/green] Replay: biteask reproduce --backend replay:{out}")


def register(app: typer.Typer) -> None:
    """Add the ``record`` command to ``app``."""
    app.command("record")(record)


def main() -> None:
    """Run ``record`` as its own program (``python -m biteask.cli_record record …``)."""
    app = typer.Typer(add_completion=False)

    @app.callback()
    def _root() -> None:
        """biteask record (stand-alone)."""

    register(app)
    app()


if __name__ == "__main__":
    main()
