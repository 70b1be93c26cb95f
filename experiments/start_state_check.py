"""Do the final policies depend on where their episodes start? And what does the warm-up
(part 1 of the strategy) do to the robot?

Scoring mode (the default): scores the final checkpoint of every finished run (at its
budget and the study's 1M steps) under results/ (or --results; the confirmation settings of experiments/confirmation.json
included, once they have runs; checkpoints are not in git, so a fresh clone scores seed 0
of each cell alone, from its policy_seed0.pt) twice, with the same deterministic policy
and the same env seeds: once from plain resets (how trpo_ou evaluates, and how the figures
score every variant) and once from the run's own OU warm-up start states (part 1 with the
run's T, sigma, theta, dt, x0 and warm-up share, read from its checkpoint; a run trained
without part 1 gets the default warm-up). A policy trained only from warm-up states may never have
seen a robot at rest. The table (results/start_state_check.md) has a row per env, setting
and group (the confirmation's runs, experiments/confirmation.json, or the others), and
results/start_state_check.csv a row per run. That .csv is the record: a later pass
rescores only the runs in its --envs and --settings, keeps every other row, and keeps the
row of a run whose checkpoint is gone (a fresh clone, a later session) as long as the run's
progress.csv ends on the same evaluation. Each row names the version of the scoring that
made it (SCORING): one of another version is scored again, or, where its checkpoint is
gone, kept in the .csv but left out of the table. So a study that lands over several sessions is
scored run by run as each finishes, and its .md and .csv are committed with the runs.

Start-states mode (--start-states): no policy. For each env and each part-1 setting
(``plain``: no warm-up, the reference; ``trpo_ou_start``: the default warm-up; and every
``start_*`` setting of experiments/reproduce.py), builds the env as training does and
resets it --starts times (the first reset seeded with --seed, the OU noise seeded with
--seed too, the same for every setting). It records the speed of the start state (the L2
norm of the velocity part of the observation), the torso height, the share of warm-ups
that fell, the share of starts that got a warm-up and the share that ended in the plain
reset fallback after all retries.

    python experiments/start_state_check.py                # results/start_state_check.{md,csv}
    python experiments/start_state_check.py --episodes 5 --envs Walker2d-v5
    python experiments/start_state_check.py --envs Walker2d-v5 --settings trpo_ou_start \\
        --episodes 1 --out /tmp/check.md                   # one setting, quickly
    python experiments/start_state_check.py --only-confirmation \\
        --out results/start_state_check_confirmation.md     # the confirmation's runs alone
    python experiments/start_state_check.py --start-states # results/start_states.{csv,md}
"""

import argparse
import csv
import glob
import os
import shlex
import signal
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = ROOT
import plot
import trpo_ou
from experiments.reproduce import (
    SETTINGS,
    DamagedFile,
    cannot_write,
    confirm,
    flags_of,
    load_confirmation,
    unknown_env,
)
from plot import seeds_text

ENVS = ["Walker2d-v5", "Humanoid-v5"]
PLAIN = "plain"  # the reference of the start-states mode: a plain reset, no warm-up
START_SETTINGS = [PLAIN, "trpo_ou_start", *(s for s in SETTINGS if s.startswith("start_"))]
CSV_COLUMNS = ["env", "setting", "starts", "velocity_norm_median", "velocity_norm_q10",
               "velocity_norm_q90", "height_median", "fall_fraction",  # plot.py reads these
               "height_q10", "height_q90", "warmed_fraction", "fallback_fraction"]

