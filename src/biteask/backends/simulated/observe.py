"""What a recording (or the simulator) says about each module, per image-item.

:func:`observe` reads, for every image-item and trial of a recording, whether
the module was right, what won when it was wrong, and the log ratio ``ℓ =
log(p_truth / p_best_other)``; :func:`statistics_of` sums that up per food
(accuracy, systematic-error share) and per module (persistence).
:func:`simulated_answers` asks the simulator the same questions on a
recording's image-items, so :mod:`biteask.backends.simulated.fit` can fit a profile and check
it against the same statistics. Confidences below 0.05 % are rounding noise,
so they enter ℓ floored at 0.005 % and are left out of the spread. m2 is read
on the samples where it was told the true label.
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from biteask.backends.base import ActionRequests, DetectionRequests, action_vocabulary
from biteask.backends.base import label_vocabulary as make_label_vocabulary
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import FoodCatalog, FoodItem, PlateImage, split_instance_id
from biteask.outputs import NO_TOKEN
from biteask.record.lines import RecordedCandidate, RecordedSample
from biteask.spec import M1, M2, MODULES, module_named

#: Confidences (in %) below this are rounding noise: floored in ℓ, left out of spreads.
EXACT_FLOOR = 0.05
#: The floor a rounded-away confidence stands for (half the 0.01 rounding step).
ROUNDED_AWAY = 0.005
#: The third confidence (in %) above which its gap to the second is read for the temperature.
GAP_FLOOR = 0.5


@dataclass(frozen=True)
class Trial:
    """One module answer about one image-item.

    ``ell`` is ``log(p_truth / p_best_other)`` (NaN when the truth is not in
    the list); ``exact`` whether both confidences were above the rounding
    floor; ``gap`` is ``log(p2 / p3)`` where both are exact (else NaN).
    """

    correct: bool
    ell: float
    exact: bool
    gap: float
    wrong: str | None
    #: When right: the next two tokens (where the model's doubt goes).
    behind: tuple[str, ...] = ()
    #: ``log(p1 / p2)``, the winner's lead over the runner-up (NaN where p2 is
    #: rounded away); where it is, ``lead_bound`` = ``log(p1 / EXACT_FLOOR)``
    #: is what the lead is known to exceed (a censored lead).
    lead: float = math.nan
    lead_bound: float = math.nan
    #: ``log(p2 / p3)`` where p3 is at least :data:`GAP_FLOOR` (less biased by rounding).
    wide_gap: float = math.nan
    #: The ranked list read (empty where the target's own list is not known).
    ranked: Ranked = ()
    #: m1: the target's own list could not be told from another item's (it was
    #: named as another food on the plate, or two lists were named as it).
    ambiguous: bool = False

    @property
    def runner_up(self) -> str | None:
        """The second token of a right answer."""
        return self.behind[0] if self.behind else None


@dataclass
class ItemObservations:
    """Every trial of one module on one image-item (a plate image and a target food)."""

    module: str
    image_id: str
    dish: str
    food: str
    action: str
    trials: list[Trial] = field(default_factory=list)

    @property
    def n_wrong(self) -> int:
        """Trials with a wrong answer."""
        return sum(not t.correct for t in self.trials)

    @property
    def stuck(self) -> bool:
        """Systematically wrong: wrong in most of its trials."""
        return 2 * self.n_wrong > len(self.trials)

    def median_ell(self) -> float:
        """The median ℓ over trials that list the truth (NaN if none do)."""
        values = [t.ell for t in self.trials if math.isfinite(t.ell)]
        return float(np.median(values)) if values else math.nan


def _log_ratio(a: float, b: float) -> tuple[float, bool]:
    """``log(a / b)`` of two confidences in %, with rounded-away ones floored."""
    exact = a >= EXACT_FLOOR and b >= EXACT_FLOOR
    return math.log(max(a, ROUNDED_AWAY) / max(b, ROUNDED_AWAY)), exact


#: A ranked list as plain (token, confidence in %) pairs, best first.
Ranked = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class Answer:
    """One module answer about one instance, from a recording or from the simulator."""

    module: str
    instance: str
    dish: str
    target: str
    action: str
    plate: frozenset[str]
    purpose: str
    trial: int
    input_label: str | None
    #: m1: one ranked list per food named on the plate; m2: exactly one.
    outputs: tuple[Ranked, ...]


def _gap(ranked: Ranked) -> float:
    if len(ranked) < 3 or ranked[2][1] < EXACT_FLOOR:
        return math.nan
    return math.log(ranked[1][1] / ranked[2][1])


def _lead(confs: Sequence[float]) -> tuple[float, float, float]:
    """(lead, lead bound, wide gap) of one ranked list's confidences (see :class:`Trial`)."""
    if len(confs) < 2 or confs[0] <= 0:
        return math.nan, math.nan, math.nan
    wide = math.nan
    if len(confs) >= 3 and confs[2] >= GAP_FLOOR:
        wide = math.log(confs[1] / confs[2])
    if confs[1] >= EXACT_FLOOR:
        return math.log(confs[0] / confs[1]), math.nan, wide
    return math.nan, math.log(confs[0] / EXACT_FLOOR), wide


