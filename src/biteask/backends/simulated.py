"""A seeded generative model of a vision-language model's ranked answers.

This is biteask's built-in backend: no network, no key, no GPU. It is a
**simulator**, and every output that comes from it says so. Its model is
documented in ``biteask/data/simulator.toml`` (the profile it loads):

* per food a difficulty (in logits) for m1 and m2, and the foods it is
  confused with (cantaloupe/honeydew, chicken/tofu, fettuccine/linguine, …);
* per dish a clutter term (the test dishes are harder than the calibration dishes);
* a persistent offset per (image, item), so some images fail on every call;
* fresh noise at every call (repeated samples differ);
* a temperature below 1: the model is overconfident.

Knobs: ``difficulty_scale`` multiplies every difficulty and clutter term,
``temperature_scale`` multiplies both temperatures (smaller: more
overconfident), ``seed`` fixes every draw.
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ndtri

from biteask.backends.base import ActionRequests, DetectionRequests
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, PlateImage, read_toml
from biteask.outputs import NO_TOKEN, FloatArray, IntArray, OutputArrays, Vocabulary

#: Candidates per m1 detection before the top-5 cut: the true label, up to
#: three confusables and two distractors.
_MAX_CONFUSABLE = 3
_N_DISTRACTORS = 2
_M1_TOP = 5
#: Logits of the first, second and third confusable: the first takes most of the doubt.
_CONFUSABLE_LOGITS = (0.0, -1.5, -2.5)
#: Work in chunks of this many numbers so memory stays flat at any scale.
_CHUNK_NUMBERS = 4_000_000


@dataclass(frozen=True)
class ModuleProfile:
    """Generative parameters of one simulated module (see the module docstring)."""

    margin: float
    temperature: float
    call_noise: float
    image_noise: float
    rest: float


@dataclass(frozen=True)
class FoodProfile:
    """How hard one food is for m1 and m2, and what it is mistaken for."""

    m1: float = 0.0
    m2: float = 0.0
    confusable: tuple[str, ...] = ()
    wrong_action: str | None = None


@dataclass(frozen=True)
class SimulatorProfile:
    """All parameters of the simulator."""

    m1: ModuleProfile
    m2: ModuleProfile
    clutter: Mapping[str, float]
    foods: Mapping[str, FoodProfile]


def load_simulator_profile(catalog: FoodCatalog, path: Path | None = None) -> SimulatorProfile:
    """Load and check a simulator profile (the built-in one when ``path`` is None)."""
    data, where = read_toml(path, "simulator.toml")
    if data.get("schema") != "biteask.simulator/1":
        raise BiteaskInputError(where, 'expected `schema = "biteask.simulator/1"` at the top')
    modules = {name: _module_profile(data.get(name), f"{where}: [{name}]") for name in ("m1", "m2")}
    clutter = data.get("clutter", {})
    if not isinstance(clutter, dict) or not all(
        isinstance(v, int | float) for v in clutter.values()
    ):
        raise BiteaskInputError(where, "[clutter] must map dish names to numbers")
    foods: dict[str, FoodProfile] = {}
    for label, spec in dict(data.get("foods", {})).items():
        fwhere = f"{where}: [foods.{label}]"
        canonical = catalog.canonical_label(label)
        if canonical is None and path is None:
            # The built-in profile covers the built-in catalog; a smaller
            # catalog (--foods) simply has fewer foods to describe.
            continue
        if canonical is None:
            raise BiteaskInputError(fwhere, f"food {label!r} is not in the food catalog")
        if not isinstance(spec, dict):
            raise BiteaskInputError(fwhere, "must be a table")
        confusable = spec.get("confusable", [])
        if not isinstance(confusable, list) or len(confusable) > _MAX_CONFUSABLE:
            raise BiteaskInputError(
                fwhere, f"`confusable` must list at most {_MAX_CONFUSABLE} foods"
            )
        mapped = []
        for other in confusable:
            other_label = catalog.canonical_label(str(other))
            if other_label is None and path is None:
                continue
            if other_label is None or other_label == canonical:
                raise BiteaskInputError(fwhere, f"confusable {other!r} is not another catalog food")
            mapped.append(other_label)
        wrong = spec.get("wrong_action")
        if wrong is not None and wrong not in catalog.actions:
            raise BiteaskInputError(fwhere, f"`wrong_action` must be one of {catalog.actions}")
        try:
            foods[canonical] = FoodProfile(
                float(spec.get("m1", 0.0)), float(spec.get("m2", 0.0)), tuple(mapped), wrong
            )
        except (TypeError, ValueError):
            raise BiteaskInputError(fwhere, "`m1` and `m2` must be numbers") from None
    return SimulatorProfile(
        modules["m1"], modules["m2"], {str(k): float(v) for k, v in clutter.items()}, foods
    )


def _module_profile(raw: Any, where: str) -> ModuleProfile:
    if not isinstance(raw, dict):
        raise BiteaskInputError(where, "missing table")
    try:
        profile = ModuleProfile(**{k: float(raw[k]) for k in ModuleProfile.__dataclass_fields__})
    except KeyError as exc:
        raise BiteaskInputError(where, f"missing field `{exc.args[0]}`") from None
    except (TypeError, ValueError):
        raise BiteaskInputError(where, "every field must be a number") from None
    if profile.temperature <= 0:
        raise BiteaskInputError(where, "`temperature` must be > 0")
    return profile


def _stable_uniform(seed: int, salt: str, keys: Sequence[str]) -> FloatArray:
    """A uniform number in (0, 1) per key, fixed by (seed, salt, key) alone."""
    out = np.empty(len(keys))
    for i, key in enumerate(keys):
        digest = hashlib.blake2b(f"{seed}|{salt}|{key}".encode(), digest_size=8).digest()
        out[i] = (int.from_bytes(digest, "little") + 0.5) / 2.0**64
    return out


def _stable_normal(seed: int, salt: str, keys: Sequence[str]) -> FloatArray:
    result: FloatArray = ndtri(_stable_uniform(seed, salt, keys))
    return result


def _call_rng(
    seed: int, module: str, purpose: str, keys: Sequence[str], extra: Sequence[IntArray] = ()
) -> np.random.Generator:
    """The generator for one batch of calls: fixed by the seed and what is asked."""
    digest = zlib.crc32("\n".join(keys).encode())
    for array in extra:
        digest = zlib.crc32(np.ascontiguousarray(array, dtype=np.int64).tobytes(), digest)
    return np.random.default_rng(
        [seed, zlib.crc32(module.encode()), zlib.crc32(purpose.encode()), digest]
    )


def _softmax_top(
    logits: FloatArray, rest: FloatArray, temperature: float, keep: int
) -> tuple[IntArray, FloatArray]:
    """Rank candidates by probability: (column order, confidence in %) of the top ``keep``."""
    # Softmax over the shown candidates and the rest mass, without building
    # a concatenated copy (this is the simulator's hot path).
    top = np.maximum(logits.max(axis=-1), rest)
    weights = np.exp((logits - top[..., None]) / temperature)
    rest_weight = np.exp((rest - top) / temperature)
    probs = weights / (weights.sum(axis=-1) + rest_weight)[..., None]
    order = np.argsort(-probs, axis=-1, kind="stable")[..., :keep]
    conf = np.round(np.take_along_axis(probs, order, axis=-1) * 100.0, 2)
    return order, conf


class SimulatedBackend:
    """The built-in simulated VLM (see the module docstring)."""

    name = "simulated"
    simulated = True

    def __init__(
        self,
        catalog: FoodCatalog,
        profile: SimulatorProfile | None = None,
        seed: int = 0,
        difficulty_scale: float = 1.0,
        temperature_scale: float = 1.0,
    ) -> None:
        if difficulty_scale < 0:
            raise ValueError(f"difficulty scale must be >= 0, got {difficulty_scale}")
        if temperature_scale <= 0:
            raise ValueError(f"temperature scale must be > 0, got {temperature_scale}")
        self.catalog = catalog
        self.profile = profile or load_simulator_profile(catalog)
        self.seed = seed
        self.difficulty_scale = difficulty_scale
        self.temperature_scale = temperature_scale
        self.model = (
            f"biteask-simulator/1 (seed {seed}, difficulty x{difficulty_scale:g}, "
            f"temperature x{temperature_scale:g})"
        )
        self._labels = list(catalog.labels)
        self._label_index = {label: i for i, label in enumerate(self._labels)}
        self._candidates = np.array([self._candidate_row(label) for label in self._labels])
        self._difficulty = {
            module: {label: float(getattr(self._food(label), module)) for label in self._labels}
            for module in ("m1", "m2")
        }

    def _food(self, label: str) -> FoodProfile:
        return self.profile.foods.get(label, FoodProfile())

    def _candidate_row(self, label: str) -> list[int]:
        """Catalog indices of [true, confusables…, distractors…] for one food (-1 pads)."""
        food = self._food(label)
        confusable = list(food.confusable)
        others = [x for x in self._labels if x != label and x not in confusable]
        # Fixed per food (not per call), so a ranked list never repeats a label.
        keys = _stable_uniform(0, "distractor", [f"{label}|{x}" for x in others])
        ranked = [others[i] for i in np.argsort(keys, kind="stable")]
        if not food.confusable:
            confusable = ranked[:2]
            ranked = ranked[2:]
        row = [label, *confusable]
        distractors = ranked[:_N_DISTRACTORS]
        # A small catalog may not have enough foods: "" pads an unused column.
        row += [""] * (1 + _MAX_CONFUSABLE - len(row)) + distractors
        row += [""] * (_N_DISTRACTORS - len(distractors))
        return [self._label_index[x] if x else -1 for x in row]

    def _truth_logits(
        self, module: str, images: Sequence[PlateImage], labels: Sequence[str]
    ) -> FloatArray:
        prof = self.profile.m1 if module == "m1" else self.profile.m2
        food_difficulty = self._difficulty[module]
        clutter = self.profile.clutter
        difficulty = np.array(
            [
                food_difficulty[label] + clutter.get(img.dish, 0.0)
                for img, label in zip(images, labels, strict=True)
            ]
        )
        offsets = _stable_normal(
            self.seed,
            module,
            [f"{img.image_id}#{label}" for img, label in zip(images, labels, strict=True)],
        )
        return prof.margin - self.difficulty_scale * difficulty + prof.image_noise * offsets

    # ------------------------------------------------------------------ m1 --

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays:
        """m1: one ranked list per item on the plate, for every image and trial."""
        images = list(requests.images)
        n, trials = len(images), requests.n_trials
        plate = max((len(img.items) for img in images), default=1)
        width = self._candidates.shape[1]
        ids = np.full((n, trials, plate, _M1_TOP), NO_TOKEN, dtype=np.int64)
        conf = np.full((n, trials, plate, _M1_TOP), np.nan)
        if n == 0:
            return OutputArrays(vocabulary, ids, conf)
        vocab_of_catalog = np.array([vocabulary.id(label) for label in self._labels] + [NO_TOKEN])
        # Per (image, plate slot): which food, and its persistent true-label logit.
        slot_label = np.full((n, plate), -1, dtype=np.int64)
        flat_images, flat_labels, flat_pos = [], [], []
        for i, img in enumerate(images):
            for s, item in enumerate(img.items):
                slot_label[i, s] = self._label_index[item.label]
                flat_images.append(img)
                flat_labels.append(item.label)
                flat_pos.append((i, s))
        truth = np.full((n, plate), -np.inf)
        rows, cols = zip(*flat_pos, strict=True)
        truth[list(rows), list(cols)] = self._truth_logits("m1", flat_images, flat_labels)
        cand = np.where(slot_label[..., None] >= 0, self._candidates[np.maximum(slot_label, 0)], -1)
        base = np.full((n, plate, width), -np.inf)
        base[..., 0] = truth
        base[..., 1 : 1 + _MAX_CONFUSABLE] = _CONFUSABLE_LOGITS
        base[..., 1 + _MAX_CONFUSABLE :] = -3.0
        base = np.where(cand >= 0, base, -np.inf)
        prof = self.profile.m1
        temperature = prof.temperature * self.temperature_scale
        rng = _call_rng(self.seed, "m1", requests.purpose, [img.instance_id for img in images])
        step = max(1, _CHUNK_NUMBERS // max(1, trials * plate * (width + 1)))
        for start in range(0, n, step):
            sl = slice(start, min(n, start + step))
            m = sl.stop - sl.start
            noise = rng.standard_normal((m, trials, plate, width + 1)) * prof.call_noise
            # Only the slots that hold an item (plates shrink as a dish is eaten).
            occupied, slots = np.nonzero(slot_label[sl] >= 0)
            picked = noise[occupied, :, slots]  # (n_slots, trials, width + 1)
            logits = base[sl][occupied, slots][:, None, :] + picked[..., :width]
            order, top_conf = _softmax_top(
                logits, prof.rest + picked[..., width], temperature, _M1_TOP
            )
            chosen = np.take_along_axis(
                np.broadcast_to(cand[sl][occupied, slots][:, None, :], logits.shape), order, axis=-1
            )
            live = chosen >= 0
            ids[sl.start + occupied, :, slots] = np.where(live, vocab_of_catalog[chosen], NO_TOKEN)
            conf[sl.start + occupied, :, slots] = np.where(live, top_conf, np.nan)
        return OutputArrays(vocabulary, ids, conf)

    # ------------------------------------------------------------------ m2 --

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
        """m2: the actions, ranked, for each (image, target, food label, trial)."""
        actions = list(self.catalog.actions)
        n_act = len(actions)
        r = len(requests)
        ids = np.full((r, n_act), NO_TOKEN, dtype=np.int64)
        conf = np.full((r, n_act), np.nan)
        if r == 0:
            return OutputArrays(vocabulary, ids, conf)
        action_ids = np.array([vocabulary.id(a) for a in actions])
        images = requests.images
        # One persistent truth logit per distinct (image, target) pair.
        width = max(len(img.items) for img in images)
        pair_key = requests.image_index * width + requests.target_index
        pairs, req_pair = np.unique(pair_key, return_inverse=True)
        pair_images = [images[int(k) // width] for k in pairs]
        pair_targets = [images[int(k) // width].items[int(k) % width].label for k in pairs]
        truth = self._truth_logits("m2", pair_images, pair_targets)
        wrong = np.array([self._wrong_action(label) for label in pair_targets], dtype=np.int64)
        # The action m2 believes in: that of the food label it is told about.
        belief_of_label = np.array(
            [
                actions.index(self.catalog.action_of(token)) if token in self._label_index else -1
                for token in requests.label_vocabulary.tokens
            ],
            dtype=np.int64,
        )
        wrong_req = wrong[req_pair]
        belief = belief_of_label[np.maximum(requests.label_ids, 0)]
        # A label the model cannot place (no food it knows): it falls back to the wrong action.
        belief = np.where((belief < 0) | (requests.label_ids < 0), wrong_req, belief)
        # If the believed action is the food's usual wrong one, the runner-up is the next action.
        runner_up = np.where(wrong_req == belief, (belief + 1) % n_act, wrong_req)
        base = np.full((r, n_act), -2.0)
        base[np.arange(r), runner_up] = 0.0
        base[np.arange(r), belief] = truth[req_pair]
        prof = self.profile.m2
        rng = _call_rng(
            self.seed,
            "m2",
            requests.purpose,
            [img.instance_id for img in images],
            extra=(
                requests.image_index,
                requests.target_index,
                requests.trials,
                np.array([zlib.crc32(t.encode()) for t in requests.label_vocabulary.tokens])[
                    np.maximum(requests.label_ids, 0)
                ],
            ),
        )
        noise = rng.standard_normal((r, n_act + 1)) * prof.call_noise
        order, top_conf = _softmax_top(
            base + noise[:, :n_act],
            prof.rest + noise[:, n_act],
            prof.temperature * self.temperature_scale,
            n_act,
        )
        return OutputArrays(vocabulary, action_ids[order], top_conf)

    def _wrong_action(self, label: str) -> int:
        actions = list(self.catalog.actions)
        wrong = self._food(label).wrong_action
        if wrong is not None:
            return actions.index(wrong)
        return (actions.index(self.catalog.action_of(label)) + 1) % len(actions)
