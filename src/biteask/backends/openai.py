"""m1 and m2 on a real model: any server that speaks OpenAI's chat-completions protocol.

GPT-4o on api.openai.com, or a local vLLM, llama.cpp or Ollama server
(``base_url``). The official ``openai`` SDK is the client; it is imported only
when a backend is made, so the rest of biteask works without it
(``pip install 'biteask[openai]'``).

Each request sends the plate image as a base64 data URL (see
:func:`encode_image` for the size cap), ``logprobs=true`` and
``top_logprobs`` (5 for m1, |A_h| for m2, at most 20), and asks for all
missing samples of one question at once with ``n``. A server that refuses
``n > 1`` (or silently returns fewer choices) is asked with concurrent
single requests instead; :attr:`OpenAIBackend.n_mode` and the log say which.

The first answer is a capability probe: if logprobs are missing or shorter
than asked, :class:`BackendCapabilityError` stops the run with what is missing
and which server settings usually fix it.

Calls time out, and 429 / 5xx / connection errors are retried with
exponential backoff (our own loop, so that it is logged and testable; the
SDK's own retries are off). A 429 that says ``insufficient_quota`` is not
retried: waiting does not refill an account, so :class:`QuotaExhausted`
stops the run with the server's message. Other 4xx answers are a clear
error. A malformed body or one without choices is retried, then its samples
are skipped; so is an answer without logprobs or with short ``top_logprobs``.
Skips are counted in :attr:`OpenAIBackend.meter` and never cached or recorded.

Refusals and answers that name nothing from the module's list are *model*
failures, not transport failures: they are kept as the token ``other`` with
their confidence (see :mod:`biteask.modules`), counted in
``meter.failures``, cached and recorded like any answer. A systematic format
problem is caught early instead: when a module's first
:attr:`OpenAIConfig.format_check` answers are all unusable,
:class:`AnswerFormatError` stops the run, naming what the model answered and
what was expected, and none of those answers is kept.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import logging
import math
import os
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import numpy as np

from biteask.backends.base import ActionRequests, DetectionRequests
from biteask.backends.cache import ResponseCache, cache_key
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, PlateImage
from biteask.modules import (
    OTHER,
    ActionSelector,
    AnswerProblem,
    Example,
    FailureKind,
    FoodDetector,
    Message,
    ParsedAnswer,
)
from biteask.outputs import NO_TOKEN, ModuleOutput, OutputArrays, Vocabulary

if TYPE_CHECKING:
    from openai import OpenAI

log = logging.getLogger("biteask.openai")

#: Longest image side sent to the API, in pixels (OpenAI scales larger images down anyway).
MAX_IMAGE_SIDE = 2048
#: Largest encoded image sent, in bytes (OpenAI's limit per image is 20 MB).
MAX_IMAGE_BYTES = 20 * 1024 * 1024
#: The API's limit on ``top_logprobs``.
MAX_TOP_LOGPROBS = 20

#: US$ per million tokens (input, output), OpenAI list prices; longest prefix wins.
DEFAULT_PRICES: dict[str, tuple[float, float]] = {
    "gpt-4o": (2.50, 10.00),
    "gpt-4o-2024-05-13": (5.00, 15.00),
    "gpt-4o-mini": (0.15, 0.60),
    "gpt-4.1": (2.00, 8.00),
    "gpt-4.1-mini": (0.40, 1.60),
    "gpt-4.1-nano": (0.10, 0.40),
    "gpt-4-turbo": (10.00, 30.00),
}

Module = Literal["m1", "m2"]
_T = TypeVar("_T")
_R = TypeVar("_R")


class OpenAIBackendError(BiteaskInputError):
    """The server or its answers are not usable (names the server and the problem)."""


class BackendCapabilityError(OpenAIBackendError):
    """The server does not give what the protocol needs (token logprobs)."""


class AnswerFormatError(OpenAIBackendError):
    """A module's first answers all name nothing from its list: a systematic format problem."""


class QuotaExhausted(OpenAIBackendError):
    """The account has no quota left (HTTP 429 ``insufficient_quota``); retrying cannot help."""


class BudgetExhausted(Exception):
    """A call would exceed ``max_calls`` or ``max_cost`` (a clean stop, not an error)."""


def _sdk() -> Any:
    try:
        import openai
    except ImportError:
        raise BiteaskInputError(
            "backend openai",
            "the `openai` package is not installed; run: pip install 'biteask[openai]'",
        ) from None
    return openai


# ------------------------------------------------------------------ images ---


#: The EXIF tag that says how a camera held the picture (1: upright).
EXIF_ORIENTATION = 0x0112


@dataclass(frozen=True, slots=True)
class EncodedImage:
    """An image ready to send: data URL, digest of the file bytes, and what was done to it.

    ``size`` is the size sent; ``reencoded`` is False when the file's own bytes
    are sent; ``rotated`` is True when the pixels were turned upright by the
    file's EXIF orientation.
    """

    url: str
    sha256: str
    size: tuple[int, int]
    reencoded: bool
    rotated: bool = False


