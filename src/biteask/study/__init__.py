"""A study with spread: the protocol over many seeds or bootstrap resamples.

Table II is one seed on 16 test items; over seeds, m1's Rule 1a test SR moves
by about ±0.13, so one run says little. A study runs the whole protocol
(calibration → ε sweep → best ε → test, end to end) once per *seed* and
reports every metric as a mean with intervals:

* **simulator** (``--backend simulated``, the default): seed s is the
  protocol run with ``ProtocolConfig(seed=s)`` and a simulator seeded with
  s — exactly ``biteask reproduce --seed s``. The spread is how much a single
  run moves from seed to seed;
* **replay** (``--backend replay:PATH``): the answers are fixed, so the items
  are resampled instead (a bootstrap). Resample b draws, for every dish of the
  recording (calibration and test), as many plate images as the dish has,
  uniformly with replacement, with ``numpy.random.default_rng([b, 1])``;
  they stay in eating order, and a repeated image is a copy under a new id
  (``image~2``) that the recording answers as the original, so it counts
  twice in the calibration set as in the simulation. The protocol then runs
  with seed b (its substitute draws).

Intervals (every summary in ``study.json``), over the N per-seed values
x_1 … x_N, in seed order:

* ``mean`` — the arithmetic mean; ``std`` — the sample standard deviation
  (ddof = 1; null for N = 1); ``min``, ``max``, ``n``;
* ``ci_low``, ``ci_high`` — the 2.5th and 97.5th percentiles of the x_i
  (``numpy.percentile``, linear interpolation between order statistics).
  With the simulator this is where one run lands 95% of the time; with replay
  it is the percentile bootstrap 95% confidence interval;
* ``mean_ci_low``, ``mean_ci_high`` — a 95% confidence interval of the mean:
  the Student t interval mean ± t_{0.975, N−1} · std / √N (null for N = 1).
  It shrinks as 1/√N; the percentile interval does not.

Paired differences: for every rule, metric, module and split, d_i = x_i(rule)
− x_i(baseline) on the same seed (the same samples with the default shared
sampling), summarised the same way, with ``frac_positive`` /
``frac_negative`` the share of seeds where the rule is above / below.

``study.json`` (schema ``biteask.study/1``)::

    schema, simulated, note, kind ("seeds" | "bootstrap"), backend, model,
    settings {rules, epsilons, max_timesteps, n_batch, workload_profile,
              tie_break, samples, end_to_end, chunk_items, foods, dishes,
              recording, sim_difficulty, sim_temperature, sim_profile[,
              module_rules {"m1=A+m2=B": {m1: A, m2: B}}: with --rule only]},
    selection, intervals {ci, mean_ci, differences},
    seeds {count, ranges: [[first, last], …]}, items {calibration, test},
    modules.<m1|m2>.<rule>.<calibration|test>.<Nq|questions|nMCC|SR> = summary,
    end_to_end.<rule>.<calibration|test>.<Nq|questions|SR> = summary,
      (with --rule, also end_to_end."m1=A+m2=B": each module under its own rule),
    calibration_intervals.<m1|m2>.<top_mean|top_std|second_mean|second_std> = summary,
    best_epsilon.<m>.<rule> = {counts: {"0.05": k, …}, mode, summary},
    differences_vs_baseline = {baseline, modules.<m>.<rule>.<split>.<metric>,
                               end_to_end.<rule>.<split>.<metric>}  (summaries + frac_*)

where a summary is ``{mean, std, ci_low, ci_high, mean_ci_low, mean_ci_high,
min, max, n}`` (floats rounded to 6 decimals). Per module, ``questions`` equals
N_q (one module asks at most once per timestep); end to end, N_q counts
timesteps with a question and ``questions`` every question.

Results do not depend on how the seeds are executed: each seed is computed
on its own and the aggregation runs in seed order, so any executor and any
number of workers write the same bytes.

The study lives in three rooms: :mod:`biteask.study.runs` (the seeds and
their compact metrics), :mod:`biteask.study.summary` (the summaries and
study.json's document) and :mod:`biteask.study.writers` (the files). This
module keeps every public name importable from one place.
"""

from __future__ import annotations

from biteask.study.runs import (
    RESAMPLE_STREAM,
    AliasedBackend,
    SeedMetrics,
    StudyContext,
    StudySpec,
    parse_seeds,
    resample_dishes,
    run_seeds,
    seed_ranges,
)
from biteask.study.summary import (
    BASELINE,
    CALIBRATION_STATISTICS,
    DECIMALS,
    END_TO_END_METRICS,
    MODULE_METRICS,
    STUDY_SCHEMA,
    StudyInfo,
    aggregate,
    differences,
    end_to_end_metric,
    end_to_end_values,
    module_metric,
    module_values,
    summarize,
    summarize_difference,
)
from biteask.study.writers import (
    calibration_csv,
    seeds_csv,
    study_json,
    study_markdown,
    write_study,
)

__all__ = [
    "BASELINE",
    "CALIBRATION_STATISTICS",
    "DECIMALS",
    "END_TO_END_METRICS",
    "MODULE_METRICS",
    "RESAMPLE_STREAM",
    "STUDY_SCHEMA",
    "AliasedBackend",
    "SeedMetrics",
    "StudyContext",
    "StudyInfo",
    "StudySpec",
    "aggregate",
    "calibration_csv",
    "differences",
    "end_to_end_metric",
    "end_to_end_values",
    "module_metric",
    "module_values",
    "parse_seeds",
    "resample_dishes",
    "run_seeds",
    "seed_ranges",
    "seeds_csv",
    "study_json",
    "study_markdown",
    "summarize",
    "summarize_difference",
    "write_study",
]
