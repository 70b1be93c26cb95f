"""Apply the pre-declared rule of experiments/defaults.json and record its choice.

    python experiments/choose_defaults.py            # the rule on the finished runs; writes nothing
    python experiments/choose_defaults.py --write    # records it (experiments/defaults_choice.json)
                                                     # and makes it trpo_ou.py's defaults

The rule's noise is the seed-to-seed std over every committed v1 TRPO run of an env, a set
that grows as later groups (the replication) land. The record fixes it as it stood at the
choice, with the runs it came from, so that the choice and the README's table stay what
they were. --write refuses while a run the rule names is missing or unfinished, and never
overwrites the record: once committed, the choice stands. --write then makes the winner the
v2 defaults of trpo_ou.py (Config's field defaults, v1's differing values in DEFAULTS["v1"]),
checked by importing the new file before it replaces the old one.
"""

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
from scipy import stats

if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
import plot
import trpo_ou  # atomic_write
from experiments import reproduce
from plot import pick


def noise_runs(runs, env, ref):
    """The runs whose seed-to-seed std is the defaults rule's noise on ``env``: every
    finished run there of the reference setting, whichever group it came from."""
    return [r for r in runs if r.env == env and r.setting == ref and not r.in_progress]


def defaults_rule(runs, path=None, recorded=None):
    """The pre-declared rule of experiments/defaults.json on the finished runs: per candidate
    (v1 first) and env, the mean final eval; its eligibility and IQM of peer-normalised
    scores; and the choice, None until every run the rule names has finished. Once the
    choice is recorded (``recorded``, experiments/defaults_choice.json), each env's noise is
    the recorded one: v1 TRPO runs that land later (the replication's) do not move it.

    Returns (envs, rows, noise, peer means, choice, runs missing); a row is (setting, flags,
    {env: finals}, eligible, iqm). Candidates that tie on the IQM and on the number of
    settings changed go in the file's order."""
    decl = reproduce.read_json(path or reproduce.DEFAULTS)
    recorded = recorded if recorded is not None else Path(reproduce.DEFAULTS_CHOICE)
    envs, seeds = decl["envs"], decl["seeds"]
    finished = [r for r in runs if not r.in_progress]

    def finals(env, setting, seeds):
        return np.array([r.final for r in pick(finished, {(env, setting): seeds})])
    ref = decl["reference"]["setting"]
    candidates = {ref: [], **decl["candidates"]}
    by = {s: {env: finals(env, s, seeds) for env in envs} for s in candidates}
    peer = {env: finals(env, decl["peer"]["setting"], decl["peer"]["seeds"]) for env in envs}
    noise = {env: np.std(v, ddof=1) if len(v) > 1 else math.nan for env in envs
             for v in [np.array([r.final for r in noise_runs(runs, env, ref)])]}
    if Path(recorded).is_file():  # "" for none
        record = reproduce.read_json(recorded)
        noise = {env: record["noise"][env]["sd"] for env in envs}
    missing = sum(len(seeds) - len(v) for s in by for v in by[s].values()) + sum(
        len(decl["peer"]["seeds"]) - len(v) for v in peer.values())
    rows = []
    for s, flags in candidates.items():
        have = [env for env in envs if len(by[s][env]) and len(by[ref][env])]
        eligible = s == ref or all(by[s][env].mean() >= by[ref][env].mean() - noise[env]
                                   for env in have)  # NaN noise (under 2 runs): not yet
        scored = [by[s][env] / peer[env].mean() for env in envs if len(peer[env])]
        iqm = stats.trim_mean(np.concatenate(scored), 0.25) if any(map(len, scored)) \
            else math.nan
        rows.append((s, flags, by[s], eligible, iqm))
    choice = None
    if missing == 0:  # eligible, then the highest IQM, then fewer changes, v1 first
        best = max((r for r in rows if r[3]), key=lambda r: (r[4], -len(r[1])))
        choice = best[0]
    return envs, rows, noise, {env: v.mean() if len(v) else math.nan
                               for env, v in peer.items()}, choice, missing


def record(results):
    runs = [r for r in plot.load_runs(results) if not r.in_progress]
    decl = reproduce.read_json(reproduce.DEFAULTS)
    envs, rows, noise, peer, choice, missing = defaults_rule(runs, recorded="")  # afresh
    ref = decl["reference"]["setting"]
    return missing, {
        "choice": choice, "flags": [] if choice in (None, ref) else reproduce.flags_of(choice),
        "noise": {env: {"sd": float(noise[env]),
                        "seeds": sorted(r.seed for r in noise_runs(runs, env, ref))}
                  for env in envs},
        "peer_mean": {env: float(peer[env]) for env in envs},
        "candidates": {s: {"mean": {env: float(v.mean()) if len(v) else None
                                    for env, v in by.items()},
                           "eligible": bool(ok), "iqm": float(iqm)}
                       for s, _, by, ok, iqm in rows},
    }