def encode_image(
    path: Path, max_side: int = MAX_IMAGE_SIDE, max_bytes: int = MAX_IMAGE_BYTES
) -> EncodedImage:
    """Read, check and encode an image as a data URL.

    PNG and JPEG files within the caps are sent byte for byte. Anything else
    (other formats, a longest side over ``max_side``, a file over
    ``max_bytes``, a photo whose EXIF orientation says it is stored sideways
    or upside down) is decoded, turned upright, scaled down to fit
    ``max_side``, and re-encoded as PNG (images with transparency) or JPEG
    (quality 90, lowered until it fits ``max_bytes``). Unreadable, truncated
    or non-image files raise :class:`~biteask.errors.BiteaskInputError`
    naming the file.
    """
    try:
        from PIL import Image, ImageOps, UnidentifiedImageError
    except ImportError:
        raise BiteaskInputError(
            str(path), "Pillow is needed to send images; run: pip install 'biteask[openai]'"
        ) from None
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BiteaskInputError(str(path), f"cannot read the image ({exc.strerror})") from None
    digest = hashlib.sha256(data).hexdigest()
    try:
        with Image.open(io.BytesIO(data)) as probe:
            fmt = probe.format
            probe.load()  # decodes every pixel: catches truncated files
            orientation = probe.getexif().get(EXIF_ORIENTATION, 1)
            # A phone stores a portrait photo as landscape pixels plus an EXIF
            # tag; a server that ignores the tag would show the model a plate
            # on its side. Turn the pixels upright (and drop the tag) first.
            rotated = orientation not in (1, None)
            image = ImageOps.exif_transpose(probe) if rotated else probe.copy()
    except UnidentifiedImageError:
        raise BiteaskInputError(str(path), "is not an image Pillow can read") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise BiteaskInputError(str(path), f"is a damaged or truncated image ({exc})") from None
    width, height = image.size
    if (
        fmt in ("PNG", "JPEG")
        and not rotated
        and max(width, height) <= max_side
        and len(data) <= max_bytes
    ):
        mime = "image/png" if fmt == "PNG" else "image/jpeg"
        return EncodedImage(_data_url(mime, data), digest, (width, height), False)
    scale = min(1.0, max_side / max(width, height))
    if scale < 1.0:
        image = image.resize(
            (max(1, round(width * scale)), max(1, round(height * scale))), Image.Resampling.LANCZOS
        )
    has_alpha = image.mode in ("RGBA", "LA") or "transparency" in image.info
    for quality in (90, 80, 70, 55, 40):
        out = io.BytesIO()
        if has_alpha and quality == 90:
            image.save(out, format="PNG", optimize=True)
            mime = "image/png"
        else:
            image.convert("RGB").save(out, format="JPEG", quality=quality)
            mime = "image/jpeg"
        if out.tell() <= max_bytes:
            return EncodedImage(_data_url(mime, out.getvalue()), digest, image.size, True, rotated)
    raise BiteaskInputError(str(path), f"does not fit {max_bytes} bytes even as a small JPEG")


def _data_url(mime: str, data: bytes) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


# ------------------------------------------------------------------- usage ---


def price_of(model: str, prices: Mapping[str, tuple[float, float]]) -> tuple[float, float] | None:
    """Price per million (input, output) tokens: exact model name, else its longest prefix."""
    if model in prices:
        return prices[model]
    matches = [name for name in prices if model.startswith(name + "-")]
    return prices[max(matches, key=len)] if matches else None


@dataclass(frozen=True, slots=True)
class Spend:
    """Requests sent, tokens and estimated cost (US$), e.g. of a recording's earlier runs."""

    calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0


@dataclass
class Meter:
    """Calls, tokens, cost and problems of a backend over its life (one run).

    ``prior`` is what earlier runs of the same recording spent: the budget
    (``max_calls``, ``max_cost``) holds for :attr:`total`, this run and those
    together. ``skipped`` counts samples that could not be read (asked again on
    a rerun); ``failures`` counts fresh answers kept as the token ``other``
    (refusals, off-list answers); ``dropped_items`` counts m1 items left out of
    usable answers.
    """

    calls: int = 0
    retries: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0
    samples_fresh: int = 0
    samples_cached: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    failures: Counter[str] = field(default_factory=Counter)
    dropped_items: int = 0
    notes: list[str] = field(default_factory=list)
    prior: Spend = field(default_factory=Spend)

    @property
    def tokens(self) -> int:
        """Prompt plus completion tokens."""
        return self.prompt_tokens + self.completion_tokens

    @property
    def total(self) -> Spend:
        """What the recording has cost so far: earlier runs plus this one."""
        return Spend(
            self.prior.calls + self.calls,
            self.prior.prompt_tokens + self.prompt_tokens,
            self.prior.completion_tokens + self.completion_tokens,
            self.prior.cost_usd + self.cost_usd,
        )

    def note(self, text: str) -> None:
        """Log a note once."""
        if text not in self.notes:
            self.notes.append(text)
            log.warning(text)


@dataclass(frozen=True, slots=True)
class Sample:
    """One answer: ranked outputs (m1: one per item; m2: exactly one) and its usage share.

    ``failure`` says why a model failure (top token ``other``) was one: a
    ``"refusal"`` or an ``"off_list"`` answer; ``None`` for a usable answer.
    """

    outputs: tuple[ModuleOutput, ...]
    text: str
    prompt_sha256: str
    usage: dict[str, float]
    cached: bool
    dropped: tuple[str, ...] = ()
    failure: FailureKind | None = None

    @property
    def usable(self) -> bool:
        """Whether the answer named something from the module's list."""
        return self.failure is None


