"""The pre-declared learning check of --workers (experiments/workers_check.json): does TRPO
with two collecting processes learn as it does with one, in distribution?

Per env (Walker2d-v5, Hopper-v5), Welch's t-test of the final eval returns of --workers 2
against the committed one-process TRPO at v2 on the same seeds, Holm over the two envs. Its
power section is computed here, before the check's runs, from those committed runs:

    python experiments/workers_check.py            # prints the power section
    python experiments/workers_check.py --write    # writes it into the declaration, once
    python experiments/reproduce.py --groups workers-check --jobs 1   # its 10 runs

Its report is experiments/report.py --docs's block workers_check (docs/performance.md).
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
from experiments.stats import welch_holm
from experiments.tables import fmt_ci, fmt_interval, fmt_p, progress_table, table

DECLARATION = os.path.join(ROOT, "experiments", "workers_check.json")


def arms(decl):
    return [decl["baseline"] + reproduce.V2, *(s + reproduce.V2 for s in decl["settings"])]


def check_scores(runs, decl):
    """({(env, arm): final scores in seed order} of the finished runs on the declared seeds,
    and whether every declared run has finished)."""
    finished = reproduce.finished_as_declared(runs)
    scores = {(env, arm): np.array([r.final for r in sorted(
        plot.pick(finished, {(env, arm): decl["seeds"]}), key=lambda r: r.seed)])
        for env in decl["envs"] for arm in arms(decl)}
    return scores, all(len(v) == len(decl["seeds"]) for v in scores.values())


def power_section(decl, results):
    """Per env, from TRPO's committed runs on the declared seeds: their mean and std, and the
    smallest difference Welch's test detects with power 0.8 (noncentral t, df 2n - 2) at
    Holm's first step (alpha / 2) and at alpha."""
    from experiments.power import detectable
    base, n, alpha = arms(decl)[0], len(decl["seeds"]), decl["alpha"]
    scores, _ = check_scores(plot.load_runs(results), decl)
    section = {"method": (f"per env, the std of the committed {base} runs on seeds "
                          f"{plot.seeds_text(decl['seeds'])} (the check's baseline itself); "
                          "Welch's test's power by the noncentral t with df 2n - 2, "
                          f"n = {n} a side, at Holm's first step (alpha / "
                          f"{len(decl['envs'])}) and at alpha {alpha} unadjusted"),
               "per_env": {}}
    for env in decl["envs"]:
        v = scores[env, base]
        if len(v) < 2:
            raise ValueError(f"{len(v)} finished {base} runs on {env} on the declared seeds")
        sd, mean = float(v.std(ddof=1)), float(v.mean())
        holm_first, raw = detectable(sd, n, alpha / len(decl["envs"])), detectable(sd, n, alpha)
        section["per_env"][env] = {
            "trpo_v2_mean": round(mean, 1), "trpo_v2_std": round(sd, 1),
            "detectable_at_power_0.8_holm_first_step": round(holm_first, 1),
            "detectable_relative_holm_first_step": round(holm_first / mean, 3),
            "detectable_at_power_0.8_alpha_0.05": round(raw, 1),
            "detectable_relative_alpha_0.05": round(raw / mean, 3)}
    return section


def block(runs, path=None):
    """docs/performance.md's block: the runs finished until all are in, then per env the
    declared test and its power."""
    decl = reproduce.read_declaration(path or DECLARATION)
    scores, complete = check_scores(runs, decl)
    base, arm = arms(decl)
    n = len(decl["seeds"])
    declared = (f"Declared in experiments/workers_check.json before its first run: `{arm}` "
                f"(`--workers 2`) against the committed one-process `{base}` on seeds "
                f"{plot.seeds_text(decl['seeds'])}, final eval return, Welch per env, Holm "
                f"over the {len(decl['envs'])} envs.")
    lines = [declared, ""]
    if not complete:
        return lines + progress_table(decl["envs"], (base, arm), scores, n) + [
            "", "The test is reported once every run has finished."]
    tests = welch_holm([(scores[env, base], scores[env, arm]) for env in decl["envs"]],
                       decl["alpha"])
    power = decl["power"]["per_env"]
    rows = [[env, fmt_ci(scores[env, base]), fmt_ci(scores[env, arm]),
             fmt_interval(diff, low, high), fmt_p(p), fmt_p(p_holm),
             "differs" if verdict != "level" else "level",
             (f"{power[env]['detectable_at_power_0.8_holm_first_step']:.0f} "
              f"({power[env]['detectable_relative_holm_first_step']:.0%})")]
            for env, (diff, low, high, p, p_holm, verdict) in zip(decl["envs"], tests)]
    return lines + table(["env", f"{base}: final eval [95% t-CI]",
                          f"{arm}: final eval [95% t-CI]", f"{arm} - {base} [Welch 95% CI]",
                          "p (Welch)", "p (Holm)", "verdict",
                          "detectable at power 0.8 (of TRPO's mean)"], rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=os.path.join(ROOT, "results"))
    p.add_argument("--write", action="store_true", help="store it in the declaration")
    p.error = lambda message: sys.exit(f"workers_check.py: error: {message}")  # one line
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        p.error(f"--results {reproduce.shown(args.results)} is not a folder")
    from experiments.power import state_power
    state_power(p, DECLARATION, reproduce.read_declaration(DECLARATION),
                lambda: power_section(reproduce.read_declaration(DECLARATION), args.results),
                args.write, reproduce.shown(args.results))


if __name__ == "__main__":
    reproduce.run_script(main, "workers_check.py")
