"""The study's declared comparisons as docs blocks: the confirmation's tests, the replication,
the suite_ou comparisons and the OU answer (v1 and v2). experiments/report.py --docs writes
them (its docs_blocks), and the results table takes the confirmation's and the
replication's."""

import math

import numpy as np

from experiments import reproduce
from experiments.figures import (
    replication_runs,
    suite_ou_finals,
)
from experiments.stats import verdict, welch, welch_holm
from experiments.tables import (
    flags_text,
    fmt_ci,
    fmt_diff,
    fmt_interval,
    fmt_p,
    progress_table,
    table,
)
from plot import (
    WALKS,
    cells_of,
    label,
    pick,
    seeds_text,
)


def confirmation_results(runs, conf):
    """(planned comparisons, tests, Holm p-values, complete) of the confirmation file: a test
    (env, a, b, seeds of a, seeds of b, a - b, low, high, p) per comparison with finished
    runs on both sides, Welch's, then Holm over the whole planned family; complete once every
    planned comparison is tested on all of its runs (the confirmation's answer)."""
    cells = cells_of(reproduce.confirm())
    finished = [r for r in runs if not r.in_progress]  # a test is on finished runs only
    planned = [(env, a, b) for env in conf["envs"] for a, b in conf.get("comparisons", [])]
    done = []  # the comparisons with finished runs on both sides
    for env, a, b in planned:
        xa = [r.final for r in pick(finished, {(env, a): cells[(env, a)]})]
        xb = [r.final for r in pick(finished, {(env, b): cells[(env, b)]})]
        if xa and xb:
            done.append((env, a, b, xa, xb))
    results = welch_holm([(xb, xa) for *_, xa, xb in done], family=len(planned))  # a - b
    tests = [(env, a, b, len(xa), len(xb), *r[:4]) for (env, a, b, xa, xb), r in zip(done, results)]
    complete = len(tests) == len(planned) and all(
        na == len(cells[env, a]) and nb == len(cells[env, b]) and not math.isnan(p)
        for env, a, b, na, nb, *_, p in tests)
    return planned, tests, [r[4] for r in results], complete


def confirmation_tests(runs, conf):
    """Each comparison of the confirmation file on each env: Welch, then Holm over them all."""
    cells = cells_of(reproduce.confirm())
    planned, tests, adjusted, complete = confirmation_results(runs, conf)
    if not tests:
        return [f"No confirmation comparison has finished runs yet (of {len(planned)})."]
    lines = [("| env | comparison | finished seeds | final eval difference [Welch 95% CI] "
              "| p (Welch) | p (Holm) |"), "|---|---|---|---|---|---|"]
    for (env, a, b, na, nb, diff, low, high, p), p_holm in zip(tests, adjusted):
        size_a, size_b = len(cells[(env, a)]), len(cells[(env, b)])
        lines.append(f"| {env} | {label(a)} - {label(b)} | {na} of {size_a} vs {nb} of {size_b} "
                     f"| {fmt_interval(diff, low, high)} | {fmt_p(p)} | {fmt_p(p_holm)} |")
    run = int((~np.isnan([t[-1] for t in tests])).sum())
    all_tested = run == len(planned)
    tested = ("all are tested" if all_tested else f"{run} can be tested so far, "
              "and the others count as p = 1 until they can")
    lines += ["", (f"Holm's step-down correction over the {len(planned)} pre-declared "
                   "comparisons of experiments/confirmation.json (every comparison on every "
                   f"env); {tested}.")]
    if not complete:
        lines += ["", ("**Interim**: not every confirmation run has finished; these p-values "
                       "are not the confirmation's answer.")]
    return lines


def replication_block(runs, path=None):
    """The pre-declared replication (experiments/replication.json): its runs so far, and its
    one Welch test once every run of both sides has finished (no look at the estimates
    before: the declaration fixed the seeds, not a stopping rule)."""
    decl, sides, finished, complete = replication_runs(runs, path or reproduce.REPLICATION)
    env, seeds = decl["env"], decl["seeds"]
    power = decl["power"]
    declared = (f"Declared: `{decl['setting']}` ({flags_text(decl['setting'])}) against "
             f"`{decl['baseline']}` on {env}, seeds {seeds_text(seeds)}, "
             f"{len(seeds)} a side; a two-sided Welch test on the final eval return, alpha "
             f"{decl['alpha']}. Power from the committed runs' pooled seed-to-seed std "
             f"({power['pooled_sd']:.0f}): {power['power_at_15_percent']:.2f} for a 15% "
             f"difference ({0.15 * power['baseline_mean']:.0f}), 0.8 for "
             f"{power['detectable_at_power_0.8']:.0f}.")
    lines = [declared, ""]
    if not complete:
        return lines + table(["setting", "runs finished"],
                             [[s, f"{len(finished[s])} of {len(seeds)}"] for s in sides]) + [
            "", "The test is reported once all runs have finished."]
    finals = {s: [r.final for r in finished[s]] for s in sides}
    diff, p = fmt_diff(finals[decl["baseline"]], finals[decl["setting"]])
    return lines + table(["setting", "seeds", "final eval [95% t-CI]", "median",
                          "seed-to-seed std", f"seeds > {WALKS:.0f}",
                          f"{decl['setting']} - {decl['baseline']} [Welch 95% CI]", "p (Welch)"],
                         [[s, len(finals[s]), fmt_ci(finals[s]), f"{np.median(finals[s]):.0f}",
                           f"{np.std(finals[s], ddof=1):.0f}",
                           f"{sum(v > WALKS for v in finals[s])}/{len(finals[s])}",
                           *((diff, p) if s == decl["setting"] else ("", ""))] for s in sides])