@dataclass
class BatchResult:
    """The samples of one question (one decision's batch), by sample id; skips with the reason.

    ``stopped`` holds the budget message when the budget ran out midway.
    ``calls``, tokens and ``cost_usd`` are what this question cost (0 when cached).
    """

    samples: dict[str, Sample] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    stopped: str | None = None
    calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0


# ----------------------------------------------------------------- config ---


@dataclass(frozen=True)
class OpenAIConfig:
    """Where to send requests and how.

    ``api_key_env`` names the environment variable with the key; local servers
    accept any value (``OPENAI_API_KEY=dummy``). ``max_n`` caps ``n`` per
    request; ``use_n=False`` asks one sample per request from the start;
    ``concurrency`` caps parallel requests. Backoff waits
    ``backoff_base * 2**attempt`` seconds (at most ``backoff_max``).
    ``format_check``: stop with :class:`AnswerFormatError` when a module's
    first this-many fresh answers all name nothing from its list (0: never).
    """

    model: str = "gpt-4o"
    base_url: str | None = None
    api_key_env: str = "OPENAI_API_KEY"
    timeout: float = 60.0
    max_retries: int = 5
    backoff_base: float = 1.0
    backoff_max: float = 30.0
    temperature: float = 1.0
    max_tokens_m1: int = 60
    max_tokens_m2: int = 5
    top_logprobs_m1: int = 5
    top_logprobs_m2: int | None = None
    max_n: int = 10
    use_n: bool = True
    concurrency: int = 8
    max_image_side: int = MAX_IMAGE_SIDE
    max_image_bytes: int = MAX_IMAGE_BYTES
    prices: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_PRICES))
    max_calls: int | None = None
    max_cost: float | None = None
    format_check: int = 3

    def __post_init__(self) -> None:
        for name in ("top_logprobs_m1", "top_logprobs_m2"):
            value = getattr(self, name)
            if value is not None and not 1 <= value <= MAX_TOP_LOGPROBS:
                raise BiteaskInputError(
                    f"option {name}", f"must be 1..{MAX_TOP_LOGPROBS}, got {value}"
                )
        if self.max_n < 1 or self.concurrency < 1:
            raise BiteaskInputError("options max_n/concurrency", "must be at least 1")


_N_REFUSED = re.compile(
    r"(\bn\b\s*(must|should|>|=|is not|can ?not|only)|'n'|\"n\"|param(eter)?\s*n\b|"
    r"only one (completion )?choice|n > 1|n>1|multiple (choices|completions))",
    re.IGNORECASE,
)
_LOGPROBS_REFUSED = re.compile(r"logprob", re.IGNORECASE)

_FIX_HINT = (
    "Servers that usually work: OpenAI gpt-4o / gpt-4o-mini / gpt-4.1 (not reasoning models "
    "such as o1/o3/gpt-5, which refuse logprobs); vLLM started with `--max-logprobs 20` "
    "(a lower cap cuts top_logprobs); a recent llama.cpp llama-server whose "
    "/v1/chat/completions maps `logprobs`/`top_logprobs` (older builds and llamafile drop "
    "them; their native `n_probs` / `--n-probs` is not read by the OpenAI endpoint); "
    "Ollama 0.12.11 or newer (older versions drop logprobs)."
)


@dataclass(frozen=True, slots=True)
class _Request:
    module: Module
    messages: list[Message]
    top_logprobs: int
    max_tokens: int