def _trial(ranked: Ranked, truth: str) -> Trial:
    """One ranked list read against the true answer."""
    tokens = [token for token, _ in ranked]
    confs = [conf for _, conf in ranked]
    correct = tokens[0] == truth
    if truth in tokens:
        k = tokens.index(truth)
        other = confs[1] if k == 0 and len(confs) > 1 else (confs[0] if k else 0.0)
        ell, exact = _log_ratio(confs[k], other)
    else:
        ell, exact = math.nan, False
    behind = tuple(tokens[1:3]) if correct else ()
    wrong = None if correct else tokens[0]
    return Trial(correct, ell, exact, _gap(ranked), wrong, behind, *_lead(confs), ranked=ranked)


def _m1_trial(detections: Sequence[Ranked], truth: str, plate: frozenset[str]) -> Trial:
    """m1's detections on a plate read against the target food ``truth``.

    The target's list is the one detection named ``truth``; failing that, of
    the detections that name no food on the plate (the target named as
    something else), the one that ranks ``truth`` highest. Where neither
    tells — two detections named ``truth``, or the target named as another
    food on the plate, whose own list looks just the same — the trial is
    ``ambiguous``: right or wrong, with no lead (reading the list that ranks
    ``truth`` highest would often read a neighbour's confident list and make
    the errors look surer than they are).
    """
    if not detections:
        return Trial(False, math.nan, False, math.nan, None)
    own = [ranked for ranked in detections if ranked[0][0] == truth]
    if len(own) == 1:
        return _trial(own[0], truth)
    if own:
        return Trial(True, math.nan, False, math.nan, None, ambiguous=True)
    stray = [ranked for ranked in detections if ranked[0][0] not in plate]
    if stray:
        rank = [max((c for t, c in ranked if t == truth), default=-1.0) for ranked in stray]
        return _trial(stray[int(np.argmax(rank))], truth)
    # Named as a food on the plate: the one named by more detections than it has items.
    tops = [ranked[0][0] for ranked in detections]
    doubled = sorted({t for t in tops if t != truth and tops.count(t) > 1})
    return Trial(False, math.nan, False, math.nan, doubled[0] if doubled else None, ambiguous=True)


def _recorded_answers(samples: Iterable[RecordedSample], catalog: FoodCatalog) -> Iterator[Answer]:
    """A recording's samples about catalog foods, with every spelling made canonical."""
    canonical = functools.lru_cache(maxsize=None)(catalog.canonical_label)

    def ranked(cands: Sequence[RecordedCandidate]) -> Ranked:
        seen: set[str] = set()
        out = []
        for cand in cands:
            token = canonical(cand.token) or cand.token
            if token not in seen:  # two spellings of one food: keep the better-ranked
                seen.add(token)
                out.append((token, cand.confidence))
        return tuple(out)

    for s in samples:
        food = canonical(s.target.label)
        if food is None or s.target.action not in catalog.actions:
            continue
        label = canonical(s.input_label) if s.input_label is not None else None
        yield Answer(
            s.module,
            s.instance,
            s.dish,
            food,
            s.target.action,
            frozenset(canonical(i.label) or i.label for i in s.items),
            s.purpose,
            s.trial,
            label or s.input_label,
            tuple(ranked(cands) for cands in s.outputs if cands),
        )


