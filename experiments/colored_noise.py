"""The pre-declared colored-noise family (experiments/colored_noise.json): does correlated
policy noise, 1/f^beta in time (--policy-noise-beta), help TRPO on six locomotion tasks?

Its primary endpoint, one per beta, is the mean over the tasks of the relative difference in
final eval return, (mean with the noise - mean of TRPO) / mean of TRPO, with a stratified
bootstrap interval at 97.5% (Bonferroni over the two betas). Its secondary tests are per task:
Welch's t-test, Holm over the 12 comparisons, on the final eval return and on the AUC.

The power section of the declaration is computed here, before any run of the family, from
the committed runs at v2 on the same tasks (seeds 3-7):

    python experiments/colored_noise.py              # prints the power section
    python experiments/colored_noise.py --write      # writes it into the declaration, once
    python experiments/colored_noise.py --figure figures/colored_noise_final.png  # once done

Its report is experiments/report.py --docs's blocks colored_noise (docs/study.md) and
colored_noise_answer (README.md), from this file's block and answer.
"""

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = ROOT
import plot
from experiments import reproduce
from experiments.stats import (
    auc,
    mean_relative_difference,
    stratified_bootstrap,
    welch_holm,
)
from experiments.tables import fmt_ci, fmt_interval, fmt_p, progress_table, table

DECLARATION = os.path.join(ROOT, "experiments", "colored_noise.json")
SOURCE = ("trpo_v2", "trpo_ou_v2", "start_p0.25_v2")  # committed v2 runs of suite_ou, seeds 3-7


def primary(finals, decl, setting):
    """(estimate, low, high, verdict) of the primary endpoint for ``setting`` ('cn1_v2'),
    from {(env, setting): final scores}."""
    base = decl["baseline"] + reproduce.V2
    strata = [s for env in decl["envs"] for s in (finals[env, base], finals[env, setting])]
    boot = decl["primary"]
    est, low, high = stratified_bootstrap(strata, mean_relative_difference, boot["resamples"],
                                          boot["bootstrap_seed"], boot["level"])
    return est, low, high, "helps" if low > 0 else "hurts" if high < 0 else "level"


def family_scores(runs, decl):
    """({(env, setting): {"final": scores, "auc": scores}} of the family's finished runs, in
    seed order, and whether every declared run has finished)."""
    finished = reproduce.finished_as_declared(runs)
    arms = [decl["baseline"] + reproduce.V2, *(s + reproduce.V2 for s in decl["settings"])]
    scores = {}
    for env in decl["envs"]:
        for arm in arms:
            rs = sorted(plot.pick(finished, {(env, arm): decl["seeds"]}), key=lambda r: r.seed)
            scores[env, arm] = {
                "final": np.array([r.final for r in rs]),
                "auc": np.array([auc(r.eval_steps, r.eval_return) for r in rs])}
    return scores, all(len(v["final"]) == len(decl["seeds"]) for v in scores.values())


def family_tests(scores, decl):
    """The declared tests on complete scores: {setting: primary (estimate, low, high,
    verdict)}, and per measure ('final', 'auc') one row per (env, setting): (env, setting,
    diff, low, high, p, Holm p, verdict), Holm over the family of each measure."""
    base = decl["baseline"] + reproduce.V2
    arms = [s + reproduce.V2 for s in decl["settings"]]
    finals = {cell: v["final"] for cell, v in scores.items()}
    primaries = {arm: primary(finals, decl, arm) for arm in arms}
    pairs = [(env, arm) for env in decl["envs"] for arm in arms]
    secondary = {measure: [(env, arm, *t) for (env, arm), t in zip(pairs, welch_holm(
        [(scores[env, base][measure], scores[env, arm][measure]) for env, arm in pairs],
        decl["alpha"]))] for measure in ("final", "auc")}
    return primaries, secondary


