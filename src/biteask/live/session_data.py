"""What a live session is made of: its settings, its bites, and model answers as the log keeps them.

A *bite* is one plate image and the food item the robot points at on it.
Where the plate comes from decides what the truth is:

* **Dishes** (the simulated backend; the built-in dishes or ``--dishes``): a
  meal is one dish, eaten one item per plate image, as the offline protocol
  eats it. The dish says what is on the plate and which item each image's
  bite is, so the truth is known; m1's answer for the bite is the detection
  that names the target, else a substitute by the paper's rule
  (Section II-A), drawn with a generator seeded by the session's seed, the
  bite and the timestep.
* **A folder of plate images** (``--images DIR``, a model backend): one bite
  per image, in file-name order. Nothing says what is on the plate: the
  robot's bite is m1's first detection, and the truth is what the person
  says (or, for a module not asked, what the robot's attempt showed).
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from biteask.backends.base import Answer
from biteask.errors import BiteaskInputError
from biteask.foods import FoodItem, PlateImage
from biteask.operating.controller import DEFAULT_GAMMA
from biteask.outputs import Candidate, ModuleOutput
from biteask.spec import Module

#: Where the outcome of an attempt comes from: the robot's report, or the person.
OutcomeSource = Literal["robot", "person"]
#: The first bytes of the image formats a plate image may have.
IMAGE_MAGIC: tuple[bytes, ...] = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"GIF8", b"BM")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".gif", ".bmp", ".webp")


@dataclass(frozen=True)
class SessionSettings:
    """How a session decides: a rule (and ε) per module, N_batch, T, the person's profile.

    ``outcome`` says who tells whether a bite was got: the robot's report
    (default) or the person ("Did I get it?"). ``confirm_next`` asks the
    person to say when to go on, after each bite and before each retry (the
    web page sets it; its own auto-continue setting may answer for the
    person). ``alpha`` is the conformal rules' α. ``memory`` remembers the
    person's answers for the meal, and ``memory_file`` (an SQLite file) across
    meals (see :mod:`biteask.live.memory`). ``auto_continue`` stays False
    (WCAG 2.2.1): the session never moves on by itself after telling the
    person something. ``rules`` names the rule of a module after m2 (pairs
    of module and rule, from ``--rule MODULE=NAME``); a module it does not
    name takes ``rule_m2``. ``targets`` (from ``--target-sr``) steers the rule
    of each named scope (a module, or ``end_to_end``) online, by ``operating``
    (``adaptive``, the only method live) with step ``gamma``
    (:mod:`biteask.live.operating`). ``question_budget`` caps the questions
    the rules ask in a meal: once spent, a rule that would ask acts instead.
    """

    rule_m1: str = "rule_2"
    rule_m2: str = "rule_2"
    epsilon_m1: float | None = 0.4
    epsilon_m2: float | None = 0.4
    n_batch: int = 10
    max_timesteps: int = 5
    profile: str = "mobility_limited"
    outcome: OutcomeSource = "robot"
    seed: int = 0
    auto_continue: bool = False
    confirm_next: bool = False
    alpha: float = 0.1
    memory: bool = False
    memory_file: str | None = None
    rules: tuple[tuple[str, str], ...] = ()
    targets: tuple[tuple[str, float], ...] = ()
    operating: str = "adaptive"
    gamma: float = DEFAULT_GAMMA
    #: Questions of a rule's own a meal may ask (``--question-budget``; None: no cap).
    question_budget: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The settings as the log's meta keeps them (no ``rules`` when none is named, so a
        meal without ``--rule`` keeps the meta it always had; no ``targets``, ``operating``
        nor ``gamma`` without ``--target-sr``)."""
        data = asdict(self)
        if not self.rules:
            del data["rules"]
        if not self.targets:
            for name in ("targets", "operating", "gamma"):
                del data[name]
        if self.question_budget is None:
            del data["question_budget"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SessionSettings:
        """Settings back from the log's meta."""
        rules = tuple((str(m), str(r)) for m, r in data.get("rules", ()))
        targets = tuple((str(s), float(t)) for s, t in data.get("targets", ()))
        return cls(**{**data, "rules": rules, "targets": targets})

    def rule_of(self, module: str, first: bool) -> tuple[str, str]:
        """The rule named for ``module`` and the option that named it: ``--rule-m1`` for
        the first module, ``--rule MODULE=`` where ``rules`` names it, else ``--rule-m2``."""
        if first:
            return self.rule_m1, "--rule-m1"
        named = dict(self.rules)
        if module in named:
            return named[module], f"--rule {module}"
        return self.rule_m2, "--rule-m2"

    def check(self) -> SessionSettings:
        """Self, or a :class:`BiteaskInputError` naming the option that is out of range."""
        if self.n_batch < 1:
            raise BiteaskInputError("--n-batch", f"must be >= 1, got {self.n_batch}")
        if self.max_timesteps < 1:
            raise BiteaskInputError("--max-timesteps", f"must be >= 1, got {self.max_timesteps}")
        if self.outcome not in ("robot", "person"):
            raise BiteaskInputError("--outcome", f"must be robot or person, got {self.outcome!r}")
        if not (isinstance(self.alpha, int | float) and 0.0 < self.alpha < 1.0):
            raise BiteaskInputError("--alpha", f"must be in (0, 1), got {self.alpha!r}")
        if self.auto_continue:
            raise BiteaskInputError("--auto-continue", "auto-continue is not available yet")
        if self.operating != "adaptive":
            raise BiteaskInputError(
                "--operating",
                f"{self.operating} does not run live: its fixed choice is made offline, by "
                "biteask reproduce/study --target-sr ... --operating ltt; "
                "a live meal runs adaptive",
            )
        if not (isinstance(self.gamma, int | float) and self.gamma > 0.0):
            raise BiteaskInputError("--gamma", f"must be > 0, got {self.gamma!r}")
        for scope, target in self.targets:
            if not 0.0 < target < 1.0:
                raise BiteaskInputError(
                    "--target-sr", f"{scope}'s target must be in (0, 1), got {target!r}"
                )
        return self


@dataclass(frozen=True)
class Bite:
    """One bite: a plate image, and whether its items and target are known (a dish) or not."""

    image: PlateImage
    truth_known: bool

    @property
    def target_label(self) -> str | None:
        """The true label of the bite's item, when the dish says it."""
        return self.image.target.label if self.truth_known else None


def later_truths(bite: Bite, modules: Sequence[Module]) -> dict[str, dict[str, str | None]]:
    """The truth of each module after m2 (a dish says it), as the image event keeps it.

    Nothing for the paper's m1 and m2 (their truths are the target and its action).
    """
    later = modules[2:]
    if not later:
        return {}
    target = bite.image.target
    return {"truths": {m.name: m.truth(target) if bite.truth_known else None for m in later}}


def dish_bites(images: Sequence[PlateImage]) -> tuple[Bite, ...]:
    """The bites of a dish: one per plate image, the truth known."""
    return tuple(Bite(image, True) for image in images)


def check_image(path: Path, where: str) -> bytes:
    """The bytes of the plate image at ``path``; a clear error if missing or not an image."""
    if not path.is_file():
        raise BiteaskInputError(where, f"no image file {path}")
    data = path.read_bytes()
    webp = data[:4] == b"RIFF" and data[8:12] == b"WEBP"
    if not (webp or any(data.startswith(magic) for magic in IMAGE_MAGIC)):
        raise BiteaskInputError(
            where, f"{path.name} is not an image (expected PNG, JPEG, GIF, BMP or WebP)"
        )
    return data


def folder_bites(folder: Path) -> tuple[Bite, ...]:
    """One bite per plate image of ``folder``, in file-name order (the truth unknown)."""
    if not folder.is_dir():
        raise BiteaskInputError("--images", f"{folder} is not a folder")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise BiteaskInputError("--images", f"{folder} holds no plate image ({IMAGE_SUFFIXES})")
    bites = []
    for path in paths:
        data = check_image(path, f"--images {path.name}")
        bites.append(unknown_bite(path.stem, folder.name, path, hashlib.sha256(data).hexdigest()))
    return tuple(bites)


def unknown_bite(image_id: str, dish: str, path: Path, sha256: str) -> Bite:
    """A bite on a plate image whose foods nobody has said (a folder image, a camera frame)."""
    # The item is unknown until the person says it; "unknown" stands for it in queries.
    unknown = FoodItem("unknown", "unknown")
    image = PlateImage(
        image_id=image_id,
        dish=dish,
        split="test",
        items=(unknown,),
        target=unknown,
        path=path,
        sha256=sha256,
    )
    return Bite(image, False)


# ------------------------------------------------- model answers in the log ---


def encode_answers(answers: Sequence[Answer]) -> list[dict[str, Any]]:
    """Answers as JSON: per trial, each output as ``[[token, confidence], …]``."""
    return [
        {
            "outputs": [[[c.token, c.confidence] for c in o.candidates] for o in a.outputs],
            "problem": a.problem,
        }
        for a in answers
    ]


def decode_answers(data: Sequence[dict[str, Any]]) -> list[Answer]:
    """Answers back from :func:`encode_answers`."""
    return [
        Answer(
            tuple(
                ModuleOutput(tuple(Candidate(str(t), float(c)) for t, c in output))
                for output in trial["outputs"]
            ),
            problem=trial.get("problem"),
        )
        for trial in data
    ]


def pick_detection(
    detections: Sequence[ModuleOutput],
    plate: Sequence[str],
    target: str | None,
    rng: np.random.Generator,
) -> int | None:
    """Which of m1's detections answers for the bite's item (None: m1 named nothing).

    With the truth known: the detection naming the target, else a uniform
    draw among the detections naming nothing on the plate, else among all
    (the substitute rule of Section II-A). Without it: the first detection.

    >>> from biteask.outputs import Candidate as C
    >>> d = [ModuleOutput((C("kiwi", 90.0),)), ModuleOutput((C("banana", 80.0),))]
    >>> pick_detection(d, ["banana"], "banana", np.random.default_rng(0))
    1
    """
    if not detections:
        return None
    if target is None:
        return 0
    for index, detection in enumerate(detections):
        if detection.top.token == target:
            return index
    unmatched = [i for i, d in enumerate(detections) if d.top.token not in plate]
    pool = unmatched or list(range(len(detections)))
    return pool[int(rng.integers(len(pool)))]


def majority_token(outputs: Sequence[ModuleOutput]) -> str:
    """The most frequent top token (ties to the one that came first), as Rules 1b and 2 answer.

    >>> from biteask.outputs import Candidate as C
    >>> majority_token([ModuleOutput((C(t, 50.0),)) for t in ("a", "b", "b", "a")])
    'a'
    """
    tops = [o.top.token for o in outputs]
    counts = Counter(tops)
    best = max(counts.values())
    return next(token for token in tops if counts[token] == best)