class OpenAIBackend:
    """A :class:`~biteask.backends.base.Backend` whose m1 and m2 are a chat-completions model."""

    name = "openai"
    simulated = False

    def __init__(
        self,
        config: OpenAIConfig,
        catalog: FoodCatalog,
        cache: ResponseCache | None = None,
        client: OpenAI | None = None,
        m1_examples: Sequence[Example] = (),
        m2_examples: Sequence[Example] = (),
    ) -> None:
        self.config = config
        self.model = config.model
        self.catalog = catalog
        self.cache = cache
        self.detector = FoodDetector(catalog, tuple(m1_examples), config.top_logprobs_m1)
        self.selector = ActionSelector(catalog, tuple(m2_examples), config.top_logprobs_m2)
        if self.selector.n_top > MAX_TOP_LOGPROBS:
            raise BiteaskInputError(
                "option top_logprobs_m2",
                f"|A_h| = {self.selector.n_top} exceeds {MAX_TOP_LOGPROBS}",
            )
        self.meter = Meter()
        #: "n": samples come as n choices of one request; "single": one request per sample.
        self.n_mode: Literal["n", "single"] = "n" if config.use_n else "single"
        #: Called with :attr:`Meter.total` whenever it changes (``biteask record``
        #: persists it, so that a resumed run knows what was spent).
        self.on_spend: Callable[[Spend], None] | None = None
        self._probed: set[int] = set()
        # The format check: modules whose answers passed it, and the texts of
        # the unusable answers each module gave before it passed.
        self._format_ok: set[Module] = set()
        self._unusable: dict[Module, list[str]] = {"m1": [], "m2": []}
        self._lock = threading.Lock()
        self._spend_lock = threading.Lock()
        self._images: dict[Path, EncodedImage] = {}
        self._client = client if client is not None else self._make_client()
        self._price = price_of(config.model, config.prices)
        if self._price is None:
            self.meter.note(f"no price known for model {config.model!r}: its cost is counted as 0")

    def _make_client(self) -> OpenAI:
        openai = _sdk()
        key = os.environ.get(self.config.api_key_env)
        if not key:
            if self.config.base_url is None:
                raise BiteaskInputError(
                    f"environment variable {self.config.api_key_env}",
                    "is not set; put your OpenAI API key there (any value works for a local "
                    "server given with --base-url)",
                )
            key = "sk-no-key"  # local servers accept anything
        client: OpenAI = openai.OpenAI(
            api_key=key, base_url=self.config.base_url, timeout=self.config.timeout, max_retries=0
        )
        return client

    # -------------------------------------------------------------- images ---

    def image(self, path: Path) -> EncodedImage:
        """The encoded image at ``path`` (memoised)."""
        with self._lock:
            found = self._images.get(path)
        if found is None:
            found = encode_image(path, self.config.max_image_side, self.config.max_image_bytes)
            with self._lock:
                self._images[path] = found
        return found

    def _plate_image(self, image: PlateImage) -> EncodedImage:
        if image.path is None:
            raise BiteaskInputError(
                f"image {image.image_id}", "has no file; the openai backend needs real plate images"
            )
        return self.image(image.path)

    # ----------------------------------------------------------- questions ---

    def detect(self, image: EncodedImage, sample_ids: Sequence[str]) -> BatchResult:
        """m1's answers for one image, one sample per id (e.g. ``"simulation/7"``)."""
        request = _Request(
            "m1",
            self.detector.messages(image.url),
            self.config.top_logprobs_m1,
            self.config.max_tokens_m1,
        )
        return self._ask(request, image, sample_ids, self._parse_m1)

    def select(self, image: EncodedImage, label: str, sample_ids: Sequence[str]) -> BatchResult:
        """m2's answers for food ``label`` on one image, one sample per id."""
        request = _Request(
            "m2",
            self.selector.messages(image.url, label),
            self.selector.n_top,
            self.config.max_tokens_m2,
        )
        return self._ask(request, image, sample_ids, self._parse_m2)

    def _parse_m1(self, choice: Mapping[str, Any]) -> ParsedAnswer:
        return self.detector.parse(_content(choice), _refusal(choice))

    def _parse_m2(self, choice: Mapping[str, Any]) -> ParsedAnswer:
        return self.selector.parse(_content(choice), _refusal(choice))

    def trust_format(self, module: Module) -> None:
        """Let ``module`` skip the format check: its answers were usable before.

        ``biteask record`` calls this when a resumed recording already holds
        a usable answer of the module, so that a run that starts on hard
        images is not stopped for them.
        """
        with self._lock:
            self._format_ok.add(module)

    def prompt_template_sha256(self, module: Module) -> str:
        """SHA-256 of a module's prompt with a placeholder for the plate image.

        Example images count by their digest, so the hash is stable across runs.
        """
        placeholder = "data:image/png;base64,PLATE"
        if module == "m1":
            messages = self.detector.messages(placeholder)
        else:
            messages = self.selector.messages(placeholder, "{label}")
        return hashlib.sha256(json.dumps(messages, sort_keys=True).encode()).hexdigest()

    # -------------------------------------------------------------- engine ---

    def _prompt_sha(self, request: _Request, images: Iterable[EncodedImage]) -> str:
        text = json.dumps(request.messages, sort_keys=True)
        for img in images:  # hash the image digest, not its base64
            text = text.replace(img.url, f"sha256:{img.sha256}")
        return hashlib.sha256(text.encode()).hexdigest()

    def _params(self, request: _Request) -> dict[str, Any]:
        return {
            "temperature": self.config.temperature,
            "max_tokens": request.max_tokens,
            "logprobs": True,
            "top_logprobs": request.top_logprobs,
            "image_cap": [self.config.max_image_side, self.config.max_image_bytes],
        }

    def _ask(
        self,
        request: _Request,
        image: EncodedImage,
        sample_ids: Sequence[str],
        parse: Callable[[Mapping[str, Any]], ParsedAnswer],
    ) -> BatchResult:
        prompt_sha = self._prompt_sha(request, [image])
        params = self._params(request)
        keys = {
            sid: cache_key(
                {
                    "image": image.sha256,
                    # Only for turned images, so that every other key stays as it was.
                    **({"rotated": True} if image.rotated else {}),
                    "prompt": prompt_sha,
                    "model": self.config.model,
                    "params": params,
                    "sample": sid,
                }
            )
            for sid in sample_ids
        }
        result = BatchResult()
        missing: list[str] = []
        for sid in sample_ids:
            stored = self.cache.get(keys[sid]) if self.cache is not None else None
            if stored is not None and _misread(stored):
                stored = None  # asked again: the old parser read it wrong
            if stored is not None:
                sample = _sample_from_cache(stored, prompt_sha)
                result.samples[sid] = sample
                with self._lock:
                    self.meter.samples_cached += 1
                if sample.usable:
                    self.trust_format(request.module)  # it passed the check when it was kept
            else:
                missing.append(sid)
        if not missing:
            return result
        # Unusable answers wait here until the format check has passed (then
        # they are kept) or failed (then they are dropped, never cached).
        held: list[tuple[str, Sample]] = []

        def keep(sid: str, sample: Sample) -> None:
            result.samples[sid] = sample
            with self._lock:
                self.meter.samples_fresh += 1
                self.meter.dropped_items += len(sample.dropped)
                if sample.failure is not None:
                    self.meter.failures[sample.failure] += 1
            if sample.dropped:
                log.info(
                    "m1 named items outside the vocabulary or twice, dropped: %s", sample.dropped
                )
            if sample.failure is not None:
                log.info(
                    "%s answered %s, kept as %r: %r",
                    request.module,
                    sample.failure,
                    OTHER,
                    sample.text[:120],
                )
            if self.cache is not None:
                self.cache.put(keys[sid], _sample_to_cache(sample))

        def store(sid: str, choice: Mapping[str, Any], usage: dict[str, float]) -> None:
            try:
                parsed = parse(choice)
            except AnswerProblem as problem:
                self._skip(result, sid, problem.kind, problem.detail)
                return
            sample = Sample(
                parsed.outputs,
                _text(choice) or parsed.text,
                prompt_sha,
                usage,
                False,
                parsed.dropped,
                parsed.failure,
            )
            for ready in self._admit(request.module, sid, sample, held):
                keep(*ready)

        self._fetch(request, missing, store, result)
        # The question ended before the check could tell: these are answers like any.
        for sid, sample in held:
            keep(sid, sample)
        return result

    def _admit(
        self, module: Module, sid: str, sample: Sample, held: list[tuple[str, Sample]]
    ) -> list[tuple[str, Sample]]:
        """The format check: which answers may be kept now (raises when it fails)."""
        limit = self.config.format_check
        with self._lock:
            if limit <= 0 or module in self._format_ok:
                return [(sid, sample)]
            if sample.usable:
                self._format_ok.add(module)
                ready = [*held, (sid, sample)]
                held.clear()
                return ready
            seen = self._unusable[module]
            seen.append(sample.text)
            held.append((sid, sample))
            if len(seen) < limit:
                return []
            kept = len(seen) - len(held)
        raise self._format_error(module, seen, kept)

    def _format_error(self, module: Module, texts: Sequence[str], kept: int) -> AnswerFormatError:
        if module == "m1":
            lists, expected = "no food of the vocabulary", self.detector.expected_format
        else:
            lists, expected = "no action of the action space", self.selector.expected_format
        shown = "; ".join(repr(t[:100]) for t in texts)
        recorded = (
            "None of them was recorded."
            if kept == 0
            else f"{kept} of them were recorded (as {OTHER!r}) before the check could tell."
        )
        return AnswerFormatError(
            self._where(),
            f"{module}'s first {len(texts)} answers name {lists}, so the answer format (or "
            f"the server's chat template) is probably wrong, and asking on would spend the "
            f"budget on answers that cannot be used. The model answered: {shown}. "
            f"Expected: {expected}. {recorded} Fix the prompt (--examples), the model or the "
            "server, then rerun.",
        )

    def _where(self) -> str:
        return f"server {self.config.base_url or 'api.openai.com'} (model {self.config.model})"

    def _skip(self, result: BatchResult, sid: str, kind: str, detail: str) -> None:
        with self._lock:
            self.meter.skipped[kind] += 1
            result.skipped[sid] = f"{kind}: {detail}"
        log.warning("skipped sample %s: %s: %s", sid, kind, detail)

    def _fetch(
        self,
        request: _Request,
        sample_ids: list[str],
        store: Callable[[str, Mapping[str, Any], dict[str, float]], None],
        result: BatchResult,
    ) -> None:
        pending = list(sample_ids)
        # Requests run one at a time until the capability probe, an n-refusal
        # and the format check are settled, so that a server that cannot serve
        # the protocol costs one request, not `concurrency` of them.
        while pending and result.stopped is None and not self._settled(request):
            chunk = pending[: self._chunk_size(len(pending))]
            pending = pending[len(chunk) :]
            pending = self._run_chunk(request, chunk, store, result) + pending
        while pending and result.stopped is None:
            size = self._chunk_size(len(pending))
            chunks = [pending[i : i + size] for i in range(0, len(pending), size)]
            pending = []
            workers = min(self.config.concurrency, len(chunks))
            if workers == 1:
                leftovers = [self._run_chunk(request, c, store, result) for c in chunks]
            else:
                with ThreadPoolExecutor(workers) as pool:
                    leftovers = list(
                        pool.map(lambda c: self._run_chunk(request, c, store, result), chunks)
                    )
            for rest in leftovers:
                pending.extend(rest)

    def _settled(self, request: _Request) -> bool:
        with self._lock:
            return request.top_logprobs in self._probed and (
                self.config.format_check <= 0 or request.module in self._format_ok
            )

    def _chunk_size(self, count: int) -> int:
        return 1 if self.n_mode == "single" else min(count, self.config.max_n)

    def _run_chunk(
        self,
        request: _Request,
        chunk: list[str],
        store: Callable[[str, Mapping[str, Any], dict[str, float]], None],
        result: BatchResult,
    ) -> list[str]:
        """Ask for ``len(chunk)`` samples in one request; return ids still to ask for."""
        if result.stopped is not None:
            return []
        try:
            body = self._call(request, len(chunk))
        except BudgetExhausted as stop:
            with self._lock:
                result.stopped = str(stop)
            return []
        except _NRefused:
            return chunk  # asked again, now one by one
        except _BadBody as bad:
            for sid in chunk:
                self._skip(result, sid, bad.kind, bad.detail)
            return []
        choices = sorted(body["choices"], key=lambda c: int(c.get("index", 0)))
        usage = self._account(body, len(choices))
        with self._lock:
            result.calls += 1
            result.prompt_tokens += round(usage["prompt_tokens"] * len(choices))
            result.completion_tokens += round(usage["completion_tokens"] * len(choices))
            result.cost_usd += usage["cost_usd"] * len(choices)
        for sid, choice in zip(chunk, choices, strict=False):
            store(sid, choice, usage)
        if len(choices) < len(chunk):
            # The server ignores n (Ollama does): ask for the rest one by one.
            self._switch_to_single(f"asked for n={len(chunk)}, got {len(choices)} choices")
            return chunk[len(choices) :]
        return []

    def _switch_to_single(self, why: str) -> None:
        with self._lock:
            if self.n_mode == "single":
                return
            self.n_mode = "single"
        self.meter.note(
            f"server {self.config.base_url or 'api.openai.com'} does not honour "
            f"n > 1 ({why}); using concurrent single requests instead"
        )

    def _account(self, body: Mapping[str, Any], n_choices: int) -> dict[str, float]:
        usage = body.get("usage") if isinstance(body.get("usage"), dict) else None
        if usage is None:
            self.meter.note("the server reports no token usage; tokens and cost count as 0")
            usage = {}
        prompt = _int(usage.get("prompt_tokens"))
        completion = _int(usage.get("completion_tokens"))
        cost = 0.0
        if self._price is not None:
            cost = (prompt * self._price[0] + completion * self._price[1]) / 1e6
        with self._lock:
            self.meter.prompt_tokens += prompt
            self.meter.completion_tokens += completion
            self.meter.cost_usd += cost
        self._spent()
        share = max(1, n_choices)
        # Each sample carries its share of the request (the prompt is paid once per request).
        return {
            "prompt_tokens": round(prompt / share, 3),
            "completion_tokens": round(completion / share, 3),
            "cost_usd": round(cost / share, 8),
        }

    def _check_budget(self) -> None:
        cfg = self.config
        with self._lock:
            total, prior = self.meter.total, self.meter.prior
            if cfg.max_calls is not None and total.calls >= cfg.max_calls:
                earlier = f", {prior.calls} of them in earlier runs" if prior.calls else ""
                raise BudgetExhausted(
                    f"budget reached: {total.calls} calls{earlier} (--max-calls {cfg.max_calls})"
                )
            if cfg.max_cost is not None and total.cost_usd >= cfg.max_cost:
                earlier = f", ${prior.cost_usd:.4f} of it in earlier runs" if prior.calls else ""
                raise BudgetExhausted(
                    f"budget reached: ${total.cost_usd:.4f} spent{earlier} "
                    f"(--max-cost {cfg.max_cost})"
                )
            # Counted before it is sent: a run killed while waiting still paid for it.
            self.meter.calls += 1
        self._spent()

    def _spent(self) -> None:
        if self.on_spend is None:
            return
        # One at a time and read under the lock, so totals reach the hook in order.
        with self._spend_lock:
            with self._lock:
                total = self.meter.total
            self.on_spend(total)

    def _call(self, request: _Request, n: int) -> dict[str, Any]:
        """One chat completion with retries; returns the decoded JSON body."""
        openai = _sdk()
        where = self._where()
        attempt = 0
        while True:
            self._check_budget()
            kwargs: dict[str, Any] = {
                "model": self.config.model,
                "messages": request.messages,
                "temperature": self.config.temperature,
                "max_tokens": request.max_tokens,
                "logprobs": True,
                "top_logprobs": request.top_logprobs,
            }
            if n > 1:
                kwargs["n"] = n
            problem: str
            try:
                raw = self._client.chat.completions.with_raw_response.create(**kwargs)
                body = _decode(raw.text)
                self._probe(body, request, n)
                return body
            except openai.RateLimitError as exc:
                if _is_quota(exc):
                    # Waiting does not refill an account: retrying would only
                    # spend the time of `retries` backoffs before the same stop.
                    raise QuotaExhausted(
                        where,
                        f"answered HTTP 429 insufficient_quota: {_error_message(exc)} "
                        "(not retried: add credit or raise the account's limit, then rerun "
                        "the same command to resume)",
                    ) from None
                problem = f"HTTP {exc.status_code}"
                retry_after = _retry_after(exc)
            except openai.InternalServerError as exc:
                problem = f"HTTP {exc.status_code}"
                retry_after = _retry_after(exc)
            except openai.APITimeoutError:
                problem, retry_after = f"timed out after {self.config.timeout} s", None
            except openai.APIConnectionError as exc:
                problem, retry_after = f"connection failed ({exc})", None
            except openai.APIStatusError as exc:
                message = _error_message(exc)
                if n > 1 and exc.status_code in (400, 422) and _N_REFUSED.search(message):
                    self._switch_to_single(f"HTTP {exc.status_code}: {message}")
                    raise _NRefused from None
                if exc.status_code in (400, 422) and _LOGPROBS_REFUSED.search(message):
                    raise BackendCapabilityError(
                        where, f"refuses logprobs (HTTP {exc.status_code}: {message}). {_FIX_HINT}"
                    ) from None
                raise OpenAIBackendError(
                    where,
                    f"answered HTTP {exc.status_code}: {message}"
                    + (" (check the API key)" if exc.status_code in (401, 403) else "")
                    + (" (check --model and --base-url)" if exc.status_code == 404 else ""),
                ) from None
            except _BadBody as bad:
                problem, retry_after = f"{bad.kind}: {bad.detail}", None
                if attempt >= self.config.max_retries:
                    raise
            if attempt >= self.config.max_retries:
                raise OpenAIBackendError(
                    where, f"failed after {attempt + 1} attempts; last: {problem}"
                )
            wait = min(self.config.backoff_max, self.config.backoff_base * 2**attempt)
            if retry_after is not None:
                wait = min(self.config.backoff_max, max(wait, retry_after))
            with self._lock:
                self.meter.retries += 1
            log.warning(
                "%s: %s; retry %d of %d in %.2f s",
                where,
                problem,
                attempt + 1,
                self.config.max_retries,
                wait,
            )
            time.sleep(wait)
            attempt += 1

    def _probe(self, body: Mapping[str, Any], request: _Request, n: int) -> None:
        """On the first answer for each top_logprobs size: are logprobs there, and complete?"""
        with self._lock:
            if request.top_logprobs in self._probed:
                return
        where = self._where()
        for choice in body["choices"]:
            if _refusal(choice):
                continue  # a refusal says nothing about capabilities
            content = _content(choice)
            if not content:
                raise BackendCapabilityError(
                    where,
                    "answered without token logprobs (`choices[].logprobs.content` is "
                    f"missing) although logprobs=true was asked; with images some servers drop "
                    f"them silently. {_FIX_HINT}",
                )
            tops = [len(t.get("top_logprobs") or []) for t in content if isinstance(t, dict)]
            if not tops or max(tops) < request.top_logprobs:
                raise BackendCapabilityError(
                    where,
                    f"returns at most {max(tops, default=0)} top_logprobs per token, "
                    f"{request.top_logprobs} were asked. {_FIX_HINT}",
                )
            with self._lock:
                self._probed.add(request.top_logprobs)
            return

    # ------------------------------------------------------ Backend protocol ---

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays:
        """m1's answers as arrays ``(n_images, n_trials, n_detections, k)``.

        Trial ``t`` is sample ``"{purpose}/{t}"``; a skipped sample leaves its
        slots empty (``NO_TOKEN``/NaN). Raises :class:`BudgetExhausted` if
        the budget stops the run.
        """
        ids = [f"{requests.purpose}/{t}" for t in range(requests.n_trials)]
        results = _map_first_alone(
            lambda img: self.detect(self._plate_image(img), ids),
            list(requests.images),
            self.config.concurrency,
        )
        grid = [
            [list(r.samples[sid].outputs) if sid in r.samples else [] for sid in ids]
            for r in results
        ]
        _raise_if_stopped(results)
        n_det = max([1, *(len(o) for row in grid for o in row)])
        k = max([1, *(len(out.candidates) for row in grid for o in row for out in o)])
        shape = (len(grid), requests.n_trials, n_det, k)
        token_ids = np.full(shape, NO_TOKEN, dtype=np.int64)
        conf = np.full(shape, np.nan, dtype=np.float64)
        for i, row in enumerate(grid):
            for t, outs in enumerate(row):
                for d, out in enumerate(outs):
                    for r, cand in enumerate(out.candidates):
                        token_ids[i, t, d, r] = vocabulary.id(cand.token)
                        conf[i, t, d, r] = cand.confidence
        return OutputArrays(vocabulary, token_ids, conf)

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
        """m2's answers, shape ``(len(requests), k)``; trials of one question share a request."""
        groups: dict[tuple[int, str], list[int]] = {}
        for r in range(len(requests)):
            groups.setdefault((int(requests.image_index[r]), requests.label(r)), []).append(r)
        keys = list(groups)

        def run(key: tuple[int, str]) -> BatchResult:
            rows = groups[key]
            ids = list(dict.fromkeys(f"{requests.purpose}/{int(requests.trials[r])}" for r in rows))
            return self.select(self._plate_image(requests.images[key[0]]), key[1], ids)

        results = _map_first_alone(run, keys, self.config.concurrency)
        _raise_if_stopped(results)
        outputs: list[ModuleOutput | None] = [None] * len(requests)
        for key, res in zip(keys, results, strict=True):
            for r in groups[key]:
                sample = res.samples.get(f"{requests.purpose}/{int(requests.trials[r])}")
                outputs[r] = sample.outputs[0] if sample else None
        k = max([1, *(len(o.candidates) for o in outputs if o is not None)])
        token_ids = np.full((len(requests), k), NO_TOKEN, dtype=np.int64)
        conf = np.full((len(requests), k), np.nan, dtype=np.float64)
        for r, out in enumerate(outputs):
            for rank, cand in enumerate(out.candidates if out else ()):
                token_ids[r, rank] = vocabulary.id(cand.token)
                conf[r, rank] = cand.confidence
        return OutputArrays(vocabulary, token_ids, conf)


