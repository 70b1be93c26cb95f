"""Statistics over seeds, as pure functions of arrays: Welch's test, Holm's correction, the
area under a curve, and a stratified bootstrap.

``stratified_bootstrap`` is the one bootstrap an aggregate over tasks needs (after Agarwal et
al. 2021, "Deep RL at the edge of the statistical precipice", whose rliable library has the
same design): the seeds of each stratum (a task and an arm) are resampled with replacement,
each stratum on its own, and the statistic is recomputed on every resample; the interval is
the resamples' percentile interval.
"""

import math

import numpy as np
from scipy import stats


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


def welch(a, b):
    """mean(b) - mean(a), its 95% Welch-Satterthwaite t-interval and the two-sided p-value of
    Welch's t-test (scipy.stats.ttest_ind, equal_var=False); NaN where undefined (fewer than
    2 seeds, or no spread at all)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    diff = b.mean() - a.mean() if len(a) and len(b) else math.nan  # no warning on none
    if len(a) < 2 or len(b) < 2 or a.var() + b.var() == 0:
        return diff, math.nan, math.nan, math.nan
    test = stats.ttest_ind(b, a, equal_var=False)
    low, high = test.confidence_interval(0.95)
    return diff, float(low), float(high), float(test.pvalue)


def holm(p_values, family=None):
    """Holm's step-down adjustment of a family of p-values. NaN ones (tests not run) get no
    adjusted value; ``family``, the size of the family planned (default: the tests run),
    counts them as if their p were 1, which keeps the adjustment valid while some are
    missing."""
    p = np.asarray(p_values, dtype=float)
    adjusted, tested = np.full(len(p), math.nan), np.flatnonzero(~np.isnan(p))
    m, running = max(len(tested), family or 0), 0.0
    for rank, i in enumerate(tested[np.argsort(p[tested], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * p[i]))  # monotone in the sorted order
        adjusted[i] = running
    return adjusted



def auc(steps, returns):
    """Area under an evaluation curve over its steps span, divided by the span: the mean
    return over the run (the first return where the curve is one point)."""
    span = steps[-1] - steps[0]
    if span <= 0:
        return returns[0]
    return np.trapezoid(returns, steps) / span


def verdict(diff, p, alpha=0.05):
    """'helps' or 'hurts' where p < alpha (by the sign of the difference), else 'level'."""
    return "level" if not p < alpha else "helps" if diff > 0 else "hurts"


def welch_holm(pairs, alpha=0.05, family=None):
    """A declared family's tests, the one helper of every family: for each (baseline scores,
    setting scores) of ``pairs``, Welch's (diff, low, high, p), then Holm over the whole
    family (``family``: its size where some of its tests cannot run yet, each counting as
    p = 1): a list of (diff, low, high, p, Holm p, verdict at alpha on the Holm p)."""
    tests = [welch(base, arm) for base, arm in pairs]
    adjusted = holm([t[3] for t in tests], family=len(tests) if family is None else family)
    return [(*t, p_holm, verdict(t[0], p_holm, alpha)) for t, p_holm in zip(tests, adjusted)]
