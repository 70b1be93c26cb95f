"""sb3-contrib's TRPO, rl-zoo settings, scored with this project's evaluation protocol.

A baseline from outside the project: the TRPO of sb3-contrib 2.9.2, trained with the
settings that rl-baselines3-zoo tunes for MuJoCo (``hyperparams/trpo.yml``, the
``&mujoco-defaults`` block that Walker2d-v4 and Humanoid-v4 use), and evaluated exactly as
``trpo_ou.py`` evaluates its own runs, so that ``plot.py`` draws it beside them as the
variant ``sb3_trpo``.

Settings (rl-zoo): VecNormalize of observations and rewards (clip 10, gamma 0.99), 2 envs
in a DummyVecEnv, n_steps 1024 per env (2048 samples per update), batch_size 128,
gamma 0.99, gae_lambda 0.95, sub_sampling_factor 1, cg_max_steps 25, cg_damping 0.1,
n_critic_updates 20, learning_rate 1e-3, MlpPolicy defaults (and sb3-contrib's defaults
for the rest: target_kl 0.01, line search 0.8 x 10). Two differences from rl-zoo: the
budget is this project's, 1M env steps for every env (rl-zoo gives Humanoid 2M), and the
envs are Gymnasium's v5 MuJoCo envs (rl-zoo tunes on v4).

Evaluation protocol (the project's): after the first update at or after every multiple
of 25,000 env steps (counted over both envs, ``model.num_timesteps``) and after the last
update, 5 episodes of the mean action on a separate ``gym.make(env)`` (TimeLimit 1000
kept) from plain resets with env seeds 1_000_000 ... 1_000_004, the same at every
evaluation; observations normalised with the training VecNormalize's current statistics,
which the evaluation does not update; actions clipped to the bounds as sb3 does in
training; raw env rewards summed. ``plot.py`` takes the mean of the last 3 evaluations as
the final return.

Output, in ``--logdir`` (default ``results/<env>/sb3_trpo/seed<k>/`` under the repository
root): ``config.json`` (settings, versions and the code commit, written before training) and
``progress.csv``, one row per update, flushed as it goes; rows after an evaluation carry
``eval_return`` and ``eval_std``. A run is not resumable: an interrupted one is restarted
with ``--overwrite``.

    pip install -r benchmarks/requirements.txt
    python benchmarks/sb3_trpo.py --env Walker2d-v5 --seed 0

About 10 minutes on Walker2d-v5 and 15 on Humanoid-v5 on a 2-core machine.
"""

import argparse
import csv
import json
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch

try:
    import sb3_contrib
    import stable_baselines3
    from sb3_contrib import TRPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    SB3_MISSING = None
except ImportError as e:
    SB3_MISSING = e.name
    BaseCallback = object  # so that the module still imports and main() can say what to do

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from trpo_ou import atomic_write, code_version  # the provenance field of our runs

VARIANT = "sb3_trpo"
COLUMNS = ["iteration", "env_steps", "episodes", "train_return", "train_length",
           "eval_return", "eval_std", "kl", "value_loss", "explained_variance", "std", "time_s"]

# rl-baselines3-zoo hyperparams/trpo.yml, &mujoco-defaults (= &pybullet-defaults, 1e6 steps).
N_ENVS = 2
NORMALIZE = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, "clip_reward": 10.0,
             "gamma": 0.99}
TRPO_KWARGS = {"n_steps": 1024, "batch_size": 128, "gamma": 0.99, "gae_lambda": 0.95,
               "sub_sampling_factor": 1, "cg_max_steps": 25, "cg_damping": 0.1,
               "n_critic_updates": 20, "learning_rate": 1e-3}
# The zoo's per-env changes to that block (its v4 entries; the v5 envs take them by name).
# Envs without an entry of their own (InvertedPendulum, InvertedDoublePendulum, Reacher)
# take the block as it is. A gamma also goes to VecNormalize, as the zoo passes it on.
ZOO_ENTRIES = {"Ant": {}, "Hopper": {}, "Walker2d": {}, "Humanoid": {},
               "HalfCheetah": {"target_kl": 0.04}, "Swimmer": {"gamma": 0.9999}}


def zoo_settings(env_id):
    """(TRPO kwargs, VecNormalize kwargs, source line) of the zoo's settings for env_id."""
    name = env_id.split("/")[-1].rsplit("-v", 1)[0]
    extra = ZOO_ENTRIES.get(name, {})
    source = ("rl-baselines3-zoo hyperparams/trpo.yml: " + (
        f"{name}-v4 (&mujoco-defaults{''.join(f', {k} {v}' for k, v in extra.items())})"
        if name in ZOO_ENTRIES else f"&mujoco-defaults (the zoo has no {name} entry)"))
    normalize = {**NORMALIZE, **({"gamma": extra["gamma"]} if "gamma" in extra else {})}
    return {**TRPO_KWARGS, **extra}, normalize, source


class UserError(Exception):
    """A problem with the command line or the logdir: one line, no traceback."""