# ----------------------------------------------------------------- helpers ---


class _NRefused(Exception):
    pass


class _BadBody(Exception):
    def __init__(self, kind: str, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind}: {detail}")


def _decode(text: str) -> dict[str, Any]:
    try:
        body = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _BadBody(
            "malformed_body", f"the body is not JSON ({exc.msg}): {text[:80]!r}"
        ) from None
    if not isinstance(body, dict):
        raise _BadBody("malformed_body", f"the body is not a JSON object: {text[:80]!r}")
    choices = body.get("choices")
    if not isinstance(choices, list) or not choices:
        raise _BadBody("no_choices", f"the answer holds no choices: {text[:120]!r}")
    if not all(isinstance(c, dict) for c in choices):
        raise _BadBody("malformed_body", "a choice is not a JSON object")
    return body


def _content(choice: Mapping[str, Any]) -> list[Any]:
    """The answer's token logprobs; for a refusal, those of its ``refusal`` text."""
    logprobs = choice.get("logprobs")
    if not isinstance(logprobs, dict):
        return []
    for name in ("content", "refusal"):
        tokens = logprobs.get(name)
        if isinstance(tokens, list) and tokens:
            return tokens
    return []


def _is_quota(exc: Any) -> bool:
    """A 429 that means the account is out of credit, not that it asks too fast."""
    return "insufficient_quota" in (getattr(exc, "code", None), getattr(exc, "type", None))


