"""The ``biteask record`` command (registered on the main app by :func:`register`).

``biteask record MANIFEST`` (``--backend openai``, the default) asks a
chat-completions model about real plate images (:mod:`biteask.cli.record_openai`).
``biteask record --backend simulated`` (or any backend ``biteask reproduce``
takes) records what the protocol asks that backend on its dishes, with the
same ``--seed``, ``--max-timesteps``, ``--n-batch``, ``--rules`` and
``--samples`` (:mod:`biteask.cli.record_protocol`); ``biteask reproduce
--backend replay:OUT`` with those options then writes the same report.

Exit codes (every line written so far is kept in all cases):

* 0 — the recording is complete;
* 1 — the server or the model cannot serve the protocol: no logprobs, an HTTP
  error, retries exhausted, a retry wait longer than ``--max-retry-wait``, no
  quota left (``insufficient_quota``), or answers in a format that never parses;
* 2 — bad input: an option, the manifest, the examples, ``--out`` (a folder,
  in use by another recorder under any name, recorded with other settings,
  another model or another served snapshot); also usage errors;
* 3 — the budget (``--max-calls`` / ``--max-cost``, over the whole recording)
  stopped the run;
* 4 — some samples could not be read (no logprobs, too few ``top_logprobs``, a
  broken body or one of the wrong shape) — rerun the same command to ask for
  them again.

``python -m biteask.cli.record record …`` runs the command without the rest
of the CLI.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape

from biteask.backends.openai import BackendCapabilityError, OpenAIBackendError
from biteask.cli.common import (
    DEFAULT_RULES,
    DishesOption,
    FoodsOption,
    ModulesOption,
    RulesOption,
    SamplesOption,
    SimDifficultyOption,
    SimProfileOption,
    SimTemperatureOption,
    run_alone,
)
from biteask.cli.record_openai import load_examples, report, run_openai
from biteask.cli.record_options import (
    DEFAULT_IMAGE_SIDE,
    DEFAULT_SEED,
    ApiKeyEnvOption,
    BackendOption,
    BackoffOption,
    BaseUrlOption,
    CacheOption,
    ConcurrencyOption,
    ExamplesOption,
    KeepContextOption,
    ManifestArgument,
    MaxCallsOption,
    MaxCostOption,
    MaxImageSideOption,
    MaxNOption,
    MaxRetryWaitOption,
    MaxTimestepsAliases,
    ModelOption,
    NBatchAliases,
    NoCacheOption,
    OpenAIRecordOptions,
    OutOption,
    PriceInOption,
    PriceOutOption,
    ProgressOption,
    RetriesOption,
    SeedOption,
    TemperatureOption,
    TestDishOption,
    TimeoutOption,
    TopM1Option,
    TopM2Option,
    VerboseOption,
)
from biteask.cli.record_protocol import ProtocolRecordOptions, record_protocol_command
from biteask.errors import BiteaskInputError

__all__ = ["EXIT_BAD_INPUT", "EXIT_BUDGET", "EXIT_INCOMPLETE", "EXIT_SERVER", "load_examples"]

EXIT_SERVER = 1
EXIT_BAD_INPUT = 2
EXIT_BUDGET = 3
EXIT_INCOMPLETE = 4


def record(
    manifest: ManifestArgument = None,
    backend: BackendOption = "openai",
    out: OutOption = Path("recording.jsonl"),
    model: ModelOption = "gpt-4o",
    base_url: BaseUrlOption = None,
    api_key_env: ApiKeyEnvOption = "OPENAI_API_KEY",
    test_dish: TestDishOption = None,
    foods: FoodsOption = None,
    max_timesteps: MaxTimestepsAliases = 5,
    n_batch: NBatchAliases = 10,
    seed: SeedOption = DEFAULT_SEED,
    rules: RulesOption = DEFAULT_RULES,
    samples: SamplesOption = "shared",
    dishes: DishesOption = None,
    sim_difficulty: SimDifficultyOption = 1.0,
    sim_temperature: SimTemperatureOption = 1.0,
    sim_profile: SimProfileOption = None,
    cache: CacheOption = None,
    no_cache: NoCacheOption = False,
    max_calls: MaxCallsOption = None,
    max_cost: MaxCostOption = None,
    temperature: TemperatureOption = 1.0,
    top_logprobs_m1: TopM1Option = 5,
    top_logprobs_m2: TopM2Option = None,
    max_n: MaxNOption = 10,
    concurrency: ConcurrencyOption = 8,
    timeout: TimeoutOption = 60.0,
    retries: RetriesOption = 5,
    backoff: BackoffOption = 1.0,
    max_retry_wait: MaxRetryWaitOption = 120.0,
    max_image_side: MaxImageSideOption = DEFAULT_IMAGE_SIDE,
    price_in: PriceInOption = None,
    price_out: PriceOutOption = None,
    examples: ExamplesOption = None,
    keep_context_items: KeepContextOption = True,
    progress: ProgressOption = True,
    verbose: VerboseOption = False,
    modules: ModulesOption = None,
) -> None:
    """Record m1 and m2 answers (of a real model on plate images, or of any backend), resumably.

    Rerun the same command to resume after a crash, a kill or a budget stop.
    Replay the result with `biteask reproduce --backend replay:OUT`.
    """
    console = _console(verbose)
    if backend != "openai":
        protocol = ProtocolRecordOptions(
            backend, out, manifest, seed, rules, samples, max_timesteps, n_batch, foods, dishes,
            sim_difficulty, sim_temperature, sim_profile, modules,
        )  # fmt: skip
        _record_protocol(protocol, console)
        return
    options = OpenAIRecordOptions(
        manifest, out, model, base_url, api_key_env, tuple(test_dish or ()), foods,
        max_timesteps, n_batch, cache, no_cache, max_calls, max_cost, temperature,
        top_logprobs_m1, top_logprobs_m2, max_n, concurrency, timeout, retries, backoff,
        max_image_side, price_in, price_out, examples, keep_context_items, progress, max_retry_wait,
    )  # fmt: skip
    _record_openai(options, console, modules)


def _console(verbose: bool) -> Console:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    return Console(stderr=True)


def _record_protocol(options: ProtocolRecordOptions, console: Console) -> None:
    try:
        record_protocol_command(options, console)
    except (BiteaskInputError, ValueError) as exc:
        _fail(console, str(exc), EXIT_BAD_INPUT, None)


def _record_openai(
    options: OpenAIRecordOptions, console: Console, modules: Path | None = None
) -> None:
    out = options.out
    if modules is not None:
        refused = BiteaskInputError("--modules", "the openai recorder records m1 and m2 only")
        _fail(console, str(refused), EXIT_BAD_INPUT, None)
    if options.manifest is None:
        missing = BiteaskInputError("MANIFEST", "the openai backend records a manifest's images")
        _fail(console, str(missing), EXIT_BAD_INPUT, None)
    try:
        summary, backend = run_openai(options, console)
    except BackendCapabilityError as exc:
        _fail(console, f"the server cannot serve this protocol: {exc}", EXIT_SERVER, out)
    except OpenAIBackendError as exc:
        _fail(console, str(exc), EXIT_SERVER, out)
    except BiteaskInputError as exc:
        _fail(console, str(exc), EXIT_BAD_INPUT, None)
    report(console, summary, backend, out)
    if summary.stopped:
        raise typer.Exit(EXIT_BUDGET)
    if summary.missing_samples:
        raise typer.Exit(EXIT_INCOMPLETE)


def _fail(console: Console, message: str, code: int, out: Path | None) -> NoReturn:
    # Messages hold user text and server text ("pip install 'biteask[openai]'",
    # a model's answer '["banana"]'): escaped, or rich takes [..] for markup and drops it.
    # One line, never wrapped: a path broken across lines cannot be copied.
    console.print(f"[red]error:[/red] {escape(message)}", highlight=False, soft_wrap=True)
    if out is not None and out.is_file() and out.stat().st_size:
        console.print(
            f"Everything recorded so far is kept in {escape(str(out))}; rerun to resume.",
            highlight=False,
        )
    raise typer.Exit(code)


def register(app: typer.Typer) -> None:
    """Add the ``record`` command to ``app``."""
    app.command("record")(record)


def main() -> None:
    """Run ``record`` as its own program (``python -m biteask.cli.record record …``)."""
    run_alone("record", register)


if __name__ == "__main__":
    main()