# Where the observation keeps the velocities, and which qpos entry is the torso height, from
# Gymnasium's source (walker2d_v5.py, humanoid_v5.py: _get_obs, is_healthy). The observation
# is qpos[excluded:] then qvel (then, for Humanoid, cinert, cvel, ...), so the velocities are
# obs[nq - excluded : nq - excluded + nv]: Walker2d-v5 obs[8:17], Humanoid-v5 obs[22:45].
# Walker2d-v5 clips qvel to +-10 in the observation; Humanoid-v5 does not. The height is the
# root joint's z: Walker2d's slide joint "rootz" (qpos[1]), Humanoid's free joint "root"
# (x, y, z, quaternion: qpos[2]). Every start checks all of this against env.unwrapped.data.
LAYOUT = {  # env -> (positions left out of the observation, velocity clip, height joint, index)
    "Walker2d-v5": (1, 10.0, "rootz", 0),
    "Humanoid-v5": (2, np.inf, "root", 2),
}


def write_text(path, text):
    trpo_ou.atomic_write(path, lambda f: f.write(text))  # never a half file


# ------------------------------------------------------------------ settings to configs
def config_of(env_id, setting):
    """The trpo_ou.Config a setting's trpo_ou.py flags make (``plain``: the defaults)."""
    flags = [] if setting == PLAIN else flags_of(setting)
    return trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(["--env", env_id, *flags])))


# ------------------------------------------------------------------ start-states mode
def measure_starts(env_id, setting, starts, seed):
    """One row of results/start_states.csv: what `starts` resets of the setting's env give."""
    cfg = config_of(env_id, setting)
    env = trpo_ou.make_env(env_id, trpo_ou.warmup_settings(cfg, seed) if setting != PLAIN else None)
    warmup = trpo_ou.find_wrapper(env, trpo_ou.OUStartStates)
    base = env.unwrapped
    excluded, vclip, height_joint, height_at = LAYOUT[env_id]
    nq, nv = base.model.nq, base.model.nv
    vel = slice(nq - excluded, nq - excluded + nv)
    height_index = base.model.joint(height_joint).qposadr[0] + height_at
    speeds, heights = np.zeros(starts), np.zeros(starts)
    warmed = fallbacks = falls = attempts = 0
    for i in range(starts):
        before = (warmup.falls, warmup.steps_taken) if warmup else (0, 0)
        obs, _ = env.reset(seed=seed if i == 0 else None)
        if not (np.array_equal(obs[:nq - excluded], base.data.qpos[excluded:])
                and np.array_equal(obs[vel], np.clip(base.data.qvel, -vclip, vclip))
                and base.data.qpos[height_index] == base.data.joint(height_joint).qpos[height_at]):
            raise AssertionError(f"{env_id}: the observation is not qpos[{excluded}:], qvel")
        speeds[i] = np.linalg.norm(obs[vel])
        heights[i] = base.data.qpos[height_index]
        if warmup:  # from the wrapper's counters: every fall re-resets, a warm-up takes steps
            fell, stepped = warmup.falls - before[0], warmup.steps_taken - before[1]
            fallback = fell > cfg.warmup_retries  # every try fell: a plain reset
            warmed += stepped > 0 or (cfg.warmup_steps == 0 and cfg.warmup_prob == 1)
            fallbacks += fallback
            falls += fell
            attempts += fell + (stepped > 0 and not fallback)
    env.close()
    q = {c: np.quantile(x, [0.1, 0.5, 0.9]) for c, x in (("v", speeds), ("h", heights))}
    return {"env": env_id, "setting": setting, "starts": starts,
            "velocity_norm_median": q["v"][1], "velocity_norm_q10": q["v"][0],
            "velocity_norm_q90": q["v"][2], "height_median": q["h"][1],
            "fall_fraction": falls / attempts if attempts else 0.0,
            "height_q10": q["h"][0], "height_q90": q["h"][2],
            "warmed_fraction": warmed / starts, "fallback_fraction": fallbacks / starts}