def _refusal(choice: Mapping[str, Any]) -> str | None:
    message = choice.get("message")
    refusal = message.get("refusal") if isinstance(message, dict) else None
    if choice.get("finish_reason") == "content_filter":
        return refusal or "the content filter stopped the answer"
    return refusal if isinstance(refusal, str) and refusal else None


def _text(choice: Mapping[str, Any]) -> str:
    message = choice.get("message")
    content = message.get("content") if isinstance(message, dict) else None
    return content if isinstance(content, str) else ""


def _int(value: Any) -> int:
    return int(value) if isinstance(value, int | float) and math.isfinite(value) else 0


def _error_message(exc: Any) -> str:
    body = getattr(exc, "body", None)
    if isinstance(body, dict):
        err = body.get("error", body)
        if isinstance(err, dict) and err.get("message"):
            param = err.get("param")
            return str(err["message"]) + (f" (param {param})" if param else "")
        if body.get("message"):
            return str(body["message"])
    return str(getattr(exc, "message", exc))


def _retry_after(exc: Any) -> float | None:
    response = getattr(exc, "response", None)
    value = response.headers.get("retry-after") if response is not None else None
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


#: Version of the answer parser that wrote a cache entry (entries before it have none).
PARSER_VERSION = 2
# Before version 2 the decision token of a label was its first token, so an answer
# that opened with a quote or a bracket ('"banana"', '["banana"]', '`banana`',
# '(banana)') was stored with the quote's probability. The cache holds parsed
# candidates, not the logprobs, so such entries cannot be read again: they are
# asked again. Other old entries (plain lines, list markers, bold) parsed the same.
_MISREAD_BEFORE_V2 = re.compile(r"[\"`\[({“‘«]")


