"""Statistics over seeds, as pure functions of arrays (numpy only).

``stratified_bootstrap`` is the one bootstrap an aggregate over tasks needs (after Agarwal et
al. 2021, "Deep RL at the edge of the statistical precipice", whose rliable library has the
same design): the seeds of each stratum (a task and an arm) are resampled with replacement,
each stratum on its own, and the statistic is recomputed on every resample; the interval is
the resamples' percentile interval.
"""

import numpy as np


def stratified_bootstrap(strata, statistic, resamples=10_000, seed=0, level=0.95):
    """(estimate, low, high): ``statistic(strata)`` on the data, and the percentile interval at
    ``level`` of it over ``resamples`` stratified resamples.

    strata: a list of 1-D arrays (each stratum's scores, one per seed).
    statistic: maps a list of arrays shaped (r, n_i), r resamples of each stratum, to r
      values; it is called once on the data (r = 1) and in chunks on the resamples.
    seed: of the resampling's generator, numpy.random.default_rng(seed)."""
    strata = [np.asarray(s, dtype=float) for s in strata]
    if not strata or any(s.ndim != 1 or len(s) < 1 for s in strata):
        raise ValueError("stratified_bootstrap needs a list of non-empty 1-D arrays")
    if not (isinstance(resamples, int) and resamples >= 1 and 0 < level < 1):
        raise ValueError(f"stratified_bootstrap needs resamples >= 1 and level in (0, 1), got "
                         f"{resamples} and {level}")
    rng = np.random.default_rng(seed)
    estimate = float(np.asarray(statistic([s[None, :] for s in strata]))[0])
    values = []
    for start in range(0, resamples, 1000):  # chunks: memory stays small for many seeds
        r = min(1000, resamples - start)
        values.append(np.asarray(statistic([s[rng.integers(0, len(s), (r, len(s)))]
                                            for s in strata])))
    values = np.concatenate(values)
    low, high = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return estimate, float(low), float(high)


def mean_relative_difference(pairs):
    """The statistic of a list [base_1, arm_1, base_2, arm_2, ...] of (r, n) arrays, one pair
    per task: the mean over tasks of (mean(arm) - mean(base)) / mean(base), per resample."""
    if len(pairs) % 2:
        raise ValueError("mean_relative_difference needs (base, arm) pairs")
    ratios = [(arm.mean(-1) - base.mean(-1)) / base.mean(-1)
              for base, arm in zip(pairs[::2], pairs[1::2])]
    return np.mean(ratios, axis=0)