def evaluate(model, vec_normalize, env, episodes, seed):
    """Returns of ``episodes`` deterministic episodes from env seeds seed, seed + 1, ...

    ``normalize_obs`` only reads the running statistics, so evaluating never moves them."""
    low, high = env.action_space.low, env.action_space.high
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        episode_return, done = 0.0, False
        while not done:
            action, _ = model.predict(vec_normalize.normalize_obs(obs), deterministic=True)
            # sb3 clips the Gaussian's action to the Box before env.step in training; the same
            # here, so the evaluated policy is the one that was trained.
            obs, reward, terminated, truncated, _ = env.step(np.clip(action, low, high))
            episode_return += float(reward)
            done = terminated or truncated
        returns.append(episode_return)
    return np.array(returns)


class ProgressLogger(BaseCallback):
    """Writes one progress.csv row after every update, with an evaluation when one is due.

    sb3 calls on_rollout_start after the previous update's train() and on_training_end after
    the last one, so rows (and evaluations) fall between updates, like trpo_ou's iteration
    ends; the first on_rollout_start comes before any update and writes nothing."""

    def __init__(self, writer, file, vec_normalize, eval_env, args, start_time):
        super().__init__()
        self.writer, self.file = writer, file
        self.vec_normalize, self.eval_env, self.args = vec_normalize, eval_env, args
        self.start_time = start_time
        self.iteration, self.episodes, self.written = 0, 0, 0  # written: rows on disk
        self.next_eval = args.eval_every
        self.ep_returns, self.ep_lengths = [], []

    def _on_step(self):
        # Monitor (below VecNormalize) reports each finished episode with its raw return.
        # Read here rather than from ep_info_buffer, which keeps only the last 100 episodes.
        for info in self.locals["infos"]:
            if "episode" in info:
                self.ep_returns.append(info["episode"]["r"])
                self.ep_lengths.append(info["episode"]["l"])
        return True

    def _on_rollout_start(self):
        if self.num_timesteps > 0:
            self.write_row(final=False)

    def _on_training_end(self):
        self.write_row(final=True)

    def write_row(self, final):
        self.iteration += 1
        self.episodes += len(self.ep_returns)
        train = self.model.logger.name_to_value  # what the update just recorded
        row = {"iteration": self.iteration, "env_steps": self.num_timesteps,
               "episodes": self.episodes,
               "train_return": np.mean(self.ep_returns) if self.ep_returns else "",
               "train_length": np.mean(self.ep_lengths) if self.ep_lengths else "",
               "eval_return": "", "eval_std": "",
               "kl": train.get("train/kl_divergence_loss", ""),
               "value_loss": train.get("train/value_loss", ""),
               "explained_variance": train.get("train/explained_variance", ""),
               "std": train.get("train/std", "")}
        self.ep_returns, self.ep_lengths = [], []
        eval_every = self.args.eval_every
        if final or (eval_every and self.num_timesteps >= self.next_eval):
            returns = evaluate(self.model, self.vec_normalize, self.eval_env,
                               self.args.eval_episodes, self.args.eval_seed)
            row["eval_return"], row["eval_std"] = returns.mean(), returns.std()
            while eval_every and self.next_eval <= self.num_timesteps:
                self.next_eval += eval_every
        row["time_s"] = time.perf_counter() - self.start_time
        self.writer.writerow(row)
        self.file.flush()
        self.written += 1
        if row["eval_return"] != "" and not self.args.quiet:
            train_text = "-" if row["train_return"] == "" else f"{row['train_return']:.1f}"
            print(f"iter {self.iteration:4d}  steps {self.num_timesteps:8d}  "
                  f"eval {row['eval_return']:8.1f} +- {row['eval_std']:6.1f}  "
                  f"train {train_text}  {row['time_s']:6.0f} s", flush=True)