def suite_ou_tests(runs, path=None):
    """The pre-declared comparisons of experiments/suite_ou.json on the finished runs:
    (declaration, {(env, setting): finals}, tests), tests None until every run has finished,
    else one (env, setting, diff, low, high, p, Holm p, verdict) per comparison."""
    decl = reproduce.read_declaration(path or reproduce.SUITE_OU)
    finals, complete = suite_ou_finals(runs, decl)
    if not complete:
        return decl, finals, None
    pairs = [(env, s) for env in decl["envs"] for s in decl["settings"]]
    tests = welch_holm([(finals[env, decl["baseline"]], finals[env, s]) for env, s in pairs],
                       decl["alpha"])
    return decl, finals, [(env, s, *t) for (env, s), t in zip(pairs, tests)]


def suite_ou_block(runs, path=None):
    """The declared comparisons: runs finished per cell until all are in, then the 12-row
    Holm table."""
    decl, finals, tests = suite_ou_tests(runs, path)
    base, n = decl["baseline"], len(decl["seeds"])
    declared = (f"Declared in experiments/suite_ou.json before its first run: at the v2 "
                f"defaults, on seeds {seeds_text(decl['seeds'])}, each setting "
                f"against {label(base)} on the same env, a two-sided Welch test on the final "
                f"eval return, Holm over the {len(decl['envs']) * len(decl['settings'])} "
                f"comparisons, alpha {decl['alpha']}.")
    lines = [declared, ""]
    if tests is None:
        return lines + progress_table(decl["envs"], (base, *decl["settings"]), finals, n,
                                      lambda s: f"{label(s)} (v2)") + [
            "", "The tests are reported once every run has finished."]
    rows = [[env, label(s), flags_text(s), fmt_ci(finals[env, base]), fmt_ci(finals[env, s]),
             fmt_interval(diff, low, high),
             fmt_p(p), fmt_p(p_holm), verdict]
            for env, s, diff, low, high, p, p_holm, verdict in tests]
    return lines + table(["env", "setting", "flags", f"{label(base)} (v2): final eval [95% t-CI]",
                          "setting (v2): final eval [95% t-CI]",
                          f"setting - {label(base)} [Welch 95% CI]", "p (Welch)", "p (Holm)",
                          "verdict"], rows)


def v1_answers(runs):
    """{(env, setting): (verdict, its text)} of the study at the v1 defaults, for the settings
    of experiments/suite_ou.json: the paper's strategy from the paper group (its one test per
    env, Welch), the repair from the confirmation (Holm over its family), on finished runs."""
    finished, answers = [r for r in runs if not r.in_progress], {}
    paper = cells_of(reproduce.group("paper"))
    for env in reproduce.ENVS:
        base, ou = (pick(finished, {(env, s): paper.get((env, s), [])}) for s in ("trpo",
                                                                                  "trpo_ou"))
        if base and ou and len(base) == len(paper[env, "trpo"]) \
                and len(ou) == len(paper[env, "trpo_ou"]):
            diff, _, _, p = welch([r.final for r in base],
                                  [r.final for r in ou])
            answers[env, "trpo_ou"] = (verdict(diff, p), (f"{diff:+.0f}, p {fmt_p(p)} "
                                                             f"(paper group, {len(ou)} seeds)"))
    conf = reproduce.load_confirmation()
    if conf:
        _, tests, adjusted, complete = confirmation_results(runs, conf)
        for (env, a, b, na, _, diff, _, _, _), p_holm in zip(tests, adjusted):
            if complete and b == "trpo":
                answers[env, a] = (verdict(diff, p_holm), (f"{diff:+.0f}, Holm p "
                                   f"{fmt_p(p_holm)} (confirmation, {na} seeds)"))
    return answers


def ou_answer_block(runs, path=None):
    """The README's answer per env: each declared setting's verdict with its Holm p and the
    difference, once every run of experiments/suite_ou.json has finished; beside it the
    study's answer at v1 where it has one, and where the two differ."""
    decl, finals, tests = suite_ou_tests(runs, path)
    v1 = v1_answers(runs)
    if tests is None:
        done, planned = sum(map(len, finals.values())), len(finals) * len(decl["seeds"])
        return [f"Not yet: {done} of its {planned} runs have finished (it waits for all)."]
    by = {(env, s): (verdict, f"**{verdict}**: {diff:+.0f}, Holm p {fmt_p(p_holm)}")
          for env, s, diff, _, _, _, p_holm, verdict in tests}
    settings = decl["settings"]
    header = ["env", *(f"{label(s)} (`{' '.join(flags)}`), at v2, minus TRPO"
                       for s, flags in settings.items()),
              *(f"{label(s)} at v1 (the study)" for s in settings)]
    rows = [[env, *(by[env, s][1] for s in settings),
             *(f"**{v1[env, s][0]}**: {v1[env, s][1]}" if (env, s) in v1 else "-"
               for s in settings)] for env in decl["envs"]]
    both = [(env, s) for env in decl["envs"] for s in settings if (env, s) in v1]
    differ = [f"{label(s)} on {env} ({v1[env, s][0]} at v1, {by[env, s][0]} at v2)"
              for env, s in both if v1[env, s][0] != by[env, s][0]]
    if not both:
        return table(header, rows)
    return table(header, rows) + ["", ("The answer differs between the v1 and v2 defaults for "
                                       + "; ".join(differ) + ".") if differ else
                                  "Where the study has an answer at v1, v2 gives the same one."]
