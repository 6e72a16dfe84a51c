"""The options of ``biteask record``, declared once, and the settings they make.

T and N_batch are spelled as in ``biteask reproduce`` (``--max-timesteps``,
``--n-batch``); the old spellings ``-T``/``--timesteps`` and ``--batch`` are
aliases for one release.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from biteask.backends.openai import MAX_IMAGE_SIDE
from biteask.protocol.run import DEFAULT_SEED

__all__ = ["DEFAULT_SEED"]

ManifestArgument = Annotated[
    Path | None,
    typer.Argument(help="JSON manifest of plate images (the openai backend; none otherwise)."),
]
BackendOption = Annotated[
    str,
    typer.Option(
        help="'openai' (a chat-completions model on the manifest's images), or any "
        "backend of `biteask reproduce` ('simulated', 'replay:PATH'), recorded on its "
        "dishes through the protocol's own sampling."
    ),
]
OutOption = Annotated[Path, typer.Option("--out", "-o", help="Recording (JSON Lines).")]
ModelOption = Annotated[str, typer.Option(help="Model name on the server.")]
BaseUrlOption = Annotated[
    str | None,
    typer.Option(help="OpenAI-compatible server, e.g. http://localhost:8000/v1 (default: OpenAI)."),
]
ApiKeyEnvOption = Annotated[str, typer.Option(help="Environment variable holding the API key.")]
TestDishOption = Annotated[
    list[str] | None,
    typer.Option("--test-dish", help="A dish of the test split (repeat); others are calibration."),
]
MaxTimestepsAliases = Annotated[
    int,
    typer.Option(
        "--max-timesteps",
        "--timesteps",
        "-T",
        min=1,
        help="Timesteps per item before it fails (T). -T and --timesteps: deprecated aliases.",
    ),
]
NBatchAliases = Annotated[
    int,
    typer.Option(
        "--n-batch",
        "--batch",
        min=1,
        help="Trials per timestep for Rules 1b and 2 (N_batch). --batch: deprecated alias.",
    ),
]
CacheOption = Annotated[
    Path | None,
    typer.Option(help="SQLite answer cache (default: OUT with suffix .cache.sqlite)."),
]
NoCacheOption = Annotated[
    bool, typer.Option("--no-cache", help="Ask the model again (answers are still stored).")
]
MaxCallsOption = Annotated[
    int | None, typer.Option(min=0, help="Stop after this many requests, over every run of OUT.")
]
MaxCostOption = Annotated[
    float | None,
    typer.Option(min=0.0, help="Stop at this estimated cost in US$, over every run of OUT."),
]
TemperatureOption = Annotated[float, typer.Option(min=0.0, max=2.0)]
TopM1Option = Annotated[int, typer.Option(min=1, max=20)]
TopM2Option = Annotated[
    int | None, typer.Option(min=1, max=20, help="Default: the size of the action space.")
]
MaxNOption = Annotated[int, typer.Option(min=1, help="Most samples per request (n).")]
ConcurrencyOption = Annotated[int, typer.Option(min=1)]
TimeoutOption = Annotated[float, typer.Option(help="Seconds per request.")]
RetriesOption = Annotated[int, typer.Option(min=0)]
BackoffOption = Annotated[float, typer.Option(help="First backoff wait, seconds.")]
MaxRetryWaitOption = Annotated[
    float,
    typer.Option(
        min=0.0,
        help="Longest wait a server may ask for before a retry (Retry-After, retry-after-ms), "
        "seconds; a longer one stops the run (rerun later to resume).",
    ),
]
MaxImageSideOption = Annotated[int, typer.Option(min=64)]
PriceInOption = Annotated[
    float | None,
    typer.Option(
        min=0.0,
        help="US$ per million input tokens (overrides the built-in table; give --price-out too).",
    ),
]
PriceOutOption = Annotated[
    float | None,
    typer.Option(min=0.0, help="US$ per million output tokens (give --price-in too)."),
]
ExamplesOption = Annotated[Path | None, typer.Option(help="In-context examples JSON.")]
KeepContextOption = Annotated[
    bool,
    typer.Option(
        "--keep-context-items/--drop-context-items",
        help="Write context-only items (action null/outside the action space) to each "
        "line's `items`, as plate context for the substitute rule.",
    ),
]
SeedOption = Annotated[
    int,
    typer.Option(help="Seed of every random draw (a protocol recording: as for reproduce)."),
]
ProgressOption = Annotated[bool, typer.Option(help="Show a progress bar.")]
VerboseOption = Annotated[bool, typer.Option("--verbose", "-v")]


@dataclass(frozen=True)
class OpenAIRecordOptions:
    """The options of ``biteask record`` on a manifest with a chat-completions model."""

    manifest: Path | None
    out: Path
    model: str
    base_url: str | None
    api_key_env: str
    test_dishes: tuple[str, ...]
    foods: Path | None
    max_timesteps: int
    n_batch: int
    cache: Path | None
    no_cache: bool
    max_calls: int | None
    max_cost: float | None
    temperature: float
    top_logprobs_m1: int
    top_logprobs_m2: int | None
    max_n: int
    concurrency: int
    timeout: float
    retries: int
    backoff: float
    max_image_side: int
    price_in: float | None
    price_out: float | None
    examples: Path | None
    keep_context_items: bool
    progress: bool
    max_retry_wait: float = 120.0


#: The default of --max-image-side (re-exported for the command's signature).
DEFAULT_IMAGE_SIDE = MAX_IMAGE_SIDE