def start_states(envs, settings, starts, seed, out_dir, command):
    rows = []
    for env_id in envs:
        for setting in settings:
            rows.append(measure_starts(env_id, setting, starts, seed))
            print(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in rows[-1].items()), flush=True)

    def cell(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    lines = [",".join(CSV_COLUMNS)] + [",".join(cell(r[c]) for c in CSV_COLUMNS) for r in rows]
    csv_path, md_path = (os.path.join(out_dir, f"start_states.{x}") for x in ("csv", "md"))
    write_text(csv_path, "\n".join(lines) + "\n")
    header = (
        f"Start states of part 1 of the strategy, written by `{command}`. Each row builds the "
        "env as training does (trpo_ou.make_env with the setting's OUStartStates arguments; "
        f"`{PLAIN}`: no warm-up) and resets it {starts} times: the first reset with env seed "
        f"{seed}, the OU noise seeded with {seed}, the same for every row. Velocity norm: the "
        "L2 norm of the velocities in the observation (Walker2d-v5 obs[8:17], qvel clipped to "
        "+-10; Humanoid-v5 obs[22:45]), quantiles 10/50/90 over the starts. Height: torso z "
        "(Walker2d-v5 qpos[1], Humanoid-v5 qpos[2]). Fell: warm-ups that ended the episode, "
        "of those started (each re-resets, at most warmup_retries = 10 times). Warmed: starts "
        "that got a warm-up (warmup_prob). Fallback: starts left with a plain reset after "
        "every try fell.")
    md = [header, "", ("| env | setting | starts | velocity norm median (q10-q90) | height "
                       "median (q10-q90) | fell | warmed | fallback |"),
          "|---|---|---:|---:|---:|---:|---:|---:|"]
    md += [f"| {r['env']} | {r['setting']} | {r['starts']} | {r['velocity_norm_median']:.3g} "
           f"({r['velocity_norm_q10']:.3g}-{r['velocity_norm_q90']:.3g}) | "
           f"{r['height_median']:.3f} ({r['height_q10']:.3f}-{r['height_q90']:.3f}) | "
           f"{r['fall_fraction']:.1%} | {r['warmed_fraction']:.0%} | "
           f"{r['fallback_fraction']:.1%} |" for r in rows]
    write_text(md_path, "\n".join(md) + "\n")
    print(f"wrote {csv_path} and {md_path}")


# ------------------------------------------------------------------ scoring mode
def score(path, episodes, env):
    """(mean return, mean length) of a run's final deterministic policy (its checkpoint
    file) from plain resets and from the run's own warm-up start states, on the same env
    seeds. A policy of another env than the run's folder says is refused."""
    cfg, policy, obs_norm = trpo_ou.load_policy(path)
    if cfg.env != env:
        raise trpo_ou.UserError(f"{path} holds a policy for {cfg.env}, not for {env}")
    result = []
    warm = cfg if cfg.ou_start else trpo_ou.Config(env=cfg.env)  # without part 1: the default
    for start in (None, trpo_ou.warmup_settings(warm, 0)):
        returns, lengths = trpo_ou.evaluate(trpo_ou.make_env(cfg.env, start), policy, obs_norm,
                                            episodes, cfg.eval_seed)
        result += [returns.mean(), lengths.mean()]
    return result  # plain return, plain length, warm-up return, warm-up length


SCORE_COLUMNS = ["env", "setting", "seed", "group", "plain_return", "plain_length",
                 "warmup_return", "warmup_length", "episodes", "final_eval", "scoring"]
SCORES = SCORE_COLUMNS[4:8]
# The version of what score() measures. Change it with score(): a row of another version is
# scored again where its checkpoint is still there, and left out of the table where not.
SCORING = "1"


def final_eval_text(run_dir):
    """The last evaluation return in run_dir/progress.csv, as written (the shortest repr
    of the float): what tells a run from a later run in the same directory."""
    evals = plot.read_progress(os.path.join(run_dir, "progress.csv"), columns=("eval_return",))
    evals = evals[~np.isnan(evals[:, 1]), 1]
    return repr(float(evals[-1])) if len(evals) else ""


def earlier_scores(csv_path):
    """The rows of this check's earlier .csv, by (env, setting, seed): the record that a
    later pass adds to. A .csv that is not such a record (one from before the episodes and
    final_eval columns, a row that does not parse) is refused, not overwritten; one from
    before the scoring column holds rows of version "0"."""
    try:
        with open(csv_path, newline="") as f:
            reader = csv.DictReader(f)
            rows, columns = list(reader), reader.fieldnames or ()  # read while it is open
    except FileNotFoundError:  # none yet
        return {}
    except (UnicodeDecodeError, csv.Error):
        columns = ()
    lacks = sorted(set(SCORE_COLUMNS) - {"scoring"} - set(columns))
    if lacks:
        raise trpo_ou.UserError(f"{csv_path} is not a record of this check (it lacks "
                                f"{', '.join(lacks)}): pass another --out, or move it aside "
                                "to score afresh")
    record = {}
    for line, r in enumerate(rows, start=2):
        try:
            [float(r[c]) for c in SCORES]
            int(r["episodes"])
            assert r["seed"].isascii() and r["seed"].isdigit()
        except (ValueError, TypeError, AssertionError):
            raise trpo_ou.UserError(f"{csv_path} line {line} is not a row of this check; mend "
                                    "it or move the file aside") from None
        record[(r["env"], r["setting"], r["seed"])] = {"scoring": "0", **r}  # 0: before versions
    return record


def score_runs(results, envs, settings, episodes, out, only_confirmation=False):
    """Score every finished run with a checkpoint (for seed 0, the cell's policy_seed0.pt,
    which git keeps, where checkpoint.pt is gone) under ``envs`` and ``settings``.

    The .csv beside the table (out with .csv for .md) is the record, a row per run: a pass
    scores the runs in its scope and keeps every other row. A run whose checkpoint is gone
    (a fresh clone, a later session) keeps its row as long as its progress.csv still ends
    on the same evaluation. The table has a row per (env, setting, group) of the whole
    record, the group being the confirmation's runs (experiments/confirmation.json) or the
    others."""
    conf = load_confirmation()
    if conf is None:
        print("note: experiments/confirmation.json is missing: no confirmation settings yet",
              file=sys.stderr)
    planned = confirm()
    confirmation = set(planned)
    csv_path = os.path.splitext(out)[0] + ".csv"
    if os.path.exists(out) and not os.path.exists(csv_path):
        raise trpo_ou.UserError(f"{out} has no record beside it ({os.path.basename(csv_path)}):"
                                " pass another --out, or move it aside to score afresh")
    kept, envs = earlier_scores(csv_path), list(dict.fromkeys(envs))
    others = sorted({r["episodes"] for r in kept.values()} - {str(episodes)})
    if others:  # one table, one number of episodes
        raise trpo_ou.UserError(f"{csv_path} holds runs scored with --episodes "
                                f"{', '.join(others)}: give that, or another --out")

    def group_of(env, setting, seed):  # as confirmation.json says now
        return "confirmation" if (env, setting, int(seed)) in confirmation else "other"

    def in_scope(env, setting, group):
        return env in envs and (settings is None or setting in settings) and (
            group == "confirmation" or not only_confirmation)
    record = []
    for env in envs:
        for setting_dir in sorted(glob.glob(os.path.join(results, env, "*"))):
            setting = os.path.basename(setting_dir)
            if settings is not None and setting not in settings:
                continue
            for run_dir in sorted(glob.glob(os.path.join(setting_dir, "seed*"))):
                name = os.path.basename(run_dir)[len("seed"):]
                ckpt = os.path.join(run_dir, "checkpoint.pt")
                if name == "0" and not os.path.exists(ckpt):  # git keeps seed 0's policy
                    ckpt = os.path.join(setting_dir, "policy_seed0.pt")
                if not name.isdigit():  # seed0_old/, say: not a run of the layout
                    if os.path.exists(ckpt):
                        print(f"note: {run_dir} is not seed<k>/: skipped", file=sys.stderr)
                    continue
                if not os.path.exists(os.path.join(run_dir, "config.json")):
                    continue
                if (budget := plot.read_budget(run_dir)) is None:  # damaged: no policy to score
                    print(f"note: {run_dir} has no readable config.json: skipped",
                          file=sys.stderr)
                    continue
                if not plot.finished(plot.last_step(run_dir), budget, study=True):  # as plot.py
                    continue
                group = group_of(env, setting, name)
                final, row = final_eval_text(run_dir), kept.get((env, setting, name))
                if not in_scope(env, setting, group):
                    continue
                if row is None or row["final_eval"] != final:  # not scored yet, or rerun
                    if not os.path.exists(ckpt):
                        continue
                    row = None
                if (row is None or row["scoring"] != SCORING) and os.path.exists(ckpt):
                    row = {**dict(zip(SCORES, map(repr, map(float, score(ckpt, episodes, env))))),
                           "scoring": SCORING}
                record.append({**row, "env": env, "setting": setting, "seed": name,
                               "group": group, "episodes": str(episodes), "final_eval": final})
    if not record:
        print("note: no finished runs to score, nothing written", file=sys.stderr)
        return
    scored = {(r["env"], r["setting"], r["seed"]) for r in record}
    record += [{**r, "group": group} for key, r in kept.items() if key not in scored
               for group in [group_of(*key)] if not in_scope(r["env"], r["setting"], group)]
    order = {env: i for i, env in enumerate(envs)}
    record.sort(key=lambda r: (order.get(r["env"], len(order)), r["env"], r["setting"],
                               r["group"], int(r["seed"])))
    lines = [(f"Final policies, {episodes} deterministic episodes each, mean over seeds "
              "(+- std across seeds); warm-up starts are each run's own (its T, sigma, x0, "
              "warm-up share; the default warm-up for runs without part 1). Runs of the "
              "confirmation (experiments/confirmation.json) are kept apart from the others. "
              "Written by experiments/start_state_check.py; per run: "
              f"{os.path.basename(csv_path)}."), "",
             ("| env | setting | runs | seeds | return from plain resets | from its warm-up "
              "starts | length from plain resets | from its warm-up starts |"),
             "|---|---|---|---:|---:|---:|---:|---:|"]
    cells, stale = {}, [r for r in record if r["scoring"] != SCORING]
    for gone, why in ((True, "their checkpoints are gone"),
                      (False, ("they are outside this pass's --envs and --settings: a pass "
                       "over them scores them again"))):
        rows = [r for r in stale if in_scope(r["env"], r["setting"], r["group"]) == gone]
        if rows:  # kept in the record, which says what they measured; not in the table
            print(f"note: {len(rows)} runs were scored by another version of the scoring and "
                  f"{why}, so they are left out of the table: "
                  + ", ".join(f"{r['env']} {r['setting']} seed {r['seed']}" for r in rows),
                  file=sys.stderr)
    for r in (r for r in record if r["scoring"] == SCORING):
        cells.setdefault((r["env"], r["setting"], r["group"]), []).append(r)
    for (env, setting, group), rs in cells.items():
        x = np.array([[float(r[c]) for c in SCORES] for r in rs])
        means = [f"{x[:, i].mean():.0f}" + (f" +- {x[:, i].std():.0f}" if len(rs) > 1 else "")
                 for i in (0, 2, 1, 3)]  # one seed has no spread to show
        lines.append(f"| {env} | {setting} | {group} | {seeds_text(int(r['seed']) for r in rs)} "
                     "| " + " | ".join(means) + " |")
        print(lines[-1], flush=True)
    missing = [f"{e} {s}" for e, s in dict.fromkeys((e, s) for e, s, _ in planned)
               if e in envs and (settings is None or s in settings)
               and (e, s, "confirmation") not in cells]
    if missing:
        print(f"note: no finished confirmation runs yet of {', '.join(missing)}",
              file=sys.stderr)
    write_text(csv_path, "\n".join([",".join(SCORE_COLUMNS)] + [
        ",".join(r[c] for c in SCORE_COLUMNS) for r in record]) + "\n")
    write_text(out, "\n".join(lines) + "\n")
    print(f"wrote {out} and its .csv")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--start-states", action="store_true",
                   help="measure the start states of part 1 instead of scoring policies")
    p.add_argument("--envs", nargs="+", default=ENVS)
    p.add_argument("--settings", "--variants", nargs="+", metavar="SETTING",
                   help="only these settings (start-states default: plain, trpo_ou_start, "
                        "start_*; scoring default: every setting with finished runs)")
    p.add_argument("--episodes", type=int, default=10, help="scoring: episodes per run")
    p.add_argument("--results", default=os.path.join(ROOT, "results"),
                   help="scoring: folder of <env>/<setting>/seed<k>/ (default: results/)")
    p.add_argument("--out", default=os.path.join(ROOT, "results", "start_state_check.md"),
                   help="scoring: the table's file")
    p.add_argument("--only-confirmation", action="store_true",
                   help="scoring: only the runs of experiments/confirmation.json")
    p.add_argument("--starts", type=int, default=200, help="start states: resets per row")
    p.add_argument("--seed", type=int, default=0, help="start states: env and OU seed")
    p.add_argument("--out-dir", default=os.path.join(ROOT, "results"),
                   help="start states: folder of start_states.csv and start_states.md")
    p.error = lambda message: sys.exit(f"start_state_check.py: error: {message}")  # one line
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C
    try:
        check(p, args, argv)
    except KeyboardInterrupt:
        sys.exit("start_state_check.py: interrupted; the tables already there are whole")
    finally:
        signal.signal(signal.SIGTERM, previous)