def observe_answers(answers: Iterable[Answer]) -> dict[str, list[ItemObservations]]:
    """Per module, every image-item with its trials.

    m1: every answer about the instance; m2: the answers told the true label.
    Trials are in (purpose, trial) order, so the result does not depend on
    the order of a recording's lines.
    """
    items: dict[tuple[str, str], ItemObservations] = {}
    ordered = sorted(answers, key=lambda a: (a.module, a.instance, a.purpose, a.trial))
    for a in ordered:
        module = module_named(a.module)
        truth = module.truth(FoodItem(a.target, a.action))
        if module.per_item:
            trial = _m1_trial(a.outputs, truth, a.plate)
        elif a.input_label == a.target and a.outputs:  # told the true label
            trial = _trial(a.outputs[0], truth)
        else:
            continue
        key = (a.module, a.instance)
        if key not in items:
            image_id = split_instance_id(a.instance)[0]
            items[key] = ItemObservations(a.module, image_id, a.dish, a.target, a.action)
        items[key].trials.append(trial)
    out: dict[str, list[ItemObservations]] = {m.name: [] for m in MODULES}
    for (name, _), obs in sorted(items.items()):
        out[name].append(obs)
    return out


def observe(
    samples: Iterable[RecordedSample], catalog: FoodCatalog
) -> dict[str, list[ItemObservations]]:
    """Per module, every image-item of a recording (targets in the catalog) with its trials."""
    return observe_answers(_recorded_answers(samples, catalog))


# ------------------------------------------------------------------ statistics --


@dataclass(frozen=True)
class ModuleStatistics:
    """What a recording (or a simulation) says about one module, in numbers a reader can check.

    ``persistence`` is P(another call is wrong | one call is wrong) on the
    same image-item: 1 when every failure repeats, near the error rate when
    failures are one-off.
    """

    accuracy: Mapping[str, float]
    items: Mapping[str, int]
    stuck_share: Mapping[str, float]
    persistence: float
    overall_accuracy: float


def statistics_of(observations: Sequence[ItemObservations]) -> ModuleStatistics:
    """Per-food accuracy, image-items and systematic-error share; persistence."""
    by_food: dict[str, list[ItemObservations]] = defaultdict(list)
    for obs in observations:
        by_food[obs.food].append(obs)
    accuracy, items, stuck = {}, {}, {}
    for food, group in sorted(by_food.items()):
        trials = [t for o in group for t in o.trials]
        accuracy[food] = sum(t.correct for t in trials) / len(trials)
        items[food] = len(group)
        stuck[food] = sum(o.stuck for o in group) / len(group)
    # Over ordered pairs of distinct trials of one item whose first is wrong:
    # how often the second is wrong too.
    both = sum(o.n_wrong * (o.n_wrong - 1) for o in observations)
    first = sum(o.n_wrong * (len(o.trials) - 1) for o in observations)
    all_trials = [t for o in observations for t in o.trials]
    overall = sum(t.correct for t in all_trials) / len(all_trials) if all_trials else math.nan
    return ModuleStatistics(accuracy, items, stuck, both / first if first else math.nan, overall)


def recording_images(samples: Iterable[RecordedSample], catalog: FoodCatalog) -> list[PlateImage]:
    """The recording's instances as plate images (catalog foods only), in first-seen order."""
    seen: dict[str, PlateImage] = {}
    for s in samples:
        target = catalog.canonical_label(s.target.label)
        if s.instance in seen or target is None or s.target.action not in catalog.actions:
            continue
        items: list[FoodItem] = []
        for item in s.items:
            label = catalog.canonical_label(item.label)
            if label is not None and label not in [i.label for i in items]:
                items.append(FoodItem(label, catalog.action_of(label)))
        # The target keeps its recorded action (a dish may override the catalog's).
        chosen = FoodItem(target, s.target.action)
        items = [chosen if i.label == target else i for i in items]
        image_id = split_instance_id(s.instance)[0]
        seen[s.instance] = PlateImage(
            image_id, s.dish, s.split, tuple(items), chosen, None, s.image.sha256
        )
    return list(seen.values())


