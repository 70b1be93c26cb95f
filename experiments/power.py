"""Power of the pre-declared replication (experiments/replication.json), from committed runs.

The replication compares two settings on Walker2d-v5 with a two-sided Welch test on the
final eval return. Its power is computed before its runs, from the seed-to-seed std of the
runs already committed for the same two settings (pooled over them), by the noncentral t
distribution with the Welch-Satterthwaite degrees of freedom of equal groups (2n - 2):

    python experiments/power.py            # prints the power section of the declaration
    python experiments/power.py --write    # writes it into experiments/replication.json
"""

import argparse
import json
import os
import sys

import numpy as np
from scipy import optimize, stats

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = ROOT
import plot
from experiments import reproduce

DECLARATION = os.path.join(ROOT, "experiments", "replication.json")


def power(diff, sd, n, alpha=0.05):
    """Power of a two-sided two-sample t-test, n per side, true difference diff, common sd."""
    df, nc = 2 * n - 2, diff / (sd * np.sqrt(2 / n))
    crit = stats.t.ppf(1 - alpha / 2, df)
    return stats.nct.sf(crit, df, nc) + stats.nct.cdf(-crit, df, nc)


def detectable(sd, n, alpha=0.05, target=0.8):
    """The smallest difference with power ``target``."""
    return optimize.brentq(lambda d: power(d, sd, n, alpha) - target, 1e-9 * sd, 3 * sd)


def section(decl, results):
    runs = [r for r in plot.load_runs(results) if r.env == decl["env"] and not r.in_progress
            and r.seed not in decl["seeds"]]  # never the replication's own seeds
    groups = {s: np.array([r.final for r in runs
                           if r.setting == s]) for s in (decl["baseline"], decl["setting"])}
    few = {s: len(v) for s, v in groups.items() if len(v) < 2}
    if few:  # no std without two runs a side
        raise ValueError(", ".join(f"{n} finished {s} run{'s' * (n != 1)} on {decl['env']}"
                                   for s, n in few.items())
                         + " off the replication's seeds; it needs 2 a side")
    dof = sum(len(v) - 1 for v in groups.values())
    sd = float(np.sqrt(sum(((v - v.mean()) ** 2).sum() for v in groups.values()) / dof))
    base = float(groups[decl["baseline"]].mean())
    n, alpha = len(decl["seeds"]), decl["alpha"]
    return {"sd_source": {s: {"runs": len(v), "std": round(float(v.std(ddof=1)), 1)}
                          for s, v in groups.items()},
            "pooled_sd": round(sd, 1), "baseline_mean": round(base, 1),
            "n_per_side": n, "alpha": alpha,
            "detectable_at_power_0.8": round(detectable(sd, n, alpha), 1),
            "power_at_15_percent": round(float(power(0.15 * base, sd, n, alpha)), 3),
            "power_at_10_percent": round(float(power(0.10 * base, sd, n, alpha)), 3)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=os.path.join(ROOT, "results"))
    p.add_argument("--write", action="store_true", help="store it in the declaration")
    p.error = lambda message: sys.exit(f"power.py: error: {message}")  # one line
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        p.error(f"--results {args.results} is not a folder")
    decl = reproduce.read_declaration(DECLARATION)
    state_power(p, DECLARATION, decl, lambda: section(decl, args.results), args.write,
                args.results)


def state_power(p, path, decl, section, write, results):
    """Print a declaration's power section, ``section()``, and with ``write`` store it in the
    declaration at ``path``, once (stated before the runs: later runs do not move it); a
    failure is ``p.error``'s one line."""
    if write and "power" in decl:
        p.error(f"{os.path.relpath(path, ROOT)} states its power already; it stands")
    try:
        stated = section()
    except ValueError as e:  # too few committed runs for a std
        p.error(f"no power from the runs under {results}: {e}")
    print(json.dumps(stated, indent=1))
    if write:
        text = json.dumps({**decl, "power": stated}, indent=1) + "\n"
        try:
            plot.write_file(path, lambda f: f.write(text))  # whole or not at all
        except OSError as e:
            p.error(f"{e.strerror or e}: {e.filename}: nothing written")

if __name__ == "__main__":
    reproduce.run_script(main, "power.py")