TRPO_OU = os.path.join(reproduce.ROOT, "trpo_ou.py")
NAMED = 'DEFAULTS = {"v1": {}}'  # trpo_ou.py before v2: the study's set is the only one
NEWEST = '    defaults: str = arg("v1",'


def switched(source, flags):
    """trpo_ou.py's ``source`` with the chosen ``flags`` as v2: their values as Config's field
    defaults, the v1 values they replace in DEFAULTS["v1"], and "v2" as the newest set."""
    v1 = trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(["--defaults", "v1"])))
    chosen = trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(
        ["--defaults", "v1", *flags])))
    changes = {k: v for k, v in vars(chosen).items() if getattr(v1, k) != v}
    lines = source.splitlines(keepends=True)
    for i, line in enumerate(lines):
        name = line.split(":")[0].strip()
        if line.startswith(NAMED):
            old = {k: getattr(v1, k) for k in changes}
            lines[i] = ("# Named sets of defaults: Config's are the newest (v2, "
                        "experiments/defaults_choice.json);\n# an older set lists where it "
                        "differs, so its runs keep reproducing (v1: the study's).\n"
                        f'DEFAULTS = {{"v1": {json.dumps(old)}, "v2": {{}}}}\n')
        elif line.startswith(NEWEST):
            lines[i] = line.replace('arg("v1",', 'arg("v2",')
        elif name in changes and line.startswith(f"    {name}: ") and " = arg(" in line:
            head, rest = line.split(" = arg(", 1)
            lines[i] = f"{head} = arg({changes[name]!r},{rest.split(',', 1)[1]}"
    return "".join(lines)


def apply(flags, path=None):
    """Make the chosen ``flags`` the v2 defaults of the trpo_ou.py at ``path``, once: checked
    by importing the new file before it replaces the old one."""
    path = path or TRPO_OU
    source = Path(path).read_text()
    if NAMED not in source or source.count(NEWEST) != 1:
        raise ValueError(f"{path} has defaults other than v1 alone: already switched?")
    new = switched(source, flags)
    spec = importlib.util.spec_from_loader("trpo_ou_v2", loader=None)
    module = importlib.util.module_from_spec(spec)
    exec(compile(new, path, "exec"), module.__dict__)  # noqa: S102 (our own file, checked)
    parse = module.build_parser().parse_args
    want = module.config_of(vars(parse(["--defaults", "v1", *flags])))
    assert dataclasses.replace(want, defaults="v2") == module.Config(), "v2 is not the choice"
    assert dataclasses.asdict(module.config_of(vars(parse(["--defaults", "v1"])))) == \
        dataclasses.asdict(trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(
            ["--defaults", "v1"])))), "v1 would not reproduce"
    trpo_ou.atomic_write(path, lambda f: f.write(new))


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
        if NAMED not in Path(TRPO_OU).read_text():  # recorded and made the defaults
            sys.exit(f"choose_defaults.py: error: {reproduce.shown(reproduce.DEFAULTS_CHOICE)} "
                     "exists: the choice stands")
        rec = reproduce.read_json(reproduce.DEFAULTS_CHOICE)  # recorded, not made yet
    elif NAMED not in Path(TRPO_OU).read_text():  # made, and its record lost: restore that one
        sys.exit(f"choose_defaults.py: error: {reproduce.shown(TRPO_OU)} already has v2 defaults, "
                 f"but {reproduce.shown(reproduce.DEFAULTS_CHOICE)} is missing: restore it (git "
                 "checkout); a record made now would rest on other runs")
    else:
        try:  # whole or not at all
            trpo_ou.atomic_write(reproduce.DEFAULTS_CHOICE,
                                 lambda f: f.write(json.dumps(rec, indent=1) + "\n"))
        except OSError as e:
            sys.exit(f"choose_defaults.py: error: {e.strerror or e} while writing "
                     f"{reproduce.shown(reproduce.DEFAULTS_CHOICE)}: nothing written")
        print(f"wrote {reproduce.shown(reproduce.DEFAULTS_CHOICE)}")
    try:
        apply(rec["flags"])
    except (OSError, ValueError) as e:
        sys.exit(f"choose_defaults.py: error: the choice is recorded, but {e}: trpo_ou.py is "
                 "as it was (--write again makes the recorded choice its defaults)")
    print(f"wrote {reproduce.shown(TRPO_OU)}: its defaults are v2, {rec['choice']} "
          f"({' '.join(rec['flags']) or 'the v1 values'}); v1 stays as --defaults v1")


if __name__ == "__main__":
    reproduce.run_script(main, "choose_defaults.py")
