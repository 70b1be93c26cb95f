"""Tests of the colored-noise family: ou_noise's colored noise against the colorednoise
package (statistics, not values), the stratified bootstrap against scipy's, and the
declared primary endpoint."""

import json
import math

import colorednoise
import numpy as np
import pytest
from scipy import stats as scipy_stats

import plot
from experiments import colored_noise, reproduce
from experiments.conftest import finished_run as finished
from experiments.stats import mean_relative_difference, stratified_bootstrap
from ou_noise import powerlaw_noise


def their_variance(beta, n):
    """The variance of colorednoise.powerlaw_psd_gaussian's samples (fmin 0): it divides by
    the std of the nonzero frequencies with the Nyquist term's variance counted once, so its
    zero-frequency and Nyquist terms add a little (for red noise of 256 steps, about 30%)."""
    f = np.fft.rfftfreq(n)
    f[0] = f[1]
    s2 = f ** -beta
    inner = s2[1:-1].sum() if n % 2 == 0 else s2[1:].sum()
    nyquist = s2[-1] if n % 2 == 0 else 0.0
    return (2 * s2[0] + 4 * inner + 2 * nyquist) / (4 * inner + nyquist)


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0, 2.0])
def test_our_colored_noise_has_the_spectrum_and_variance_of_the_colorednoise_package(beta):
    n, paths = 256, 4000
    ours = powerlaw_noise(beta, (paths, n), rng=0)
    theirs = colorednoise.powerlaw_psd_gaussian(beta, (paths, n), random_state=1)
    # variance: ours 1 exactly, theirs by its own normalisation; each within 3 standard
    # errors (std of a mean of x^2 over about `paths` independent values per frequency)
    se = math.sqrt(2 / paths)
    assert abs((ours ** 2).mean() - 1) < 3 * se
    assert abs((theirs ** 2).mean() / their_variance(beta, n) - 1) < 3 * se
    # spectra: the mean periodograms, each scaled to unit variance, agree at every frequency
    # (each bin a mean of 4,000 chi-square(2)/2 values: std 1.6%, 2.2% for a ratio of two,
    # and the scaling's own error for red noise about 2%; 12% is 4 of those together, over
    # the 127 bins)
    power = [(np.abs(np.fft.rfft(x, axis=-1)) ** 2).mean(0)[1:-1] / (x ** 2).mean()
             for x in (ours, theirs)]
    ratio = power[0] / power[1]
    assert np.abs(ratio - 1).max() < 0.12, ratio
    assert abs(np.median(ratio) - 1) < 0.03  # no offset over the bins


def test_the_stratified_bootstrap_agrees_with_scipys():
    rng = np.random.default_rng(0)
    strata = [rng.normal(100, 20, 10), rng.normal(110, 25, 10), rng.normal(50, 5, 10),
              rng.normal(45, 8, 10)]  # two (base, arm) pairs
    est, low, high = stratified_bootstrap(strata, mean_relative_difference, 20_000, seed=1,
                                          level=0.95)
    means = [s.mean() for s in strata]
    assert est == pytest.approx(((means[1] - means[0]) / means[0]
                                 + (means[3] - means[2]) / means[2]) / 2)
    # scipy resamples each sample on its own too: the same stratified percentile interval
    ref = scipy_stats.bootstrap(strata, lambda *s: mean_relative_difference(
        [np.atleast_2d(x) for x in s]), n_resamples=20_000, method="percentile",
        vectorized=False, random_state=2).confidence_interval
    width = high - low
    assert abs(low - ref.low) < 0.03 * width and abs(high - ref.high) < 0.03 * width
    with pytest.raises(ValueError):
        stratified_bootstrap([np.array([])], mean_relative_difference)
    with pytest.raises(ValueError):
        stratified_bootstrap(strata, mean_relative_difference, level=1.5)


def test_the_primary_endpoint_says_helps_level_or_hurts():
    decl = reproduce.read_json(reproduce.COLORED_NOISE)
    rng = np.random.default_rng(3)
    finals = {}
    for env in decl["envs"]:
        finals[env, "trpo_v2"] = rng.normal(1000, 100, 10)
        finals[env, "cn1_v2"] = finals[env, "trpo_v2"] * 1.5  # +50% on every task
        finals[env, "cn0.5_v2"] = rng.normal(1000, 100, 10)  # no difference
    est, low, _, verdict = colored_noise.primary(finals, decl, "cn1_v2")
    assert est == pytest.approx(0.5) and low > 0.3 and verdict == "helps"
    assert colored_noise.primary(finals, decl, "cn0.5_v2")[3] == "level"
    for env in decl["envs"]:
        finals[env, "cn0.5_v2"] = finals[env, "trpo_v2"] * 0.5
    assert colored_noise.primary(finals, decl, "cn0.5_v2")[3] == "hurts"


def test_the_declaration_states_its_power_and_matches_the_settings():
    with open(reproduce.COLORED_NOISE) as f:
        decl = json.load(f)
    assert decl["primary"]["level"] == 0.975 and decl["seeds"] == list(range(3, 13))
    power = decl["power"]
    assert 0 < power["primary_detectable_gain_at_power_0.8"] < 0.5
    assert set(power["per_task"]) == set(decl["envs"])
    assert all(t["trpo_v2_95ci"][0] > 0 for t in power["per_task"].values())  # normalisable
    assert {s: reproduce.SETTINGS[s] for s in decl["settings"]} == decl["settings"]


