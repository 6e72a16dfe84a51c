"""A seeded generative model of a vision-language model's ranked answers.

This is biteask's built-in backend: no network, no key, no GPU. It is a
**simulator**, and every output that comes from it says so. Its model is
documented in ``biteask/data/simulator.toml`` (the profile it loads).

Real models fail *systematically*: GPT-4V, on FLAIR's plates, called mashed
potatoes "push" 64 times out of 82, and every m2 failure in the paper is
wrong at all five timesteps. So the simulator draws, once per (image, item)
and module, a persistent latent

    u = margin − difficulty_scale · (difficulty(food) + clutter(dish)) + image_noise · z

with ``z ~ N(0, 1)`` fixed by (seed, module, image, item). Then

* ``u ≥ 0`` — the model reads the item right: the true answer has logit
  ``u`` (hard items are right with less confidence); for m1 the food's
  confusables have 0, −1.5, −2.5 and two distractors −3, for m2 the food's
  ``wrong_action`` 0 and any other action −2; the rest of the vocabulary
  has ``rest``;
* ``u < 0`` — a **systematic error**: one wrong answer wins on every call
  for this image and item — for m1 a wrong label drawn once per image-item
  with odds ``exp`` of its ordinary logit (so mostly the first confusable),
  for m2 the food's ``wrong_action`` whatever label it is told — with its
  own logit
  ``error_margin · exp(error_noise · z′)`` (``z′ ~ N(0, 1)`` again fixed per
  image-item: log-normal, so the error always leads, by ``error_margin`` at
  the median); the true answer is its runner-up at logit 0.

Every call adds fresh Gaussian noise (``call_noise``) to every logit, so
items near the threshold flip between calls (the mild, one-off failures).
Probabilities are ``softmax(logits / temperature)``: against the fixed
logits of the runners-up, the temperature sets how much of the doubt goes
beyond the second candidate. Confidences are ``round(100 · p, 2)``, top 5
for m1 and every action for m2.

A later module of a longer pipeline (m3, told m2's action; see
:mod:`biteask.formats.modules`) follows m2's model with its own answer space:
told its upstream's true answer it believes the item's truth, told anything
else it believes the wrong answer (the one after the truth in its space),
which is also what a systematic error of it names. Its parameters come from
its module file's ``[modules.simulator]`` table, else
:data:`DEFAULT_MODULE_PROFILE`; every food is equally hard for it.

So ``P(systematic error) = Φ((difficulty_scale · (difficulty + clutter) −
margin) / image_noise)`` per image-item, and whether an image-item fails is
decided once, not per call.

Knobs: ``difficulty_scale`` multiplies every difficulty and clutter term,
``temperature_scale`` multiplies both temperatures (smaller: more
overconfident), ``seed`` fixes every draw. Every number must be finite;
a bad one is a :class:`~biteask.errors.BiteaskInputError` naming its field.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

from biteask.backends.base import ActionRequests, Answer, DetectionRequests, Query
from biteask.backends.simulated.draws import (
    PersistentState,
    call_rng,
    m1_wrong_column,
    softmax_top,
    stable_normal,
    stable_uniform,
)
from biteask.backends.simulated.profile import (
    MAX_CONFUSABLE,
    SIMULATOR_SCHEMA,
    FoodProfile,
    ModuleProfile,
    SimulatorProfile,
    finite_number,
    load_simulator_profile,
    profile_label,
)
from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, FoodItem, PlateImage, instance_id
from biteask.outputs import NO_TOKEN, FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.spec import M1, M2, MODULES, Module, module_named

__all__ = [
    "CONFUSABLE_LOGITS",
    "DEFAULT_MODULE_PROFILE",
    "DISTRACTOR_LOGIT",
    "MAX_CONFUSABLE",
    "OTHER_ACTION_LOGIT",
    "SIMULATOR_SCHEMA",
    "FoodProfile",
    "ModuleProfile",
    "PersistentState",
    "SimulatedBackend",
    "SimulatorProfile",
    "finite_number",
    "load_simulator_profile",
]

_N_DISTRACTORS = 2
_M1_TOP = 5
#: Logits of the first, second and third confusable: the first takes most of the doubt.
CONFUSABLE_LOGITS = (0.0, -1.5, -2.5)
#: Logit of a distractor label (m1) and of an action m2 has no reason to pick.
DISTRACTOR_LOGIT = -3.0
OTHER_ACTION_LOGIT = -2.0
#: The parameters of a module neither the profile nor its module file describes
#: (a later module such as m3): a systematic error for Φ(−1.5) ≈ 7 % of the
#: image-items, right answers at temperature 1 with mild call noise.
DEFAULT_MODULE_PROFILE = ModuleProfile(
    margin=1.5,
    temperature=1.0,
    call_noise=0.5,
    image_noise=1.0,
    rest=-4.0,
    error_margin=1.0,
    error_noise=0.3,
    error_gain=0.5,
)
#: Work in chunks of this many numbers so memory stays flat at any scale.
_CHUNK_NUMBERS = 4_000_000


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
        difficulty_scale = finite_number(difficulty_scale, "simulator", "difficulty_scale")
        temperature_scale = finite_number(temperature_scale, "simulator", "temperature_scale")
        if difficulty_scale < 0:
            raise BiteaskInputError(
                "simulator", f"`difficulty_scale` must be >= 0, got {difficulty_scale}"
            )
        if temperature_scale <= 0:
            raise BiteaskInputError(
                "simulator", f"`temperature_scale` must be > 0, got {temperature_scale}"
            )
        self.catalog = catalog
        self.profile = profile or load_simulator_profile(catalog)
        self.seed = seed
        self.difficulty_scale = difficulty_scale
        self.temperature_scale = temperature_scale
        self.model = (
            f"biteask-simulator/{self.profile.schema.rsplit('/', 1)[-1]} "
            f"(seed {seed}, difficulty x{difficulty_scale:g}, "
            f"temperature x{temperature_scale:g}; profile {profile_label(self.profile)})"
        )
        self._labels = list(catalog.labels)
        self._label_index = {label: i for i, label in enumerate(self._labels)}
        self._candidates = np.array([self._candidate_row(label) for label in self._labels])
        self._difficulty = {
            module.name: {label: self._food(label).difficulty(module) for label in self._labels}
            for module in MODULES
        }

    def ask(self, query: Query) -> list[Answer]:
        """One answer per trial of ``query``: the fast path on this one query.

        The draws depend on the seed and on what is asked together, so an
        answer here equals the fast path's answer to the same query asked
        alone, not to it asked among other instances.
        """
        n_trials = max(query.trials, default=-1) + 1
        if query.module.per_item:
            labels = Vocabulary(list(self.catalog.labels))
            found = self.detect_foods(
                DetectionRequests([query.image], query.purpose, n_trials), labels
            )
            return [
                Answer(
                    tuple(
                        o
                        for o in (found.output((0, t, d)) for d in range(found.token_ids.shape[2]))
                        if o.candidates
                    )
                )
                for t in query.trials
            ]
        labels = Vocabulary([query.upstream or ""])
        module, rows = query.module, len(query.trials)
        requests = ActionRequests(
            [query.image],
            np.zeros(rows, dtype=np.int64),
            np.full(rows, query.image.items.index(query.image.target), dtype=np.int64),
            np.zeros(rows, dtype=np.int64),
            np.array(query.trials, dtype=np.int64),
            labels,
            query.purpose,
            module,
        )
        chosen = self.select_actions(requests, Vocabulary(list(module.space(self.catalog))))
        return [Answer((chosen.output(r),)) for r in range(rows)]

    def _food(self, label: str) -> FoodProfile:
        return self.profile.foods.get(label, FoodProfile())

    def _candidate_row(self, label: str) -> list[int]:
        """Catalog indices of [true, confusables…, distractors…] for one food (-1 pads)."""
        food = self._food(label)
        confusable = list(food.confusable)
        others = [x for x in self._labels if x != label and x not in confusable]
        # Fixed per food (not per call), so a ranked list never repeats a label.
        keys = stable_uniform(0, "distractor", [f"{label}|{x}" for x in others])
        ranked = [others[i] for i in np.argsort(keys, kind="stable")]
        if not food.confusable:
            confusable = ranked[:2]
            ranked = ranked[2:]
        row = [label, *confusable]
        distractors = ranked[:_N_DISTRACTORS]
        # A small catalog may not have enough foods: "" pads an unused column.
        row += [""] * (1 + MAX_CONFUSABLE - len(row)) + distractors
        row += [""] * (_N_DISTRACTORS - len(distractors))
        return [self._label_index[x] if x else -1 for x in row]

    def persistent_state(
        self, module: Module | str, images: Sequence[PlateImage], labels: Sequence[str]
    ) -> PersistentState:
        """The per-(image, item) draws of ``module`` for each ``(images[i], labels[i])``."""
        spec = module_named(module)
        name, prof = spec.name, self.module_profile(spec)
        # A module the profile does not name finds every food equally hard (0).
        food_difficulty = self._difficulty.get(name, {})
        clutter = self.profile.clutter.get(name, {})
        difficulty = np.array(
            [
                food_difficulty.get(label, 0.0) + clutter.get(img.dish, 0.0)
                for img, label in zip(images, labels, strict=True)
            ]
        )
        keys = [instance_id(img.image_id, label) for img, label in zip(images, labels, strict=True)]
        # Three independent draws per image-item, each fixed by (seed, salt, key):
        # the latent, the error's own confidence, and which wrong label m1 picks.
        offsets = stable_normal(self.seed, name, keys)
        u = prof.margin - self.difficulty_scale * difficulty + prof.image_noise * offsets
        # The lead grows with how far u is past the boundary (error_gain), so with
        # error_margin = 0 the confidence is continuous in u: an error just past
        # 0 is as unsure as a right answer just before it. The log-normal
        # factor keeps the lead positive (a systematic error always leads).
        error_logit = (prof.error_margin + prof.error_gain * np.maximum(-u, 0.0)) * np.exp(
            prof.error_noise * stable_normal(self.seed, f"{name}|error", keys)
        )
        pick = stable_uniform(self.seed, f"{name}|pick", keys)
        return PersistentState(u, u < 0, error_logit, pick)

    # ------------------------------------------------------------------ m1 --

    def detect_foods(self, requests: DetectionRequests, vocabulary: Vocabulary) -> OutputArrays:
        """m1: one ranked list per item on the plate, for every image and trial."""
        images = list(requests.images)
        n, trials = len(images), requests.n_trials
        plate = max((len(img.items) for img in images), default=1)
        ids = np.full((n, trials, plate, _M1_TOP), NO_TOKEN, dtype=np.int64)
        conf = np.full((n, trials, plate, _M1_TOP), np.nan)
        if n == 0:
            return OutputArrays(vocabulary, ids, conf)
        vocab_of_catalog = np.array([vocabulary.id(label) for label in self._labels] + [NO_TOKEN])
        slot_label, cand, base = self._m1_logits(images, plate)
        prof = self.profile.m1
        temperature = prof.temperature * self.temperature_scale
        rng = call_rng(self.seed, M1.name, requests.purpose, [img.instance_id for img in images])
        width = self._candidates.shape[1]
        step = max(1, _CHUNK_NUMBERS // max(1, trials * plate * (width + 1)))
        for start in range(0, n, step):
            sl = slice(start, min(n, start + step))
            m = sl.stop - sl.start
            noise = rng.standard_normal((m, trials, plate, width + 1)) * prof.call_noise
            # Only the slots that hold an item (plates shrink as a dish is eaten).
            occupied, slots = np.nonzero(slot_label[sl] >= 0)
            picked = noise[occupied, :, slots]  # (n_slots, trials, width + 1)
            logits = base[sl][occupied, slots][:, None, :] + picked[..., :width]
            order, top_conf = softmax_top(
                logits, prof.rest + picked[..., width], temperature, _M1_TOP
            )
            chosen = np.take_along_axis(
                np.broadcast_to(cand[sl][occupied, slots][:, None, :], logits.shape), order, axis=-1
            )
            shown = chosen >= 0
            ids[sl.start + occupied, :, slots] = np.where(shown, vocab_of_catalog[chosen], NO_TOKEN)
            conf[sl.start + occupied, :, slots] = np.where(shown, top_conf, np.nan)
        return OutputArrays(vocabulary, ids, conf)

    def _m1_logits(
        self, images: Sequence[PlateImage], plate: int
    ) -> tuple[IntArray, IntArray, FloatArray]:
        """Per (image, plate slot): the food's catalog index (-1: empty), its candidates
        (catalog indices, -1 pads) and their logits before the call noise."""
        n, width = len(images), self._candidates.shape[1]
        slot_label = np.full((n, plate), -1, dtype=np.int64)
        flat_images, flat_labels, flat_pos = [], [], []
        for i, img in enumerate(images):
            for s, item in enumerate(img.items):
                slot_label[i, s] = self._label_index[item.label]
                flat_images.append(img)
                flat_labels.append(item.label)
                flat_pos.append((i, s))
        rows, cols = (np.array(x, dtype=np.int64) for x in zip(*flat_pos, strict=True))
        state = self.persistent_state(M1, flat_images, flat_labels)
        cand = np.where(slot_label[..., None] >= 0, self._candidates[np.maximum(slot_label, 0)], -1)
        ordinary = np.array(
            [0.0, *CONFUSABLE_LOGITS] + [DISTRACTOR_LOGIT] * _N_DISTRACTORS, dtype=np.float64
        )
        base = np.full((n, plate, width), -np.inf)
        base[rows, cols] = ordinary
        base[rows, cols, 0] = state.u + self.profile.m1.right_margin
        # A systematic error: a wrong label takes the error logit. Under /3 the
        # truth takes that label's ordinary logit (at u = 0 both sides of the
        # boundary hold the same logits); under /2 the truth is runner-up at 0.
        wrong_col, can_err = m1_wrong_column(cand[rows, cols] >= 0, ordinary, state)
        err_rows, err_cols = rows[can_err], cols[can_err]
        truth_logit = ordinary[wrong_col[can_err]] if self.profile.swaps_truth else 0.0
        base[err_rows, err_cols, 0] = truth_logit
        base[err_rows, err_cols, wrong_col[can_err]] = state.error_logit[can_err]
        return slot_label, cand, np.where(cand >= 0, base, -np.inf)

    # ------------------------------------------- m2 and every later module --

    def select_actions(self, requests: ActionRequests, vocabulary: Vocabulary) -> OutputArrays:
        """m2 (or ``requests.module``): its answers, ranked, per (image, target, told, trial)."""
        module = requests.module
        space = module.space(self.catalog)
        n_act, r = len(space), len(requests)
        if r == 0:
            ids = np.full((r, n_act), NO_TOKEN, dtype=np.int64)
            return OutputArrays(vocabulary, ids, np.full((r, n_act), np.nan))
        action_ids = np.array([vocabulary.id(a) for a in space])
        base = self._told_logits(requests, n_act)
        prof = self.module_profile(module)
        # The call's draws depend on everything asked, the label told included.
        told = np.array([zlib.crc32(t.encode()) for t in requests.label_vocabulary.tokens])
        rng = call_rng(
            self.seed,
            module.name,
            requests.purpose,
            [img.instance_id for img in requests.images],
            extra=(
                requests.image_index,
                requests.target_index,
                requests.trials,
                told[np.maximum(requests.label_ids, 0)],
            ),
        )
        noise = rng.standard_normal((r, n_act + 1)) * prof.call_noise
        order, top_conf = softmax_top(
            base + noise[:, :n_act],
            prof.rest + noise[:, n_act],
            prof.temperature * self.temperature_scale,
            n_act,
        )
        return OutputArrays(vocabulary, action_ids[order], top_conf)

    def module_profile(self, module: Module) -> ModuleProfile:
        """The parameters of ``module``: the profile's (m1, m2), the module file's, or the default.

        A module the profile does not name takes the ``[modules.simulator]``
        table of its module file, else :data:`DEFAULT_MODULE_PROFILE`.
        """
        if module is M1 or module is M2:
            return self.profile.module(module)
        if module.simulator is not None:
            return ModuleProfile(**module.simulator)
        return DEFAULT_MODULE_PROFILE

    def _told_logits(self, requests: ActionRequests, n_act: int) -> FloatArray:
        """Per request, the logit of every answer before the call noise."""
        r, images = len(requests), requests.images
        # One set of persistent draws per distinct (image, target) pair.
        width = max(len(img.items) for img in images)
        pair_key = requests.image_index * width + requests.target_index
        pairs, req_pair = np.unique(pair_key, return_inverse=True)
        pair_images = [images[int(k) // width] for k in pairs]
        pair_items = [images[int(k) // width].items[int(k) % width] for k in pairs]
        state = self.persistent_state(
            requests.module, pair_images, [item.label for item in pair_items]
        )
        if requests.module is M2:
            wrong, belief = self._m2_beliefs(requests, pair_items, req_pair)
        else:
            wrong, belief = self._later_beliefs(requests, pair_items, req_pair)
        wrong_req = wrong[req_pair]
        stuck = state.stuck[req_pair]
        # Ordinary: the believed answer leads with u, the wrong answer is runner-up.
        # Systematic error (whatever it is told): the wrong answer leads with the
        # error logit, and the believed answer (or the next one) is runner-up.
        winner = np.where(stuck, wrong_req, belief)
        runner_up = np.where(stuck, belief, wrong_req)
        runner_up = np.where(runner_up == winner, (winner + 1) % n_act, runner_up)
        right = state.u[req_pair] + self.module_profile(requests.module).right_margin
        lead = np.where(stuck, state.error_logit[req_pair], right)
        base = np.full((r, n_act), OTHER_ACTION_LOGIT)
        base[np.arange(r), runner_up] = 0.0
        base[np.arange(r), winner] = lead
        return base

    def _m2_beliefs(
        self, requests: ActionRequests, pair_items: Sequence[FoodItem], req_pair: IntArray
    ) -> tuple[IntArray, IntArray]:
        """m2: per pair its food's wrong action; per request the action of the label it is told."""
        actions = list(self.catalog.actions)
        wrong = np.array([self._wrong_action(item.label) for item in pair_items], dtype=np.int64)
        # The action m2 believes in: that of the food label it is told about.
        belief_of_label = np.array(
            [
                actions.index(self.catalog.action_of(token)) if token in self._label_index else -1
                for token in requests.label_vocabulary.tokens
            ],
            dtype=np.int64,
        )
        belief = belief_of_label[np.maximum(requests.label_ids, 0)]
        # A label the model cannot place (no food it knows): it falls back to the wrong action.
        belief = np.where((belief < 0) | (requests.label_ids < 0), wrong[req_pair], belief)
        return wrong, belief

    def _later_beliefs(
        self, requests: ActionRequests, pair_items: Sequence[FoodItem], req_pair: IntArray
    ) -> tuple[IntArray, IntArray]:
        """A later module (m3): it believes the item's truth when told its upstream's truth.

        Told anything else (its upstream erred), it believes the wrong answer,
        which is the answer after the truth in its answer space.
        """
        module, upstream = requests.module, requests.module.upstream
        assert upstream is not None  # ActionRequests refuses a module told nothing
        space = list(module.space(self.catalog))
        truth = np.array([space.index(module.truth(item)) for item in pair_items], dtype=np.int64)
        wrong = (truth + 1) % len(space)
        told_right = np.array(
            [
                requests.label_vocabulary.id(upstream.truth(item))
                if upstream.truth(item) in requests.label_vocabulary.tokens
                else NO_TOKEN
                for item in pair_items
            ],
            dtype=np.int64,
        )[req_pair]
        right = (requests.label_ids == told_right) & (requests.label_ids >= 0)
        return wrong, np.where(right, truth[req_pair], wrong[req_pair])

    def _wrong_action(self, label: str) -> int:
        actions = list(self.catalog.actions)
        wrong = self._food(label).wrong_action
        if wrong is not None:
            return actions.index(wrong)
        return (actions.index(self.catalog.action_of(label)) + 1) % len(actions)
