"""Choose the confirmation runs from the screening, by a rule fixed before the screening ran,
and write them into experiments/confirmation.json before any of them runs.

The rule (issue 10): on Walker2d-v5, seeds 0-2 of each screened setting, "best" is the
highest mean final evaluation return (each run's last 3 evaluations, deterministic policy,
plain resets: the task's own start states), ties broken by the mean final training return.
Chosen: the best two settings of part 1 (start states), the best of part 2 (exploration),
the best correlated policy noise (rho), and both parts together at the best part-1 and the
best part-2 setting. The committed setting of each part (``trpo_ou_start``,
``trpo_ou_explore``: the centre the screen changes one factor of) competes too, on the same
seeds 0-2. Each chosen setting is then compared with TRPO on fresh seeds (Walker2d-v5
10-14; Humanoid-v5 0-4, whose TRPO runs exist); experiments/report.py applies Holm's
correction over all those comparisons.

The combined setting gives each part its own OU settings: part 1's --ou-sigma, --ou-dt and
--ou-x0 become --warmup-sigma, --warmup-dt and --warmup-x0, which trpo_ou.py applies to the
warm-up alone, so that part 2 keeps its own.

    python experiments/choose_confirmation.py            # the ranking; writes nothing
    python experiments/choose_confirmation.py --write    # and writes confirmation.json

It refuses to write while a screening run is missing or unfinished, and never overwrites
an existing confirmation.json: once committed, the choice stands.
"""

import argparse
import json
import math
import os
import sys

if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
import plot  # loading runs, final returns
import trpo_ou  # atomic_write
from experiments import reproduce

ENV, SEEDS, LAST, BUDGET = "Walker2d-v5", (0, 1, 2), 3, 1_000_000
CONFIRM_SEEDS = {"Walker2d-v5": list(range(10, 15)), "Humanoid-v5": list(range(5))}
PARTS = {  # part -> candidates, the committed setting first
    "part 1": ["trpo_ou_start"] + [s for s in reproduce.SCREEN if s.startswith("start_")],
    "part 2": ["trpo_ou_explore"] + [s for s in reproduce.SCREEN if s.startswith("explore_")],
    "rho": [s for s in reproduce.SCREEN if s.startswith("rho")],
}
SHARED = ("sigma", "dt", "x0")  # --ou-X: both parts' OU settings; --warmup-X: part 1's own


def counts(run):
    """A run the choice counts: finished (plot.finished) at its budget, BUDGET and not
    extended past it, and ending with an evaluation."""
    return (not run.in_progress and run.budget == BUDGET
            and run.eval_steps[-1] == run.last_step)


def scores(runs):
    """setting -> (mean final eval, mean final training return, runs finished at BUDGET)."""
    out = {}
    for setting in (s for candidates in PARTS.values() for s in candidates):
        rs = [r for r in runs if r.env == ENV and r.setting == setting and r.seed in SEEDS]
        evals = [r.final for r in rs]
        trains = [plot.final_train(r) for r in rs]
        out[setting] = (sum(evals) / len(rs) if rs else math.nan,
                        sum(trains) / len(rs) if rs else math.nan,
                        sum(counts(r) for r in rs))
    return out


def ranked(candidates, score):
    """Best first: final evaluation return, then training return."""
    def key(s):  # NaN (no runs yet) last
        return tuple(-math.inf if math.isnan(v) else v for v in score[s][:2])
    return sorted(candidates, key=key, reverse=True)


def config(setting, env=ENV):
    """The trpo_ou.Config that a setting's flags make."""
    return trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(
        ["--env", env, *reproduce.SETTINGS[setting]])))


def combined(part1, part2):
    """(name, flags) of both parts together: part 2's flags, part 1's other than its OU
    settings, then --warmup-X for each OU setting where part 1's differs from part 2's."""
    flags1 = list(reproduce.SETTINGS[part1])
    for name in SHARED:  # drop part 1's --ou-X and its value
        if f"--ou-{name}" in flags1:
            i = flags1.index(f"--ou-{name}")
            del flags1[i:i + 2]
    flags = flags1 + reproduce.SETTINGS[part2]
    cfg1 = config(part1)
    warm, explore = trpo_ou.ou_settings(cfg1, 1), trpo_ou.ou_settings(config(part2), 2)
    flags += [x for n in SHARED if warm[n] != explore[n] for x in (f"--warmup-{n}",
                                                                   str(getattr(cfg1, f"ou_{n}")))]
    if "--ou-start" in flags and "--ou-explore" in flags:
        flags = ["--ou"] + [f for f in flags if f not in ("--ou-start", "--ou-explore")]
    for name, known in reproduce.SETTINGS.items():  # the paper's --ou: keep its name
        if known == flags:
            return name, known
    short = {"trpo_ou_start": "start", "trpo_ou_explore": "explore"}
    return f"both_{short.get(part1, part1)}_{short.get(part2, part2)}", flags


def choose(score):
    """The confirmation file's content."""
    best = {part: ranked(candidates, score) for part, candidates in PARTS.items()}
    chosen = best["part 1"][:2] + best["part 2"][:1] + best["rho"][:1]
    name, flags = combined(best["part 1"][0], best["part 2"][0])
    settings = {s: reproduce.SETTINGS[s] for s in chosen}
    settings[name] = flags
    return {
        "settings": settings,
        "envs": list(CONFIRM_SEEDS),
        "seeds": CONFIRM_SEEDS,
        "comparisons": [[s, "trpo"] for s in settings],
        "screening": {  # what the choice was made from, for the record
            "rule": f"{ENV}, seeds {list(SEEDS)}: highest mean final eval return (last {LAST} "
                    "evaluations, plain resets), ties by mean final training return",
            "scores": {s: {"final_eval": round(score[s][0], 1), "final_train": round(score[s][1], 1)}
                       for part in PARTS.values() for s in part},
        },
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=os.path.join(reproduce.ROOT, "results"))
    p.add_argument("--write", action="store_true", help=f"write {reproduce.CONFIRMATION}")
    p.error = lambda message: sys.exit(  # one line
        f"choose_confirmation.py: error: {message} (see --help)")
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        sys.exit(f"choose_confirmation.py: error: --results {args.results} is not a folder")
    score = scores(plot.load_runs(args.results))
    for part, candidates in PARTS.items():
        print(f"{part}:")
        for s in ranked(candidates, score):
            final, train, done = score[s]
            print(f"  {s:18s} final eval {final:7.0f}  final train {train:7.0f}  "
                  f"({done} of {len(SEEDS)} seeds finished)")
    missing = [s for s, (final, train, done) in score.items()
               if done < len(SEEDS) or not math.isfinite(final + train)]
    if missing:
        print(f"not chosen yet: {len(missing)} settings lack finished seeds "
              f"{list(SEEDS)}: {', '.join(missing)}")
        sys.exit(1 if args.write else 0)
    conf = choose(score)
    print("chosen:", ", ".join(f"{s} ({' '.join(f)})" for s, f in conf["settings"].items()))
    if not args.write:
        return
    where, tmp = reproduce.shown(reproduce.CONFIRMATION), reproduce.CONFIRMATION + ".tmp"
    try:
        with open(tmp, "w") as f:
            f.write(json.dumps(conf, indent=1) + "\n")
        os.link(tmp, reproduce.CONFIRMATION)  # whole, and never over a committed choice
    except FileExistsError:
        sys.exit(f"error: {where} exists: the choice is made (delete it to choose anew)")
    except OSError as e:
        sys.exit(f"error: cannot write {where}: {e.strerror or e}")
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    print(f"wrote {where}")


if __name__ == "__main__":
    main()
