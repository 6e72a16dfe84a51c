"""Dev-only cross-check: q̂ and the prediction sets against MAPIE 1.x (LAC score, prefit).

MAPIE's ``SplitConformalClassifier(conformity_score="lac", prefit=True)``
scores a calibration point 1 − p(true class) and takes the
⌈(n+1)(1−α)⌉-th smallest score, as issue 10 defines q̂; its set holds every
class with 1 − p ≤ q̂. Here it wraps precomputed probabilities (the model's
confidences / 100 over the answer space, 0 for a label that is no
candidate, and one extra "rest" class holding what the confidences leave of
1, since MAPIE wants rows that sum to 1; the rest is never the truth and is
left out of the comparison), and must give the same q̂ and the same sets as
:class:`biteask.rules.Conformal` on random ranked answers.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.calibration import ModuleCalibration
from biteask.outputs import FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.rules import Conformal, TimestepFeatures

pytest.importorskip("mapie")
from mapie.classification import SplitConformalClassifier  # type: ignore[import-untyped]
from sklearn.base import BaseEstimator, ClassifierMixin  # type: ignore[import-untyped]

N_LABELS = 6
K = 3


class Precomputed(ClassifierMixin, BaseEstimator):  # type: ignore[misc]
    """A "classifier" whose input is its own probability matrix."""

    def fit(self, x: FloatArray, y: FloatArray) -> Precomputed:
        self.classes_ = np.arange(N_LABELS + 1)
        return self

    def predict_proba(self, x: FloatArray) -> FloatArray:
        return np.asarray(x, dtype=np.float64)

    def predict(self, x: FloatArray) -> IntArray:
        result: IntArray = np.argmax(x, axis=1)
        return result


def ranked_answers(rng: np.random.Generator, n: int) -> tuple[IntArray, FloatArray]:
    """``n`` answers of K distinct labels with descending confidences summing to ≤ 100."""
    ids = np.array([rng.choice(N_LABELS, size=K, replace=False) for _ in range(n)])
    raw = rng.dirichlet(np.ones(K + 1), size=n)[:, :K] * 100.0
    confidences = np.round(-np.sort(-raw, axis=1), 2)
    return ids, confidences


def probabilities(ids: IntArray, confidences: FloatArray) -> FloatArray:
    """The answers as a probability matrix over the answer space, plus the rest."""
    out = np.zeros((len(ids), N_LABELS + 1))
    np.put_along_axis(out, ids, confidences / 100.0, axis=1)
    out[:, N_LABELS] = 1.0 - out[:, :N_LABELS].sum(axis=1)
    return out


# The "rest" class is never a truth, which MAPIE warns about.
@pytest.mark.filterwarnings("ignore:WARNING. your conformalization dataset")
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.2, 0.3])
def test_q_hat_and_sets_match_mapie(seed: int, alpha: float) -> None:
    rng = np.random.default_rng(seed)
    n_cal, n_test = 200, 300
    cal_ids, cal_conf = ranked_answers(rng, n_cal)
    # The truth is a candidate 90% of the time, else another label (score 1): at
    # α = 0.05 q̂ is then 1 (every label), at larger α below 1.
    truth = np.where(
        rng.random(n_cal) < 0.9, cal_ids[np.arange(n_cal), rng.integers(0, K, n_cal)], -1
    )
    truth = np.where(truth < 0, (cal_ids[:, 0] + 1 + rng.integers(0, 2, n_cal)) % N_LABELS, truth)
    vocabulary = Vocabulary([f"label{j}" for j in range(N_LABELS)])
    data = ModuleCalibration.from_arrays(
        [f"i{r}" for r in range(n_cal)],
        OutputArrays(vocabulary, cal_ids, cal_conf),
        [vocabulary.token(int(t)) for t in truth],
        cal_ids[:, 0] == truth,
    )
    rule = Conformal(alpha).fit(data)

    mapie = SplitConformalClassifier(
        estimator=Precomputed().fit(np.zeros((1, N_LABELS + 1)), np.zeros(1)),
        confidence_level=1.0 - alpha,
        conformity_score="lac",
        prefit=True,
    )
    mapie.conformalize(probabilities(cal_ids, cal_conf), truth)
    # The calibration scores are 1 − p(truth), as ours.
    assert np.ravel(mapie.conformity_scores) == pytest.approx(data.truth_scores)

    test_ids, test_conf = ranked_answers(rng, n_test)
    _, sets = mapie.predict_set(probabilities(test_ids, test_conf))
    # MAPIE computes q̂ when it predicts (a private attribute: there is no public one).
    score = mapie._mapie_classifier.conformity_score_function_
    mapie_q_hat = float(np.ravel(score.quantiles_)[0])
    assert rule.q_hat(alpha)[()] == pytest.approx(mapie_q_hat, abs=1e-9)
    mapie_sizes = sets[:, :N_LABELS, 0].sum(axis=1)
    zeros = np.zeros(n_test)
    features = TimestepFeatures(
        test_conf[:, 0],
        zeros,
        zeros,
        zeros,
        zeros,
        zeros,
        test_ids[:, 0],
        test_ids[:, 0],
        candidates=test_conf,
    )
    verdicts = rule.decide_many(features, np.full(n_test, 0.2))
    # For q̂ < 1 the set is the candidates with score ≤ q̂ (a label that is no
    # candidate has score 1 > q̂); for q̂ = 1 it is every label, in both.
    assert verdicts.quantities["set_size"].tolist() == mapie_sizes.astype(float).tolist()
    in_set = np.take_along_axis(sets[:, :, 0], test_ids, axis=1)
    ours = (1.0 - test_conf / 100.0) <= rule.q_hat(alpha) + 1e-9
    assert (in_set == ours).all()
    assert (verdicts.queried == (mapie_sizes != 1)).all()
