"""Apply the pre-declared rule of experiments/defaults.json and record its choice.

    python experiments/choose_defaults.py            # the rule on the finished runs; writes nothing
    python experiments/choose_defaults.py --write    # and records it in experiments/defaults_choice.json

The rule's noise is the seed-to-seed std over every committed v1 TRPO run of an env, a set
that grows as later groups (the replication) land. The record fixes it as it stood at the
choice, with the runs it came from, so that the choice and the README's table stay what
they were. --write refuses while a run the rule names is missing or unfinished, and never
overwrites the record: once committed, the choice stands. Its winner then becomes the v2
defaults of trpo_ou.py (Config's field defaults, v1's differing values in DEFAULTS["v1"]).
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import reproduce

import plot
import trpo_ou  # atomic_write


def record(results):
    runs = [r for r in plot.load_runs(results) if not r.in_progress]
    decl = json.loads(plot.Path(reproduce.DEFAULTS).read_text())
    envs, rows, noise, peer, choice, missing = plot.defaults_rule(runs, recorded="")  # afresh
    ref = decl["reference"]["setting"]
    return missing, {
        "choice": choice, "flags": [] if choice in (None, ref) else reproduce.flags_of(choice),
        "noise": {env: {"sd": float(noise[env]),
                        "seeds": sorted(r.seed for r in plot.noise_runs(runs, env, ref))}
                  for env in envs},
        "peer_mean": {env: float(peer[env]) for env in envs},
        "candidates": {s: {"mean": {env: float(v.mean()) if len(v) else None
                                    for env, v in by.items()},
                           "eligible": bool(ok), "iqm": float(iqm)}
                       for s, _, by, ok, iqm in rows},
    }


def switch(flags):
    """The line saying what trpo_ou.py needs once the choice is recorded: the chosen values as Config's field
    defaults, the v1 values they replace in DEFAULTS["v1"], and "v2" as the newest set."""
    v1 = trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(["--defaults", "v1"])))
    chosen = trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(
        ["--defaults", "v1", *flags])))
    changes = {k: v for k, v in vars(chosen).items() if getattr(v1, k) != v}
    old = {k: getattr(v1, k) for k in changes}
    return (f"next, in trpo_ou.py: Config's field defaults {json.dumps(changes)}, "
            f'DEFAULTS = {{"v1": {json.dumps(old)}, "v2": {{}}}}, Config.defaults "v2"')


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=os.path.join(reproduce.ROOT, "results"))
    p.add_argument("--write", action="store_true", help="record the choice")
    p.error = lambda message: sys.exit(  # one line
        f"choose_defaults.py: error: {message} (see --help)")
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        sys.exit(f"choose_defaults.py: error: --results {args.results} is not a folder")
    missing, rec = record(args.results)
    print(json.dumps(rec, indent=1))
    if not args.write:
        return
    if missing:
        sys.exit(f"choose_defaults.py: error: {missing} runs of the rule have not finished")
    if os.path.exists(reproduce.DEFAULTS_CHOICE):
        sys.exit(f"choose_defaults.py: error: {reproduce.shown(reproduce.DEFAULTS_CHOICE)} "
                 "exists: the choice stands")
    try:  # whole or not at all
        trpo_ou.atomic_write(reproduce.DEFAULTS_CHOICE,
                             lambda f: f.write(json.dumps(rec, indent=1) + "\n"))
    except OSError as e:
        sys.exit(f"choose_defaults.py: error: {e.strerror or e} while writing "
                 f"{reproduce.shown(reproduce.DEFAULTS_CHOICE)}: nothing written")
    print(f"wrote {reproduce.shown(reproduce.DEFAULTS_CHOICE)}")
    print(switch(rec["flags"]))


if __name__ == "__main__":
    main()