def check(p, args, argv):
    if unknown_env(args.envs):  # a typo would otherwise score nothing and exit 0
        p.error(unknown_env(args.envs))
    if args.start_states:
        unknown = [e for e in args.envs if e not in LAYOUT]
        if unknown:
            p.error(f"--start-states knows the observation layout of {', '.join(LAYOUT)} "
                    f"only, not {', '.join(unknown)}")
        settings = args.settings or START_SETTINGS
        try:
            for s in settings:
                config_of(args.envs[0], s)
        except (KeyError, ValueError, trpo_ou.UserError) as e:
            p.error(str(e).strip('"'))
        if args.starts <= 0:
            p.error("--starts must be positive")
        if not os.path.isdir(args.out_dir):
            p.error(f"--out-dir {args.out_dir} is not a folder")
        command = "python experiments/start_state_check.py " + shlex.join(
            sys.argv[1:] if argv is None else argv)
        try:
            start_states(args.envs, settings, args.starts, args.seed, args.out_dir,
                         command.strip())
        except OSError as e:  # a full disk: no table is left half written
            p.error(f"{e.strerror or e}: {e.filename or args.out_dir}")
        return
    if args.episodes <= 0:
        p.error("--episodes must be positive")
    if os.path.isdir(args.out):
        p.error(f"--out {args.out} is a folder: give the table's file (.md)")
    if os.path.splitext(args.out)[1].lower() == ".csv":
        p.error("--out is the table (.md); its per-run .csv is written beside it")
    if not os.path.isdir(os.path.dirname(os.path.abspath(args.out))):
        p.error(f"--out {args.out}: its folder does not exist")
    if error := cannot_write(os.path.dirname(os.path.abspath(args.out))):
        p.error(f"--out {args.out}: {error}")  # before the scoring, not after it
    if not os.path.isdir(args.results):
        p.error(f"--results {args.results} is not a folder")
    try:
        score_runs(args.results, args.envs, args.settings, args.episodes, args.out,
                   args.only_confirmation)
    except (trpo_ou.UserError, DamagedFile) as e:  # a declaration that does not parse
        p.error(str(e))
    except OSError as e:  # a full disk: the old table and .csv stay whole
        p.error(f"{e.strerror or e}: {e.filename or args.out}")


if __name__ == "__main__":
    main()