def block(runs, path=None):
    """docs/study.md's block: the runs finished per cell until all are in, then the primary
    endpoint per setting and the per-task table of the secondary tests."""
    decl = reproduce.read_declaration(path or DECLARATION)
    scores, complete = family_scores(runs, decl)
    base, n = decl["baseline"] + reproduce.V2, len(decl["seeds"])
    arms = [s + reproduce.V2 for s in decl["settings"]]
    power = decl["power"]["primary_detectable_gain_at_power_0.8"]
    named = ", ".join(f"`{s}{reproduce.V2}` (`{' '.join(flags)}`)"
                      for s, flags in decl["settings"].items())
    declared = (f"Declared in experiments/colored_noise.json before its first run: at the v2 "
                f"defaults, on seeds {plot.seeds_text(decl['seeds'])}, {named} against TRPO. "
                f"Primary: the mean over the {len(decl['envs'])} tasks of the relative "
                f"difference in final eval return, with a {decl['primary']['level']:.1%} "
                f"stratified bootstrap interval ({decl['primary']['resamples']:,} resamples); "
                f"its power: a gain of {power:.0%} on every task is detected 80% of the time. "
                f"Secondary: Welch per task, Holm over the {len(decl['envs']) * len(arms)} "
                "comparisons, on the final eval return and on the AUC.")
    lines = [declared, ""]
    if not complete:
        done = sum(len(v["final"]) for v in scores.values())
        finals = {cell: v["final"] for cell, v in scores.items()}
        return lines + progress_table(decl["envs"], (base, *arms), finals, n) + [
            "", (f"{done} of {len(scores) * n} runs have finished; the tests are reported "
                 "once every run has.")]
    primaries, secondary = family_tests(scores, decl)
    lines += table(["setting", "mean relative difference in final eval return [97.5% CI]",
                    "verdict"],
                   [[f"`{arm}`", fmt_interval(est, low, high, "+.1%"), f"**{verdict}**"]
                    for arm, (est, low, high, verdict) in primaries.items()]) + [""]
    lows = {env: plot.t_interval(scores[env, base]["final"])[1] for env in decl["envs"]}
    failing, lowest = [env for env, low in lows.items() if not low > 0], min(lows, key=lows.get)
    lines += [("Each task's difference is divided by TRPO's mean there, " + (
        f"which is well above 0 on every task: the lowest end of its 95% t-interval is "
        f"{lows[lowest]:,.1f}, on {lowest}." if not failing else
        f"but TRPO's 95% t-interval reaches 0 on {', '.join(failing)}: there the ratio is "
        "not well defined, and the primary endpoint is to be read with that in mind.")), ""]
    rows = []
    for (env, arm, diff, low, high, p, p_holm, verdict), auc_row in zip(
            secondary["final"], secondary["auc"]):
        rows.append([env, f"`{arm}`", fmt_ci(scores[env, base]["final"]),
                     fmt_ci(scores[env, arm]["final"]),
                     fmt_interval(diff, low, high),
                     fmt_p(p), fmt_p(p_holm), verdict,
                     f"{auc_row[2]:+.0f}", fmt_p(auc_row[6]), auc_row[7]])
    return lines + table(["env", "setting", "TRPO (v2): final eval [95% t-CI]",
                          "setting: final eval [95% t-CI]",
                          "setting - TRPO [Welch 95% CI]", "p (Welch)", "p (Holm)", "verdict",
                          "AUC: setting - TRPO", "AUC p (Holm)", "AUC verdict"], rows)


def colour(arm, flags):
    """An arm as the README names it: "beta 0.5 (`cn0.5_v2`)", or its name alone."""
    if "--policy-noise-beta" not in flags[:-1]:
        return f"`{arm}`"
    return f"beta {float(flags[flags.index('--policy-noise-beta') + 1]):g} (`{arm}`)"