def _misread(value: Mapping[str, Any]) -> bool:
    """Whether a cached answer was parsed by an older parser that read it wrong."""
    if value.get("parser", 1) >= PARSER_VERSION:
        return False
    return bool(_MISREAD_BEFORE_V2.search(str(value.get("text", ""))))


def _sample_to_cache(sample: Sample) -> dict[str, Any]:
    return {
        "parser": PARSER_VERSION,
        "outputs": [
            [{"token": c.token, "confidence": c.confidence} for c in o.candidates]
            for o in sample.outputs
        ],
        "text": sample.text,
        "usage": sample.usage,
        "dropped": list(sample.dropped),
        "failure": sample.failure,
    }


def _sample_from_cache(value: Mapping[str, Any], prompt_sha: str) -> Sample:
    from biteask.outputs import Candidate

    outputs = tuple(
        ModuleOutput(tuple(Candidate(c["token"], c["confidence"]) for c in o))
        for o in value["outputs"]
    )
    return Sample(
        outputs,
        str(value.get("text", "")),
        prompt_sha,
        dict(value.get("usage", {})),
        True,
        tuple(value.get("dropped", ())),
        _failure(value.get("failure")),
    )


def _failure(value: Any) -> FailureKind | None:
    if value == "refusal":
        return "refusal"
    return "off_list" if value == "off_list" else None


def _map_first_alone(fn: Callable[[_T], _R], items: list[_T], workers: int) -> list[_R]:
    # The first item runs alone (capability probe, n-refusal), the rest in parallel.
    if not items:
        return []
    first = fn(items[0])
    if len(items) == 1 or workers == 1:
        return [first, *(fn(x) for x in items[1:])]
    with ThreadPoolExecutor(min(workers, len(items) - 1)) as pool:
        return [first, *pool.map(fn, items[1:])]


def _raise_if_stopped(results: Iterable[BatchResult]) -> None:
    for res in results:
        if res.stopped:
            raise BudgetExhausted(res.stopped)