def versions():
    try:
        import mujoco
        mujoco_version = mujoco.__version__
    except ImportError:
        mujoco_version = None
    return {"python": sys.version.split()[0], "torch": torch.__version__,
            "gymnasium": gym.__version__, "mujoco": mujoco_version, "numpy": np.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "sb3_contrib": sb3_contrib.__version__}


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Walker2d-v5", help="Gymnasium env id")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-steps", type=int, default=1_000_000,
                   help="env steps over both envs (sb3 stops at the next update after it)")
    p.add_argument("--eval-every", type=int, default=25_000,
                   help="evaluate every this many env steps (0: only at the end)")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--eval-seed", type=int, default=1_000_000,
                   help="env seed of the first evaluation episode (then +1, ...)")
    p.add_argument("--logdir", help="default: results/<env>/sb3_trpo/seed<k>/ in the repository")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run")
    p.add_argument("--quiet", action="store_true", help="no line per evaluation")
    p.error = lambda message: sys.exit(f"sb3_trpo.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    if args.total_steps <= 0 or args.eval_every < 0 or args.eval_episodes <= 0:
        raise UserError("--total-steps and --eval-episodes must be > 0, --eval-every >= 0")
    for name in ("seed", "eval_seed"):  # what numpy and the envs take
        if not 0 <= getattr(args, name) <= 2 ** 32 - 1:
            raise UserError(f"--{name.replace('_', '-')} must be an integer in [0, 2^32 - 1], "
                            f"got {getattr(args, name)}")
    if args.logdir is None:
        args.logdir = os.path.join(ROOT, "results", args.env, VARIANT, f"seed{args.seed}")
    return args


def train(args):
    try:
        spec = gym.spec(args.env)
    except gym.error.Error as e:
        raise UserError(f"unknown env {args.env!r} ({e})") from None
    if os.path.exists(args.logdir) and not os.path.isdir(args.logdir):
        raise UserError(f"--logdir {args.logdir} is a file, not a folder")
    progress_path = os.path.join(args.logdir, "progress.csv")
    if os.path.exists(progress_path) and not args.overwrite:
        raise UserError(f"{progress_path} exists (runs are not resumable); "
                        "pass --overwrite to start it again")

    try:
        eval_env = gym.make(spec.id)
    except gym.error.Error as e:  # e.g. a missing extra such as gymnasium[mujoco]
        raise UserError(f"cannot make {args.env} ({e})") from None
    if not (isinstance(eval_env.action_space, gym.spaces.Box)
            and isinstance(eval_env.observation_space, gym.spaces.Box)):
        raise UserError(f"{args.env} needs Box observations and actions (a MuJoCo env)")
    torch.set_num_threads(1)  # the project's runs use one thread per run too
    start_time = time.perf_counter()
    # make_vec_env puts a Monitor under each env, so episode returns are raw rewards.
    venv = make_vec_env(spec.id, n_envs=N_ENVS, seed=args.seed, vec_env_cls=DummyVecEnv)
    trpo_kwargs, normalize, source = zoo_settings(spec.id)
    vec_normalize = VecNormalize(venv, **normalize)
    model = TRPO("MlpPolicy", vec_normalize, seed=args.seed, device="cpu", verbose=0,
                 **trpo_kwargs)
    # A logger with no outputs: sb3's default one makes an empty /tmp/SB3-<date> folder per
    # run. Its name_to_value still holds what each update records (read by ProgressLogger).
    model.set_logger(Logger(folder=None, output_formats=[]))

    config = {"variant": VARIANT, "env": spec.id, "seed": args.seed,
              "total_steps": args.total_steps, "eval_every": args.eval_every,
              "eval_episodes": args.eval_episodes, "eval_seed": args.eval_seed,
              "n_envs": N_ENVS, "vec_env": "DummyVecEnv", "normalize": normalize,
              "policy": "MlpPolicy",
              "net_arch": {k: list(v) for k, v in model.policy.net_arch.items()},
              "activation_fn": model.policy.activation_fn.__name__,
              **trpo_kwargs, "samples_per_update": N_ENVS * trpo_kwargs["n_steps"],
              "target_kl": model.target_kl,
              "line_search_shrinking_factor": model.line_search_shrinking_factor,
              "line_search_max_iter": model.line_search_max_iter,
              "normalize_advantage": model.normalize_advantage,
              "torch_threads": torch.get_num_threads(),
              "source": source,
              "versions": versions(), "code": code_version()}
    os.makedirs(args.logdir, exist_ok=True)
    atomic_write(os.path.join(args.logdir, "config.json"),  # never a half file
                 lambda f: f.write(json.dumps(config, indent=2) + "\n"))

    logger = None
    try:
        with open(progress_path, "w", newline="") as f:
            writer = csv.DictWriter(f, COLUMNS)
            writer.writeheader()
            f.flush()
            logger = ProgressLogger(writer, f, vec_normalize, eval_env, args, start_time)
            try:
                model.learn(args.total_steps, callback=logger)
            except KeyboardInterrupt:
                print(f"interrupted at {model.num_timesteps} env steps; the rows so far stay "
                      f"in {progress_path} (not resumable: rerun with --overwrite)",
                      file=sys.stderr)
                return 130
    except OSError as e:  # a full disk: the error names the file; no rowless file is left
        if (logger is None or logger.written == 0) and os.path.exists(progress_path):
            os.remove(progress_path)
        e.filename = e.filename or progress_path
        raise
    if not args.quiet:
        print(f"done: {model.num_timesteps} env steps, {logger.iteration} updates, "
              f"{time.perf_counter() - start_time:.0f} s -> {args.logdir}")
    return 0


def main(argv=None):
    try:
        args = parse_args(argv)
        if SB3_MISSING:
            raise UserError(f"{SB3_MISSING} is not installed: "
                            "pip install -r benchmarks/requirements.txt")
        return train(args)
    except UserError as e:
        print(f"sb3_trpo.py: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # a --logdir that cannot be made or written, a full disk
        print(f"sb3_trpo.py: error: {e.strerror or e}: {e.filename or '(no file named)'}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # before training started: nothing written worth keeping
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