def answer(runs, path=None):
    """The README's sentence: not yet (runs finished), or each setting's primary verdict."""
    decl = reproduce.read_declaration(path or DECLARATION)
    scores, complete = family_scores(runs, decl)
    if not complete:
        done = sum(len(v["final"]) for v in scores.values())
        return [(f"Not yet answered: {done} of its {len(scores) * len(decl['seeds'])} runs "
                 "have finished (the committed TRPO seeds 3-7 among them); the test waits "
                 "for all of them.")]
    primaries, _ = family_tests(scores, decl)
    named = {s + reproduce.V2: colour(s + reproduce.V2, flags)
             for s, flags in decl["settings"].items()}
    verdicts = "; ".join(f"{named[arm]} {'is ' if verdict == 'level' else ''}**{verdict}**, "
                         f"{fmt_interval(est, low, high, '+.1%')}"
                         for arm, (est, low, high, verdict) in primaries.items())
    none_helps = all(verdict != "helps" for *_, verdict in primaries.values())
    return [("No: " if none_helps else "") + verdicts + (
        f" (the mean over the {len(decl['envs'])} tasks of the relative difference from TRPO "
        f"in final eval return, with its {decl['primary']['level']:.1%} stratified bootstrap "
        "interval).")]


def draw_figure(runs, path, decl_path=None):
    """The per-seed strip of final eval returns, once every run has finished: a panel per
    task, TRPO and each beta side by side, a dot per seed (a line joins a seed's three) and
    the mean with its 95% t-interval. Returns whether it was drawn."""
    decl = reproduce.read_declaration(decl_path or DECLARATION)
    scores, complete = family_scores(runs, decl)
    if not complete:
        return False
    from experiments.figures import seed_strip
    plt = plot.pyplot()
    arms = [decl["baseline"] + reproduce.V2, *(s + reproduce.V2 for s in decl["settings"])]
    colours = dict(zip(arms, ("tab:blue", "tab:green", "tab:pink")))
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), squeeze=False)
    for ax, env in zip(axes.flat, decl["envs"]):
        columns = [list(zip(decl["seeds"], scores[env, arm]["final"])) for arm in arms]
        seed_strip(ax, env, columns, arms, [colours[a] for a in arms])
    fig.suptitle("Colored policy noise at the v2 defaults: final eval return per seed (a line "
                 "per seed), mean and 95% t-interval")
    plot.save(fig, path)
    return True


def committed_scores(results, envs):
    """{env: {setting: final eval scores}} of the finished committed runs of SOURCE."""
    runs = [r for r in plot.load_runs(results) if not r.in_progress]
    return {env: {s: np.array([r.final for r in runs
                               if r.env == env and r.setting == s]) for s in SOURCE}
            for env in envs}


def simulated_power(means, sds, n, gains, level, studies=1000, resamples=1000, seed=0):
    """Power of the primary endpoint (its interval above 0) for each relative gain g in
    ``gains``, the same on every task: normal scores, TRPO's mean m and the noise's m (1 + g)
    on each task, sd its pooled sd, n seeds per arm; ``studies`` simulated studies, each with
    its own ``resamples`` stratified bootstrap resamples (common random numbers across g)."""
    rng = np.random.default_rng(seed)
    tasks = len(means)
    z = rng.standard_normal((2, tasks, studies, n))
    idx = rng.integers(0, n, (2, tasks, studies, resamples, n))
    power = []
    for g in gains:
        ratios = np.zeros((studies, resamples))
        for t, (m, sd) in enumerate(zip(means, sds)):
            base, arm = m + sd * z[0, t], m * (1 + g) + sd * z[1, t]
            b = np.take_along_axis(base[:, None, :], idx[0, t], axis=-1).mean(-1)
            a = np.take_along_axis(arm[:, None, :], idx[1, t], axis=-1).mean(-1)
            ratios += (a - b) / b / tasks
        low = np.quantile(ratios, (1 - level) / 2, axis=1)
        power.append(float((low > 0).mean()))
    return power