def simulated_answers(
    backend: SimulatedBackend, images: Sequence[PlateImage], n_trials: int
) -> list[Answer]:
    """``n_trials`` m1 answers per image, and m2's told the true label, as :class:`Answer`."""
    catalog = backend.catalog
    labels, actions = make_label_vocabulary(catalog), action_vocabulary(catalog)
    detected = backend.detect_foods(DetectionRequests(images, "simulation", n_trials), labels)
    n = len(images)
    truth = np.array([labels.id(img.target.label) for img in images], dtype=np.int64)
    requests = ActionRequests(
        images,
        np.repeat(np.arange(n), n_trials),
        np.array([img.items.index(img.target) for img in images], dtype=np.int64).repeat(n_trials),
        truth.repeat(n_trials),
        np.tile(np.arange(n_trials), n),
        labels,
        "simulation",
    )
    chosen = backend.select_actions(requests, actions)

    def ranked(ids: list[int], confs: list[float], tokens: list[str]) -> Ranked:
        return tuple((tokens[i], c) for i, c in zip(ids, confs, strict=True) if i != NO_TOKEN)

    m1_ids, m1_conf = detected.token_ids.tolist(), detected.confidences.tolist()
    m2_ids, m2_conf = chosen.token_ids.tolist(), chosen.confidences.tolist()
    out = []
    for i, image in enumerate(images):
        plate = frozenset(image.labels)
        for t in range(n_trials):
            lists = tuple(
                ranked(ids, confs, labels.tokens)
                for ids, confs in zip(m1_ids[i][t], m1_conf[i][t], strict=True)
                if ids[0] != NO_TOKEN
            )
            out.append(_answer(image, M1.name, t, plate, None, lists))
        for t in range(n_trials):
            r = i * n_trials + t
            lists = (ranked(m2_ids[r], m2_conf[r], actions.tokens),)
            out.append(_answer(image, M2.name, t, plate, image.target.label, lists))
    return out


def _answer(
    image: PlateImage,
    module: str,
    trial: int,
    plate: frozenset[str],
    input_label: str | None,
    outputs: tuple[Ranked, ...],
) -> Answer:
    return Answer(
        module,
        image.instance_id,
        image.dish,
        image.target.label,
        image.target.action,
        plate,
        "simulation",
        trial,
        input_label,
        outputs,
    )


def simulate_recording(
    backend: SimulatedBackend, images: Sequence[PlateImage], n_trials: int
) -> list[RecordedSample]:
    """``n_trials`` m1 answers per image and m2 answers told the true label, as recording lines.

    Enough to fit a profile to (not to replay the protocol, which also needs
    m2 on m1's labels and the calibration samples).
    """
    by_instance = {image.instance_id: image for image in images}
    samples = []
    for a in simulated_answers(backend, images, n_trials):
        image = by_instance[a.instance]
        samples.append(
            RecordedSample.model_validate(
                {
                    "schema": "biteask.recording/1",
                    "instance": a.instance,
                    "dish": a.dish,
                    "split": image.split,
                    "image": {"path": None, "sha256": image.sha256 or image.image_id},
                    "items": [{"label": i.label, "action": i.action} for i in image.items],
                    "target": {"label": a.target, "action": a.action},
                    "module": a.module,
                    "purpose": a.purpose,
                    "trial": a.trial,
                    "input_label": a.input_label,
                    "backend": backend.name,
                    "model": backend.model,
                    "outputs": [
                        [{"token": token, "confidence": conf} for token, conf in ranked]
                        for ranked in a.outputs
                    ],
                }
            )
        )
    return samples