def test_the_block_waits_for_every_run_then_gives_the_declared_tests():
    decl = reproduce.read_json(reproduce.COLORED_NOISE)
    rng = np.random.default_rng(0)
    runs = []
    for env in decl["envs"]:
        for k in decl["seeds"]:
            base = 1000 + 100 * rng.standard_normal()
            runs += [finished(env, "trpo_v2", k, base),
                     finished(env, "cn0.5_v2", k, base * (1.5 if env == "Hopper-v5" else 1.0)),
                     finished(env, "cn1_v2", k, 0.5 * base, curve=0.5)]
    waiting = colored_noise.block(runs[1:])
    assert "179 of 180 runs have finished" in waiting[-1]
    assert "| Hopper-v5 | 9 of 10 | 10 of 10 | 10 of 10 |" in waiting
    assert colored_noise.answer(runs[1:])[0].startswith("Not yet answered: 179 of its 180")
    lines = colored_noise.block(runs)
    text = "\n".join(lines)
    # cn0.5: +50% on one task of six, +8.3% on the mean; cn1: -50% everywhere
    assert "| `cn0.5_v2` | +8.3% [" in text and "| `cn1_v2` | -50.0% [" in text
    assert "**hurts**" in text
    rows = [line for line in lines if line.startswith("| Hopper-v5 | `cn0.5_v2`")]
    assert rows and rows[0].split(" | ")[7] == "helps"  # Holm over 12, on the final return
    auc = next(line for line in lines if line.startswith("| Ant-v5 | `cn1_v2`")).split(" | ")
    assert auc[-1].rstrip(" |") == "hurts" and float(auc[8]) < -500  # AUC: its own measure
    said = colored_noise.answer(runs)[0]
    assert said.startswith("beta 0.5 (`cn0.5_v2`) **helps**, +8.3% [")  # a verb, no "No:"
    assert "; beta 1 (`cn1_v2`) **hurts**, -50.0% [" in said and "over the 6 tasks" in said
    trpo = {(r.env, r.seed): r.final for r in runs if r.setting == "trpo_v2"}
    level = [finished(r.env, r.setting, r.seed, trpo[r.env, r.seed])
             if r.setting == "cn0.5_v2" else r for r in runs]  # TRPO's own scores
    said = colored_noise.answer(level)[0]
    assert said.startswith("No: beta 0.5 (`cn0.5_v2`) is **level**, +0.0% [")
    assert "; beta 1 (`cn1_v2`) **hurts**" in said
    assert colored_noise.colour("trpo_ou_v2", ["--ou"]) == "`trpo_ou_v2`"
    lowest = min(plot.t_interval([r.final for r in runs if r.env == env and
                                  r.setting == "trpo_v2"])[1] for env in decl["envs"])
    assert f"well above 0 on every task: the lowest end of its 95% t-interval is {lowest:,.1f}" \
        in text
    # a task where TRPO's mean is not clearly above 0 (51 and -49: no resample's mean is
    # exactly 0): the ratio is said to be ill-defined
    near_zero = [finished(r.env, r.setting, r.seed, 1.0 + (-1) ** r.seed * 50.0)
                 if (r.env, r.setting) == ("Swimmer-v5", "trpo_v2") else r for r in runs]
    assert "TRPO's 95% t-interval reaches 0 on Swimmer-v5: there the ratio is not well " \
        "defined" in "\n".join(colored_noise.block(near_zero))


def test_the_figure_waits_for_every_run_then_draws_a_dot_per_seed(tmp_path, monkeypatch):
    decl = reproduce.read_json(reproduce.COLORED_NOISE)
    runs = [finished(env, arm, k, 100.0 * k + {"trpo_v2": 0, "cn0.5_v2": 1, "cn1_v2": 2}[arm])
            for env in decl["envs"] for arm in ("trpo_v2", "cn0.5_v2", "cn1_v2")
            for k in decl["seeds"]]
    assert not colored_noise.draw_figure(runs[1:], tmp_path / "f.png")
    drawn = []
    monkeypatch.setattr(plot, "save", lambda fig, path: drawn.append(fig))
    assert colored_noise.draw_figure(runs, tmp_path / "f.png")
    ax = drawn[0].axes[0]
    assert ax.get_title() == "Hopper-v5"
    seeds = [line.get_ydata().tolist() for line in ax.lines if line.get_color() == "0.6"]
    assert len(seeds) == len(decl["seeds"])  # a grey line per seed, across the three arms
    assert seeds[0] == [300.0, 301.0, 302.0] and seeds[-1] == [1200.0, 1201.0, 1202.0]
    plot.pyplot().close(drawn[0])


def test_a_declared_family_is_welch_then_holm_over_all_of_it():
    from experiments.stats import welch, welch_holm
    pairs = [([1.0, 2, 3, 4], [5.0, 6, 7, 8]), ([1.0, 2, 3, 4], [1.5, 2, 3, 4.5]),
             ([1.0], [2.0])]  # the last cannot be tested: p = 1 for Holm's count
    tests = welch_holm(pairs)
    p = [welch(a, b)[3] for a, b in pairs[:2]]
    assert tests[0][4] == pytest.approx(3 * p[0]) and tests[0][5] == "helps"
    assert p[0] < p[1] and tests[1][4] == pytest.approx(min(1, max(3 * p[0], 2 * p[1])))
    assert tests[1][5] == "level" and math.isnan(tests[2][4]) and tests[2][5] == "level"