def power_section(decl, results):
    from experiments.power import detectable
    scores = committed_scores(results, decl["envs"])
    n, family, alpha = len(decl["seeds"]), 2 * len(decl["envs"]), decl["alpha"]
    per_task, means, sds = {}, [], []
    for env in decl["envs"]:
        groups = scores[env]
        if any(len(v) < 2 for v in groups.values()):
            raise ValueError(f"fewer than 2 finished runs of one of {', '.join(SOURCE)} on {env}")
        dof = sum(len(v) - 1 for v in groups.values())
        sd = float(np.sqrt(sum(((v - v.mean()) ** 2).sum() for v in groups.values()) / dof))
        mean = float(groups["trpo_v2"].mean())
        _, low, high = plot.t_interval(groups["trpo_v2"])
        means.append(mean)
        sds.append(sd)
        d_holm, d_raw = detectable(sd, n, alpha / family), detectable(sd, n, alpha)
        per_task[env] = {
            "trpo_v2_mean": round(mean, 1), "trpo_v2_95ci": [round(low, 1), round(high, 1)],
            "trpo_v2_std": round(float(groups["trpo_v2"].std(ddof=1)), 1),
            "pooled_std": round(sd, 1), "pooled_dof": dof,
            "detectable_at_power_0.8_holm_first_step": round(d_holm, 1),
            "detectable_relative_holm_first_step": round(d_holm / mean, 3),
            "detectable_at_power_0.8_alpha_0.05": round(d_raw, 1),
            "detectable_relative_alpha_0.05": round(d_raw / mean, 3)}
    level = decl["primary"]["level"]
    gains = [round(g, 3) for g in np.arange(0.0, 0.305, 0.01)]
    power = simulated_power(means, sds, n, gains, level)
    above = [g for g, p in zip(gains, power) if p >= 0.8]
    return {
        "method": ("per task, the seed-to-seed std pooled over the committed v2 runs of "
                   f"{', '.join(SOURCE)} on seeds 3-7 (results/<env>/<setting>); the primary "
                   "endpoint's power by simulation: normal scores with TRPO's committed mean "
                   "and the pooled std, the noise's mean (1 + g) times TRPO's on every task, "
                   f"{n} seeds per arm, 1,000 simulated studies of 1,000 stratified bootstrap "
                   f"resamples each, its {level:.1%} interval above 0; per task, Welch's test "
                   "by the noncentral t (df 2n - 2), at Holm's first step (alpha / 12) and at "
                   "alpha 0.05 unadjusted"),
        "per_task": per_task,
        "primary_power_by_gain": dict(zip(map(str, gains), power)),
        "primary_detectable_gain_at_power_0.8": above[0] if above else None,
        "primary_false_positive_rate": (
            f"{power[0]:.3f} at g = 0 (the interval above 0 with no gain), against the "
            f"{(1 - level) / 2:.2%} of an exact interval: a percentile bootstrap of 10 seeds "
            "a stratum is narrower than it should be; the same holds for 'hurts'"),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=os.path.join(ROOT, "results"))
    p.add_argument("--write", action="store_true", help="store it in the declaration")
    p.add_argument("--figure", metavar="PNG", help="draw the per-seed strip of final returns "
                   "into PNG (figures/colored_noise_final.png), once every run has finished")
    p.error = lambda message: sys.exit(f"colored_noise.py: error: {message}")  # one line
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        p.error(f"--results {reproduce.shown(args.results)} is not a folder")
    if args.figure:
        if not draw_figure(plot.load_runs(args.results), args.figure):
            p.error(f"not every run of the family has finished under "
                    f"{reproduce.shown(args.results)}: {args.figure} not drawn")
        return
    from experiments.power import state_power
    state_power(p, DECLARATION, reproduce.read_declaration(DECLARATION),
                lambda: power_section(reproduce.read_declaration(DECLARATION), args.results),
                args.write, reproduce.shown(args.results))

if __name__ == "__main__":
    reproduce.run_script(main, "colored_noise.py")
