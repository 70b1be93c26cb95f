"""TRPO with the Ornstein-Uhlenbeck (OU) sampling strategy, in one file.

The algorithm comes first, in reading order; nothing in it calls the PLUMBING below it:
  settings        ``Config``: every setting, its default and its check
  networks        the Gaussian policy and the value net (tanh MLPs)
  Gaussian maths  log-density, KL and entropy of a diagonal Gaussian
  the TRPO step   conjugate gradient, Fisher-vector product, line search, ``trpo_update``
  advantages      GAE, the critic's fit, running normalisers
  start states    [OU] part 1: the ``OUStartStates`` wrapper, and ``make_env``
  rollout         the noise sources and ``Sampler.collect``, where [OU] part 2 acts
  evaluation      deterministic returns from the task's own start states
  training loop   ``Trainer.run``: collect, normalise, GAE, critic, TRPO step, evaluate
The PLUMBING: guards, exact resume, checkpoints, the run lock, run directories, the CLI.

It implements "Better Sampling Strategy for Locomotion Control Tasks" on TRPO (Schulman
et al. 2015) with GAE (2016). The strategy changes only how samples are collected; each line
that does so carries the tag ``[OU]`` (``grep -nF '[OU]'`` lists them), and each of the
study's own additions, which are not the paper's, the tag ``[ours]``. 1. Start states (eq.
4): at each training episode start, drive the robot T steps with actions a_0 + x_t, a_0 = 0,
x an OU process, and begin the episode there. 2. Exploration (eq. 5): the env receives
a_t + x_t, not the policy's a_t; the batch stores a_t, so TRPO's ratios are exact for the
policy's own density (but the OU state x_t is hidden from V(s): with part 2 GAE runs on a
non-Markov env, and its advantages are not unbiased). The OU process (eq. 6-7, and the typo
in eq. 4 and 7) is ``ou_noise.py``. Usage: ``python trpo_ou.py --help`` (its examples).
"""

import os
import signal
import sys

if __name__ == "__main__" or os.path.basename(sys.argv[0]) == "trpo-ou":  # the command line:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # Ctrl-C while torch imports ends it (130)

import dataclasses
import itertools
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from ou_noise import ColoredNoise, OUNoise, WhiteNoise, ZeroNoise


# ============================================================================ settings
class UserError(Exception):
    """Bad input: main() prints it as one line and exits non-zero."""


def arg(default, help, choices=None):
    return field(default=default, metadata={"help": help, "choices": choices})


# Named sets of defaults: Config's are the newest (v2, experiments/defaults_choice.json);
# an older set lists where it differs, so its runs keep reproducing (v1: the study's).
DEFAULTS = {"v1": {"log_std_init": 0.0}, "v2": {}}


@dataclass
class Config:
    defaults: str = arg("v2", "named set of defaults that unset settings take",
                        choices=tuple(DEFAULTS))
    env: str = arg("Walker2d-v5", "Gymnasium env id (Box observation and action spaces)")
    seed: int = arg(0, "seed of networks, sampling, OU noise and env resets")
    total_steps: int = arg(1_000_000, "training budget in simulator steps (agent + warm-up; "
                           "the last batch is collected whole, so a run may end past it)")
    batch_steps: int = arg(2048, "agent steps collected per TRPO update")
    workers: int = arg(1, "processes collecting each batch, batch_steps / N steps and an env "
                       "and noises each (1: this one, or one beside it with --overlap)")
    hidden: str = arg("64,64", "hidden layer sizes of both MLPs (tanh)")
    log_std_init: float = arg(-1.0, "initial log-std of the Gaussian policy")
    gamma: float = arg(0.99, "discount factor")
    gae_lambda: float = arg(0.95, "GAE lambda")
    max_kl: float = arg(0.01, "trust region radius delta: mean KL(old||new) per update")
    damping: float = arg(0.1, "Fisher damping: CG solves (F + damping I) x = g")
    cg_iters: int = arg(10, "conjugate gradient iterations")
    backtrack_iters: int = arg(10, "line search tries")
    backtrack_coef: float = arg(0.8, "line search step shrink factor")
    vf_lr: float = arg(1e-3, "critic Adam learning rate")
    vf_epochs: int = arg(10, "critic epochs over the batch per update")
    vf_minibatch: int = arg(256, "critic minibatch size")
    norm_obs: bool = arg(True, "running observation normalisation (saved with the model)")
    norm_reward: bool = arg(True, "scale rewards by the running std of the discounted return")
    obs_clip: float = arg(10.0, "clip of normalised observations")
    reward_clip: float = arg(10.0, "clip of scaled rewards")
    policy_noise_rho: float = arg(0.0, "[ours] correlation in [0, 1) of the policy noise")
    policy_noise_beta: float = arg(0.0, "[ours] colored policy noise: spectrum 1/f^beta, "
                                   "beta in [0, 2] (0: i.i.d., 1: pink)")
    ou_start: bool = arg(False, "[OU] part 1: OU warm-up start states (eq. 4)")
    ou_explore: bool = arg(False, "[OU] part 2: OU exploration noise on actions (eq. 5)")
    ou_theta: float = arg(0.15, "[OU] mean-reversion rate theta (> 0)")
    ou_sigma: float = arg(0.2, "[OU] sigma, in units of the action half-range (>= 0)")
    ou_dt: float = arg(1e-2, "[OU] time step dt (> 0)")
    ou_x0: str = arg("zero", "[OU] both processes' state at an episode start (stationary: "
                     "drawn from N(0, sigma^2 / 2 theta))", choices=("zero", "stationary"))
    explore_noise: str = arg("ou", "[ours] part 2's noise (white: i.i.d., the OU's stationary "
                             "std, a control)", choices=("ou", "white"))
    warmup_sigma: float = arg(None, "[ours] part 1's own sigma, when not --ou-sigma's")
    warmup_dt: float = arg(None, "[ours] part 1's own dt, when not --ou-dt's")
    warmup_x0: str = arg(None, "[ours] part 1's own x0, when not --ou-x0's",
                         choices=("zero", "stationary"))
    warmup_steps: int = arg(10, "[OU] warm-up length T, in steps per episode start (>= 0)")
    warmup_prob: float = arg(1.0, "[ours] share of training episodes with a warm-up")
    warmup_retries: int = arg(10, "[ours] re-resets after a fallen warm-up, then a plain reset")
    eval_every: int = arg(25_000, "evaluate every this many simulator steps (0: only at the end)")
    eval_episodes: int = arg(5, "deterministic evaluation episodes")
    eval_seed: int = arg(1_000_000, "env seed of the first evaluation episode (then +1, ...)")

    def validate(self):
        """Raise UserError naming the first bad setting (each test fails on NaN)."""
        rules = [  # (settings, test, what a good value is)
            ("total_steps max_kl cg_iters backtrack_iters vf_lr vf_minibatch", lambda v: v > 0,
             "> 0"),
            ("batch_steps", lambda v: v >= 2, ">= 2 (advantages are normalised over a batch)"),
            ("workers", lambda v: v >= 1, ">= 1"),
            ("obs_clip reward_clip ou_theta ou_dt eval_episodes", lambda v: v > 0, "> 0"),
            ("damping vf_epochs ou_sigma warmup_steps warmup_retries eval_every",
             lambda v: v >= 0, ">= 0"),
            ("gamma gae_lambda warmup_prob", lambda v: 0 <= v <= 1, "in [0, 1]"),
            ("backtrack_coef", lambda v: 0 < v < 1, "in (0, 1)"),
            ("policy_noise_rho", lambda v: 0 <= v < 1, "in [0, 1)"),
            ("policy_noise_beta", lambda v: 0 <= v <= 2, "in [0, 2]"),
            ("hidden", lambda v: all(h.strip().isdigit() and int(h) > 0 for h in v.split(",")),
             "positive integers like 64,64"),
            ("defaults", lambda v: v in DEFAULTS, " or ".join(DEFAULTS)),
            ("ou_x0", lambda v: v in ("zero", "stationary"), "zero or stationary"),
            ("explore_noise", lambda v: v in ("ou", "white"), "ou or white"),
            ("warmup_sigma", lambda v: v is None or v >= 0, ">= 0"),  # None: as part 2's
            ("warmup_dt", lambda v: v is None or v > 0, "> 0"),
            ("warmup_x0", lambda v: v in (None, "zero", "stationary"), "zero or stationary"),
            ("max_kl damping vf_lr log_std_init ou_theta ou_sigma ou_dt warmup_sigma warmup_dt",
             lambda v: v is None or math.isfinite(v), "finite"),
        ]
        for names, ok, good in rules:
            for name in names.split():
                if not ok(getattr(self, name)):
                    raise UserError(f"--{name.replace('_', '-')} must be {good}, "
                                    f"got {getattr(self, name)!r}")
        if self.batch_steps % self.workers:  # equal segments: one reward scaling per worker
            raise UserError(f"--batch-steps {self.batch_steps} must be a multiple of --workers "
                            f"{self.workers}")
        if self.policy_noise_rho and self.policy_noise_beta:  # two shapes of one noise
            raise UserError("--policy-noise-rho and --policy-noise-beta each shape the policy's "
                            "noise: give one of them")

    @property
    def hidden_sizes(self):
        return [int(h) for h in self.hidden.split(",")]

    @property
    def variant(self):
        return "trpo" + {(True, True): "_ou", (True, False): "_ou_start",
                         (False, True): "_ou_explore"}.get((self.ou_start, self.ou_explore), "")


# ============================================================================ networks
def mlp(sizes, out_gain):
    """Tanh MLP with orthogonal init (gain sqrt 2 inside, ``out_gain`` on the last layer)."""
    layers = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        linear = nn.Linear(n_in, n_out)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, out_gain if last else math.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers += [linear] if last else [linear, nn.Tanh()]
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    """pi(a|s) = N(mean(s), diag(exp(log_std))^2) over the normalised action box [-1, 1]^d.
    ``log_std`` is state-independent and a trust-region parameter like the weights."""

    def __init__(self, obs_dim, act_dim, hidden, log_std_init=0.0):
        super().__init__()
        self.mean = mlp([obs_dim, *hidden, act_dim], out_gain=0.01)  # near-zero first actions
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs):  # (n, obs_dim) -> mean (n, act_dim), log_std (act_dim,)
        return self.mean(obs), self.log_std

    def numpy_mean(self):
        """The mean net's forward pass in float64 numpy, for acting a step at a time (faster:
        benchmarks/micro.py measured 4.4 us against torch's 32.8 us)."""
        layers = [(m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy())
                  for m in self.mean if isinstance(m, nn.Linear)]

        def mean(obs):  # (obs_dim,) or (n, obs_dim) -> (act_dim,) or (n, act_dim)
            h = obs
            for w, b in layers[:-1]:
                h = np.tanh(h @ w + b)
            return h @ layers[-1][0] + layers[-1][1]
        return mean


# ====================================================================== Gaussian maths
LOG_2PI = math.log(2 * math.pi)


def gaussian_log_prob(actions, mean, log_std):  # (n, d), (n, d), (d,) -> (n,)
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z ** 2 - log_std - 0.5 * LOG_2PI).sum(-1)


def gaussian_kl(mean0, log_std0, mean1, log_std1):  # KL(N0 || N1) per row, (n,)
    var0, var1 = torch.exp(2 * log_std0), torch.exp(2 * log_std1)
    return (log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2 * var1) - 0.5).sum(-1)


def gaussian_entropy(log_std):  # (d,) -> scalar, nats
    return (log_std + 0.5 * (1 + LOG_2PI)).sum(-1)


# ======================================================================== the TRPO step
def flat_grad(y, params, **kwargs):
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(y, params, **kwargs)])


def conjugate_gradient(matvec, b, iters=10, residual_tol=1e-10):
    """Approximately solve A x = b for symmetric positive-definite A given only v -> A v."""
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()  # residual b - A x and search direction, at x = 0
    rr = r @ r
    for _ in range(iters):
        if rr < residual_tol:  # solved (or b = 0, where the step below would divide 0 / 0)
            break
        Ap = matvec(p)
        alpha = rr / (p @ Ap)
        x += alpha * p
        r -= alpha * Ap
        rr, rr_old = r @ r, rr
        p = r + (rr / rr_old) * p
    return x


def fisher_vector_product(kl, params, damping):
    """v -> (F + damping I) v with F the Hessian of the scalar mean ``kl`` at the current
    parameters (the Fisher matrix when kl = KL(old||new) at new = old), by double backprop.
    The first backward pass is done once and reused by every call."""
    grad_kl = flat_grad(kl, params, create_graph=True)

    def fvp(v):
        return flat_grad(grad_kl @ v, params, retain_graph=True) + damping * v
    return fvp


def line_search(surrogate_and_kl_at, params0, full_step, surr0, max_kl, backtrack_coef=0.8,
                max_backtracks=10):
    """Backtracking from the flat parameters ``params0`` (surrogate ``surr0``) along ``full_step``,
    given ``surrogate_and_kl_at(params) -> (surrogate, kl)``: the first params0 + coef^k
    full_step with finite values, KL <= max_kl and surrogate > surr0 is accepted. Returns
    (params, kl, backtracks, accepted, surrogate): params0 and surr0 if none is."""
    for k in range(max_backtracks):
        params = params0 + backtrack_coef ** k * full_step
        surr, kl = surrogate_and_kl_at(params)
        if math.isfinite(surr) and math.isfinite(kl) and kl <= max_kl and surr > surr0:
            return params, kl, k, True, surr
    return params0, 0.0, max_backtracks, False, surr0


def trpo_update(policy, obs, actions, advantages, *, max_kl=0.01, damping=0.1, cg_iters=10,
                backtrack_iters=10, backtrack_coef=0.8):
    """One TRPO step on ``policy``: the natural gradient by conjugate gradient, scaled to the
    trust region's edge, then a backtracking line search. Sets nothing globally.

    policy: ``policy(obs)`` returns (mean (n, d), log_std (d,)), like ``GaussianPolicy``.
    obs: (n, obs_dim) float32, as the policy saw them. actions: (n, d), the policy's own
      samples a_t ~ pi_old(.|s_t), in its Gaussian's space (here [-1, 1]^d before clipping
      and scaling to the env; without exploration noise added after the policy).
    advantages: (n,), normalised by the caller if wanted (this function does not).
    Returns kl (of the step taken), backtracks, accepted (1/0), improvement (the
    surrogate's gain, 0 when rejected) and nonfinite (1 when gradient or step was not
    finite). The parameters change only when a step is accepted."""
    params = list(policy.parameters())
    with torch.no_grad():  # clone: forward returns the log_std parameter itself
        old_mean, old_log_std = (t.clone() for t in policy(obs))
        if actions.shape != old_mean.shape or advantages.shape != old_mean.shape[:1]:
            raise ValueError(f"trpo_update: actions {tuple(actions.shape)} and advantages "
                             f"{tuple(advantages.shape)} must be {tuple(old_mean.shape)} and (n,)")
        old_logp = gaussian_log_prob(actions, old_mean, old_log_std)

    def surrogate_and_kl():  # L = mean(pi / pi_old A) and mean KL(old || new)
        mean, log_std = policy(obs)
        ratio = torch.exp(gaussian_log_prob(actions, mean, log_std) - old_logp)
        return (ratio * advantages).mean(), gaussian_kl(old_mean, old_log_std, mean, log_std).mean()

    surr, kl = surrogate_and_kl()
    g, surr0 = flat_grad(surr, params, retain_graph=True), surr.item()
    fvp = fisher_vector_product(kl, params, damping)
    step_dir = conjugate_gradient(fvp, g, cg_iters)  # x ~ (F + damping I)^-1 g
    curvature = step_dir @ fvp(step_dir)  # x^T (F + damping I) x
    if not (torch.isfinite(step_dir).all() and torch.isfinite(curvature)):  # NaN g ends here too
        return {"kl": 0.0, "backtracks": backtrack_iters, "accepted": 0, "improvement": 0.0,
                "nonfinite": 1}
    # The step s = beta x whose quadratic KL model 1/2 s^T (F + damping I) s equals max_kl
    # The damping makes the model larger than KL's own, so the step falls short of the edge:
    # the committed runs' accepted KL has median 0.0081 (Walker2d-v5) and 0.0060 (Humanoid-v5)
    # at v1, 0.0094 and 0.0088 at v2, for max_kl 0.01, with no backtracking in any iteration.
    full_step = torch.sqrt(2 * max_kl / torch.clamp(curvature, min=1e-8)) * step_dir

    def surrogate_and_kl_at(flat):
        vector_to_parameters(flat, params)
        with torch.no_grad():
            surr, kl = surrogate_and_kl()
        return surr.item(), kl.item()
    flat, kl, backtracks, accepted, new_surr = line_search(
        surrogate_and_kl_at, parameters_to_vector(params).detach(), full_step, surr0, max_kl,
        backtrack_coef, backtrack_iters)
    vector_to_parameters(flat, params)
    return {"kl": kl, "backtracks": backtracks, "accepted": int(accepted),
            "improvement": new_surr - surr0, "nonfinite": 0}


# ========================================================================== advantages
def compute_gae(rewards, values, next_values, terminated, episode_ends, gamma, lam):
    """GAE(gamma, lambda) over a batch of consecutive steps, numpy arrays of shape (n,).

    next_values[t] = V(s_{t+1}), s_{t+1} the true next state (the final observation on
    truncation), is not used where terminated[t] (a death is worth 0; a NaN there too).
    episode_ends[t] marks an episode segment's last step (terminated, truncated, or end of
    batch): advantages never flow across it. Returns (advantages, returns = advantages +
    values)."""
    n = len(rewards)
    if not all(np.shape(a) == (n,) for a in (values, next_values, terminated, episode_ends)):
        raise ValueError(f"compute_gae: every array must have the rewards' shape ({n},)")
    deltas = rewards + gamma * np.where(terminated, 0.0, next_values) - values
    advantages, running = np.zeros(n), 0.0
    for t in reversed(range(n)):
        running = deltas[t] + (0.0 if episode_ends[t] else gamma * lam * running)
        advantages[t] = running
    return advantages, advantages + values


def fit_value(value_net, optimizer, obs, returns, orders, minibatch):
    """Regress V(obs) (n, 1) on returns (n,) with Adam over shuffled minibatches: an epoch
    per entry of ``orders``, a permutation of range(n) that cuts the minibatches."""
    n = obs.shape[0]
    for order in orders:
        perm = torch.as_tensor(order)
        for start in range(0, n, minibatch):
            idx = perm[start:start + minibatch]
            loss = ((value_net(obs[idx]).squeeze(-1) - returns[idx]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()


class RunningNorm:
    """Running mean and variance over batches (Chan et al.'s parallel update), float64;
    ``norm(x)`` standardises and clips to +-limit. Updated after each batch, not during it,
    so that the stored observations are exactly what the policy saw."""

    def __init__(self, shape=(), limit=np.inf, enabled=True):
        self.limit, self.enabled = limit, enabled
        self.load_state_dict({"mean": np.zeros(shape), "var": np.ones(shape), "count": 1e-4})

    def update(self, x):  # x: (n, *shape)
        batch_mean, batch_var, n = x.mean(0), x.var(0), x.shape[0]
        delta, total = batch_mean - self.mean, self.count + n
        self.load_state_dict({"mean": self.mean + delta * n / total, "count": total,
                              "var": (self.var * self.count + batch_var * n
                                      + delta ** 2 * self.count * n / total) / total})

    def __call__(self, x):
        return clip((x - self.mean) / self.std, -self.limit, self.limit) if self.enabled else x

    def state_dict(self):
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state):
        self.mean, self.var, self.count = state["mean"], state["var"], state["count"]
        self.std = np.sqrt(self.var + 1e-8)  # cached: __call__ runs once per env step


class RewardScaler:
    """Rewards divided by the running std of the discounted return, the sum of
    gamma^k r_{t-k} over the episode so far (as Gymnasium's NormalizeReward, but with its
    statistics updated a batch at a time), then clipped to +-limit. All the state of reward
    scaling: the sums of the episodes in progress (``running``, one per segment: a batch is
    ``segments`` equal runs of steps, each from its own env, --workers) and the RunningNorm."""

    def __init__(self, gamma, limit, enabled=True, segments=1):
        self.gamma, self.limit, self.enabled = gamma, limit, enabled
        self.norm, self.running = RunningNorm(), [0.0] * segments

    def __call__(self, rewards, done):  # (n,) rewards and episode ends (not the batch's end)
        if not self.enabled:
            return rewards
        sums, size = np.zeros(len(rewards)), len(rewards) // len(self.running)
        for t, reward in enumerate(rewards):
            k = t // size  # the segment, whose episode in progress this step continues
            self.running[k] = self.running[k] * self.gamma + reward
            sums[t] = self.running[k]
            if done[t]:
                self.running[k] = 0.0
        self.norm.update(sums)
        return np.clip(rewards / self.norm.std, -self.limit, self.limit)


def clip(x, low, high):
    """np.clip, but faster on the small arrays of a single env step (benchmarks/micro.py:
    0.66 us against 1.48 us)."""
    return np.minimum(np.maximum(x, low), high)


# ============================================================ the env, [OU] start states
def action_map(space):
    """The affine map from the policy's box [-1, 1]^d to the env's action box, as
    (mid, scale, bound): env_action = mid + scale * clip(u, -bound, bound).
    Unbounded dimensions pass through (scale 1, bound inf)."""
    finite = np.isfinite(space.low) & np.isfinite(space.high)
    mid = np.where(finite, (space.high + space.low) / 2, 0.0)
    scale = np.where(finite, (space.high - space.low) / 2, 1.0)
    return mid, scale, np.where(finite, 1.0, np.inf)


def find_wrapper(env, kind):
    """The outermost wrapper of type ``kind`` in the stack of ``env``, or None."""
    while isinstance(env, gym.Wrapper) and not isinstance(env, kind):
        env = env.env
    return env if isinstance(env, kind) else None


class OUStartStates(gym.Wrapper):
    """[OU] part 1: reset, then T = ``steps`` steps of actions clip(a_0 + scale x_t), a_0 = 0,
    x an OU process (eq. 4; ``ou``: OUNoise's theta, sigma, dt, x0; ``scale``: the action
    box's half-range unless given). The agent keeps its full episode: wrap ``gym.make(id)``
    itself, whose TimeLimit then does not count the warm-up, or an env without a limit as
    TimeLimit(OUStartStates(env)). A fall in the warm-up resets again, ``retries`` times at
    most, then a plain reset. ``prob`` < 1 ([ours]): only that share of episodes warms up.
    ``steps_taken`` counts warm-up steps. The noise (and ``prob``'s coin) draws from ``rng``
    (seed or Generator) alone: ``reset(seed=...)`` seeds only the env."""

    def __init__(self, env, steps=10, scale=None, retries=10, prob=1.0, rng=None, **ou):
        for name, value in (("steps", steps), ("retries", retries)):
            if not (value >= 0 and float(value).is_integer()):  # NaN and inf fail too
                raise ValueError(f"OUStartStates {name} must be a whole number >= 0, got "
                                 f"{value!r}")
        if not 0 <= prob <= 1:
            raise ValueError(f"OUStartStates prob must be in [0, 1], got {prob!r}")
        super().__init__(env)
        self.limit = env if isinstance(env, gym.wrappers.TimeLimit) else None
        if self.limit is None and find_wrapper(env, gym.wrappers.TimeLimit) is not None:
            raise ValueError("OUStartStates must wrap the TimeLimit itself, or the limit counts "
                             "the warm-up: wrap gym.make(id) with no wrapper over its TimeLimit, "
                             "or gym.make(id, max_episode_steps=-1) and add TimeLimit outside")
        self.noise = OUNoise(env.action_space.shape, rng=rng, **ou)
        self.steps, self.retries, self.prob = steps, retries, prob
        self.scale = action_map(env.action_space)[1] if scale is None else scale
        self.low, self.high = env.action_space.low, env.action_space.high
        self.a0 = np.clip(np.zeros(self.low.shape), self.low, self.high)
        self.steps_taken, self.falls = 0, 0

    def reset(self, *, seed=None, options=None):
        if self.prob < 1 and self.noise.rng.random() >= self.prob:  # [ours] no warm-up
            return self.env.reset(seed=seed, options=options)
        for attempt in range(self.retries + 1):
            obs, info = self.env.reset(seed=seed if attempt == 0 else None, options=options)
            stood, obs, info = self.warm_up(obs, info)
            if stood:
                return obs, info
        return self.env.reset(options=options)

    def warm_up(self, obs, info):
        """T steps of OU actions from the state just reset; (stood up, obs, info)."""
        self.noise.reset()
        inner = self.limit.env if self.limit else self.env  # under the time limit
        for _ in range(self.steps):
            # [OU] eq. 4: the action a_0 + x_t, x the OU in units of the half-range, clipped
            action = np.clip(self.a0 + self.scale * self.noise.sample(), self.low, self.high)
            obs, _, terminated, truncated, info = inner.step(action)
            self.steps_taken += 1
            if terminated or truncated:
                self.falls += 1
                return False, obs, info
        return True, obs, info


def make_env(env_id, start_states=None, render_mode=None):
    """An env with flat Box spaces; ``start_states`` (OUStartStates' arguments) gives the
    stack TimeLimit(OUStartStates(env)), so that the warm-up does not eat the episode."""
    try:
        with warnings.catch_warnings(action="ignore"):  # old versions warn, then fail: one line
            spec = gym.spec(env_id)  # a typo fails here
            env = gym.make(env_id, max_episode_steps=-1, disable_env_checker=True,
                           render_mode=render_mode)  # without its TimeLimit: see below
    except (gym.error.Error, ImportError, OSError, ValueError, TypeError, AttributeError,
            RuntimeError) as e:
        v5 = env_id.split("/")[-1].rsplit("-v", 1)[0] + "-v5"  # where an old version fails
        hint = f"; use {v5}" if v5 in gym.registry and v5 != env_id else ""
        if same := [i for i in gym.registry if i != env_id and i.lower() == env_id.lower()]:
            raise UserError(f"cannot make {env_id}: no such env id; use {same[0]}") from None
        first = (str(e).strip() or repr(e)).splitlines()[0].rstrip(".")
        raise UserError(f"cannot make {env_id}: {first}{hint}") from None
    obs_space, act_space = env.observation_space, env.action_space
    if not (isinstance(obs_space, gym.spaces.Box) and isinstance(act_space, gym.spaces.Box)
            and len(obs_space.shape) == 1 and len(act_space.shape) == 1):
        raise UserError(f"{env_id} has {obs_space} observations and {act_space} actions; "
                        "TRPO-OU needs flat Box spaces for both")
    if start_states is not None:
        env = OUStartStates(env, **start_states)  # [OU]
    if spec.max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, spec.max_episode_steps)
    return env


# ============================================================================ rollout
class Batch(NamedTuple):
    """n consecutive agent steps, numpy float64, as collected (observations raw)."""
    obs: np.ndarray  # (n, obs_dim) s_t, what the policy acted on (before normalisation)
    actions: np.ndarray  # (n, act_dim) a_t ~ pi(.|s_t): before exploration noise and clipping
    rewards: np.ndarray  # (n,) raw env rewards r_t
    next_obs: np.ndarray  # (n, obs_dim) s_{t+1}, the true next state (before any reset)
    terminated: np.ndarray  # (n,) 1 where s_{t+1} is terminal: a death, worth 0
    episode_ends: np.ndarray  # (n,) 1 at a death, a time limit or the end of the batch
    truncated: np.ndarray  # (n,) 1 where the time limit ended the episode


class PolicyNoise:
    """The policy's noise eps_t ~ N(0, I) in a_t = mean(s_t) + std eps_t, drawn a batch at a
    time (cheaper than per step): i.i.d., or ([ours], --policy-noise-rho) eps_t = rho
    eps_{t-1} + sqrt(1 - rho^2) n_t within an episode, which starts from a fresh draw, or
    ([ours], --policy-noise-beta, Hollenstein et al. 2024's colored noise) ``colored``, a
    ``ColoredNoise``: per dimension one 1/f^beta sequence of the time limit's length, fresh
    at each episode start (so one episode is one sequence, as white noise's episodes are
    independent too; a longer episode goes on into a new sequence).

    With rho > 0 or beta > 0 each eps_t is still N(0, I), and TRPO uses the marginal density
    N(mean(s_t), std^2) of a_t, not the behaviour policy's (its a_t depends on the earlier
    eps, which moved the robot to s_t): the ratios are the deployed fresh-noise policy's;
    the batch is a little off-policy for it."""

    def __init__(self, rng, dim, rho=0.0, colored=None):
        self.rng, self.dim, self.rho, self.eps = rng, dim, rho, None  # eps: the last eps_t
        self.colored = colored

    def draw(self, n):  # an iterator over the batch's n draws, (dim,) each
        if self.colored:  # drawn a step at a time: a reset starts the next step's sequence
            return (self.colored.sample() for _ in range(n))
        draws = iter(self.rng.standard_normal((n, self.dim)))
        return self.correlated(draws) if self.rho else draws

    def correlated(self, draws):  # [ours]
        for x in draws:
            self.eps = x.copy() if self.eps is None else (
                self.rho * self.eps + math.sqrt(1 - self.rho ** 2) * x)
            yield self.eps

    def reset(self):  # at an episode's end
        self.eps = None
        if self.colored:
            self.colored.reset()


def ou_settings(cfg, part):
    """[OU] OUNoise's settings for part 1 (the warm-up) or part 2 (exploration): --ou-sigma,
    --ou-dt, --ou-x0, except where part 1 has its own (--warmup-sigma, -dt, -x0)."""
    own = {"sigma": cfg.warmup_sigma, "dt": cfg.warmup_dt, "x0": cfg.warmup_x0}
    ou = {"theta": cfg.ou_theta, "sigma": cfg.ou_sigma, "dt": cfg.ou_dt, "x0": cfg.ou_x0}
    ou.update({k: v for k, v in own.items() if part == 1 and v is not None})
    return ou


def warmup_settings(cfg, rng):
    """[OU] OUStartStates' arguments for part 1."""
    return {"steps": cfg.warmup_steps, "retries": cfg.warmup_retries, "prob": cfg.warmup_prob,
            "rng": rng, **ou_settings(cfg, 1)}


def exploration_noise(cfg, shape, rng):
    """[OU] Part 2's noise: the OU (eq. 5), [ours] the white control (its stationary std),
    or none."""
    if not cfg.ou_explore:
        return ZeroNoise()
    if cfg.explore_noise == "white":
        return WhiteNoise(shape, cfg.ou_sigma / math.sqrt(2 * cfg.ou_theta), rng)
    return OUNoise(shape, rng=rng, **ou_settings(cfg, 2))  # [OU] eq. 5-7


class Sampler:
    """Collects batches from one env; the observation and the episode in progress live across
    batches. Plain pieces: ``env`` (make_env's stack, OUStartStates inside for part 1),
    ``explore`` (part 2's noise: OUNoise, WhiteNoise or ZeroNoise, added to the action),
    ``policy_noise`` (a PolicyNoise: the policy's own eps_t) and ``seed``, the env's first
    reset's; ``make_sampler`` builds them from a Config."""

    def __init__(self, env, explore, policy_noise, seed):
        self.env, self.explore, self.policy_noise = env, explore, policy_noise
        self.warmup = find_wrapper(env, OUStartStates)  # [OU] None without part 1
        self.mid, self.scale, self.bound = action_map(env.action_space)
        self.obs, _ = env.reset(seed=seed)
        self.episode_return, self.episode_length = 0.0, 0

    @property
    def warmup_steps_taken(self):
        return self.warmup.steps_taken if self.warmup else 0  # [OU]

    def ready(self, policy, obs_norm):  # the next batch's policy is final (Workers: start it,
        pass  # and take back the critic they fitted)

    def collect(self, policy, obs_norm, n):
        """n agent steps with the current policy: a Batch, and the returns and lengths of
        the episodes finished in it."""
        mean_fn, std = policy.numpy_mean(), np.exp(policy.log_std.detach().double().numpy())
        obs_dim, act_dim = self.obs.shape[0], std.shape[0]
        batch = Batch(np.zeros((n, obs_dim)), np.zeros((n, act_dim)), np.zeros(n),
                      np.zeros((n, obs_dim)), np.zeros(n), np.zeros(n), np.zeros(n))
        returns, lengths = [], []
        policy_noise = self.policy_noise.draw(n)
        for t in range(n):
            action = mean_fn(obs_norm(self.obs)) + std * next(policy_noise)  # a_t ~ pi(.|s_t)
            env_action = action + self.explore.sample()  # [OU] part 2, eq. 5: a_t + x_t
            next_obs, reward, terminated, truncated, _ = self.env.step(
                self.mid + self.scale * clip(env_action, -self.bound, self.bound))
            batch.obs[t], batch.actions[t], batch.next_obs[t] = self.obs, action, next_obs
            batch.rewards[t] = reward
            self.episode_return += reward
            self.episode_length += 1
            if terminated or truncated:
                batch.terminated[t], batch.truncated[t] = float(terminated), float(truncated)
                batch.episode_ends[t] = 1.0
                returns.append(self.episode_return)
                lengths.append(self.episode_length)
                self.episode_return, self.episode_length = 0.0, 0
                next_obs, _ = self.env.reset()  # [OU] part 1 runs inside, as a wrapper
                self.explore.reset()  # [OU] fresh noise each episode
                self.policy_noise.reset()
            self.obs = next_obs
        batch.episode_ends[n - 1] = 1.0  # the batch boundary: bootstrap V(s_n) there too
        return batch, returns, lengths


class Segments:
    """--workers N: a batch of N equal segments, one per Sampler (its own env and noises, the
    i.i.d. policy noise from the one rng), joined, each ending bootstrapped; in turn here."""

    def __init__(self, samplers):
        self.samplers = samplers
    ready = Sampler.ready  # nothing to do here either
    warmup_steps_taken = property(lambda self: sum(s.warmup_steps_taken for s in self.samplers))

    def collect(self, policy, obs_norm, n):
        return self.join([s.collect(policy, obs_norm, n // len(self.samplers))
                          for s in self.samplers])

    @staticmethod
    def join(parts):  # [(Batch, returns, lengths), ...] of the segments, as one
        batches, returns, lengths = zip(*parts)
        return (Batch(*map(np.concatenate, zip(*batches))), list(itertools.chain(*returns)),
                list(itertools.chain(*lengths)))


def make_sampler(cfg, seed_seq):
    """The Sampler of ``cfg`` (Segments of --workers Samplers), each knob of the study settled
    here, once, and its ``rng``, which draws the policy's i.i.d. noise and then the critic's
    minibatches (one stream, as every committed run drew them). A Sampler's env, [OU] warm-up,
    exploration and colored noise draw from the first five children of ``seed_seq`` at one
    worker, else worker i's from the (5 + i)-th's. Returns (sampler, rng)."""
    env_seed, start_seed, explore_seed, rng_seed, colored_seed = seed_seq.spawn(5)
    rng = np.random.default_rng(rng_seed)
    if cfg.workers == 1:
        return one_sampler(cfg, rng, env_seed, start_seed, explore_seed, colored_seed), rng
    return Segments([one_sampler(cfg, rng, *child.spawn(4))
                     for child in seed_seq.spawn(cfg.workers)]), rng


def one_sampler(cfg, rng, env_seed, start_seed, explore_seed, colored_seed):
    start_states = (warmup_settings(cfg, np.random.default_rng(start_seed))  # [OU] part 1
                    if cfg.ou_start else None)
    env = make_env(cfg.env, start_states)
    act_dim = env.action_space.shape[0]
    explore = exploration_noise(cfg, (act_dim,), np.random.default_rng(explore_seed))
    limit = find_wrapper(env, gym.wrappers.TimeLimit)  # [ours] colored: an episode, a sequence
    colored = ColoredNoise(act_dim, cfg.policy_noise_beta, max(
        2, limit._max_episode_steps if limit else 1000), rng=np.random.default_rng(
        colored_seed)) if cfg.policy_noise_beta else None
    policy_noise = PolicyNoise(rng, act_dim, cfg.policy_noise_rho, colored)  # [ours] rho, beta
    return Sampler(env, explore, policy_noise, int(env_seed.generate_state(1)[0]))


# ========================================================================= evaluation
def evaluate(env, policy, obs_norm, episodes, seed, on_step=None, max_length=100_000):
    """Returns and lengths of ``episodes`` episodes from env seeds seed, seed+1, ...: mean
    action, plain resets, no OU: the task's own start states. ``on_step(episode, t)``, if
    given, runs before each step (to render a video)."""
    mean_fn = policy.numpy_mean()
    mid, scale, bound = action_map(env.action_space)
    returns, lengths = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        episode_return, length, done = 0.0, 0, False
        while not done and length < max_length:
            if on_step:
                on_step(i, length)
            u = mean_fn(obs_norm(obs))
            obs, reward, terminated, truncated, _ = env.step(mid + scale * clip(u, -bound, bound))
            episode_return, length = episode_return + reward, length + 1
            done = terminated or truncated
        returns.append(episode_return)
        lengths.append(length)
    return np.array(returns), np.array(lengths)


# ======================================================================= training loop
COLUMNS = ["iteration", "env_steps", "warmup_steps", "episodes", "train_return", "train_length",
           "eval_return", "eval_std", "kl", "backtracks", "accepted", "improvement", "nonfinite",
           "value_loss", "entropy", "explained_variance", "fps", "time_s"]


class Trainer:
    """All training state; ``run()`` is the training loop (``eval_env``: make_env(cfg.env) if
    made). It sets torch to one thread (small nets: faster), seeds it, checks cfg.validate()."""

    def __init__(self, cfg, eval_env=None):
        cfg.validate()
        self.cfg = cfg
        torch.set_num_threads(1)
        torch.manual_seed(cfg.seed)
        self.sampler, self.rng = make_sampler(cfg, np.random.SeedSequence(cfg.seed))
        self.eval_env = eval_env or make_env(cfg.env)
        obs_dim = self.eval_env.observation_space.shape[0]
        act_dim = self.eval_env.action_space.shape[0]
        self.policy = GaussianPolicy(obs_dim, act_dim, cfg.hidden_sizes, cfg.log_std_init)
        self.value = mlp([obs_dim, *cfg.hidden_sizes, 1], out_gain=1.0)
        self.vf_optimizer = torch.optim.Adam(self.value.parameters(), lr=cfg.vf_lr, fused=True)
        self.obs_norm = RunningNorm(obs_dim, cfg.obs_clip, cfg.norm_obs)
        self.reward_scaler = RewardScaler(cfg.gamma, cfg.reward_clip, cfg.norm_reward,
                                          cfg.workers)
        self.trpo_settings = {"max_kl": cfg.max_kl, "damping": cfg.damping,
                              "cg_iters": cfg.cg_iters, "backtrack_iters": cfg.backtrack_iters,
                              "backtrack_coef": cfg.backtrack_coef}
        self.iteration, self.agent_steps, self.episodes, self.time_s = 0, 0, 0, 0.0
        self.next_eval = cfg.eval_every

    @property
    def env_steps(self):
        """Simulator steps so far, the x-axis of every comparison: agent + [OU] warm-up."""
        return self.agent_steps + self.sampler.warmup_steps_taken

    def run(self):
        """The training loop, until the budget (one iteration at least: a first warm-up can
        pass a tiny one). Yields each iteration's row of progress.csv (a dict over COLUMNS);
        at each yield the state is whole, ready to be saved."""
        cfg = self.cfg
        while self.env_steps < cfg.total_steps or self.iteration == 0:
            t0, steps_before = time.perf_counter(), self.env_steps
            batch, ep_returns, ep_lengths = self.sampler.collect(  # 1. collect
                self.policy, self.obs_norm, cfg.batch_steps)
            self.agent_steps += cfg.batch_steps
            self.episodes += len(ep_returns)
            self.iteration += 1
            obs, advantages, returns, values = self.normalise_then_gae(batch)  # 2-3.
            returns_t = torch.as_tensor(returns, dtype=torch.float32)
            fit = bool(torch.isfinite(returns_t).all())  # 4. the critic, on the lambda-returns
            orders = [self.rng.permutation(len(returns)) for _ in range(cfg.vf_epochs * fit)]
            if fit:  # (step 5 needs the advantages only: the PLUMBING may fit it meanwhile)
                self.fit_critic(obs, returns_t, orders)
            advantages_t = torch.as_tensor((advantages - advantages.mean())  # 5. the TRPO step
                                           / (advantages.std() + 1e-8), dtype=torch.float32)
            actions_t = torch.as_tensor(batch.actions, dtype=torch.float32)
            stats = trpo_update(self.policy, obs, actions_t, advantages_t, **self.trpo_settings)
            stats["nonfinite"] += not fit
            self.sampler.ready(self.policy, self.obs_norm)  # (parallel: next batch, critic back)
            with torch.no_grad():
                value_loss = ((self.value(obs).squeeze(-1) - returns_t) ** 2).mean().item()
            row = {"iteration": self.iteration, "env_steps": self.env_steps,
                   "warmup_steps": self.sampler.warmup_steps_taken, "episodes": self.episodes,
                   "train_return": np.mean(ep_returns) if ep_returns else "",
                   "train_length": np.mean(ep_lengths) if ep_lengths else "",
                   "eval_return": "", "eval_std": "", **stats, "value_loss": value_loss,
                   "entropy": gaussian_entropy(self.policy.log_std).item(),
                   "explained_variance": 1 - np.var(returns - values) / max(np.var(returns), 1e-12)}
            if self.env_steps >= cfg.total_steps or (cfg.eval_every and  # 6. evaluate
                                                      self.env_steps >= self.next_eval):
                eval_returns, _ = evaluate(self.eval_env, self.policy, self.obs_norm,
                                           cfg.eval_episodes, cfg.eval_seed)
                row["eval_return"], row["eval_std"] = eval_returns.mean(), eval_returns.std()
                while cfg.eval_every and self.next_eval <= self.env_steps:
                    self.next_eval += cfg.eval_every
            elapsed = time.perf_counter() - t0
            self.time_s += elapsed
            row["fps"], row["time_s"] = (self.env_steps - steps_before) / elapsed, self.time_s
            yield row

    def fit_critic(self, obs, returns, orders):  # step 4 (Workers: in a process, meanwhile)
        fit_value(self.value, self.vf_optimizer, obs, returns, orders, self.cfg.vf_minibatch)

    def normalise_then_gae(self, batch):
        """Normalise the observations with the statistics the policy acted on, then update
        those; scale the rewards (RewardScaler, which updates its own); run GAE. Returns obs
        (n, obs_dim) float32, then numpy (n,) advantages, lambda-returns (the critic's
        targets) and V(s_t)."""
        obs = torch.as_tensor(self.obs_norm(batch.obs), dtype=torch.float32)
        next_obs = torch.as_tensor(self.obs_norm(batch.next_obs), dtype=torch.float32)
        if self.cfg.norm_obs:
            self.obs_norm.update(batch.obs)
        rewards = self.reward_scaler(batch.rewards, np.maximum(batch.terminated,
                                                               batch.truncated))
        with torch.no_grad():  # V(s_t) and V(s_{t+1}), shape (n,)
            values = self.value(obs).squeeze(-1).double().numpy()
            next_values = self.value(next_obs).squeeze(-1).double().numpy()
            # segment ends in a pass of their own, as the committed runs did (float32 differs)
            boot = np.flatnonzero(batch.episode_ends * (1 - batch.terminated))
            next_values[boot] = self.value(next_obs[boot]).squeeze(-1).double().numpy()
        advantages, returns = compute_gae(rewards, values, next_values, batch.terminated,
                                          batch.episode_ends, self.cfg.gamma, self.cfg.gae_lambda)
        return obs, advantages, returns, values


# =====================================================================================
# PLUMBING: what a run needs around the algorithm above, which calls nothing below. Guards
# applied around the Trainer, the training state for an exact resume, checkpoints (loaded
# without running code from them), the one-writer lock, run directories and signals,
# watching a policy, the CLI. Its imports are its own, here.
import argparse
import contextlib
import copy
import csv
import errno
import functools
import importlib.metadata
import io
import json
import mmap
import multiprocessing
import operator
import pickle
import re
import shlex
import subprocess
import zipfile

# ---------------------------------------------------- guards, applied around the Trainer
# Beyond these one iteration takes hours or forever.
CAPS = {"batch_steps": 10_000_000, "cg_iters": 1_000, "backtrack_iters": 100,
        "vf_epochs": 1_000, "eval_episodes": 10_000, "warmup_steps": 10_000,
        "warmup_retries": 1_000,
        "total_steps": 10 ** 11,  # a month of steps at 40,000 steps/s
        # scales past which a run learns nothing: Adam's step, the OU's rate, size and step
        "vf_lr": 1.0, "ou_theta": 1_000.0, "ou_sigma": 100.0, "ou_dt": 100.0,
        "warmup_sigma": 100.0, "warmup_dt": 100.0}
# [OU] A part switched on with a setting that switches it off again would train something
# else under the part's name: (part, the setting that does it at 0, what it then gives).
SWITCHED_OFF = [("ou_explore", "ou_sigma", "--ou-sigma 0 gives part 2 (exploration) no noise"),
                ("ou_start", "warmup_steps", "--warmup-steps 0 gives part 1 no warm-up"),
                ("ou_start", "warmup_prob", "--warmup-prob 0 gives part 1 no warm-up")]
PLAIN = {"trpo": "plain TRPO (no OU flag)", "trpo_ou_start": "--ou-start alone (the rest as given)",
         "trpo_ou_explore": "--ou-explore alone (the rest as given)"}  # [OU] what it amounts to


def check_bounds(cfg):
    """Refuse seeds numpy or torch cannot take, unbounded iterations, a batch over budget,
    and [OU] a part of the strategy switched on with a setting that switches it off."""
    for name in ("seed", "eval_seed"):
        if not 0 <= getattr(cfg, name) < 2 ** 32:
            raise UserError(f"--{name.replace('_', '-')} must be an integer in [0, 2^32 - 1], "
                            f"got {getattr(cfg, name)}")
    for name, cap in CAPS.items():
        if getattr(cfg, name) is not None and getattr(cfg, name) > cap:
            shown = lambda v: f"{v:,}" if isinstance(v, int) else f"{v:g}"
            raise UserError(f"--{name.replace('_', '-')} must be at most {shown(cap)}, got "
                            f"{shown(getattr(cfg, name))}")
    if cfg.batch_steps > cfg.total_steps:
        raise UserError(f"--batch-steps {cfg.batch_steps:,} is more than --total-steps "
                        f"{cfg.total_steps:,}: the first batch alone would pass the budget")
    for part, name, why in SWITCHED_OFF:  # [OU] it would train something else under its name
        if getattr(cfg, part) and getattr(cfg, name) == 0:
            rest = dataclasses.replace(cfg, **{part: False}).variant
            raise UserError(f"{why}: these settings amount to {PLAIN[rest]}; give that instead")


def check_env_id(env_id):
    """An env id that Gymnasium does not know is refused first, before the other settings."""
    try:
        gym.spec(env_id)
    except gym.error.Error:
        make_env(env_id)  # raises its one-line UserError, with a hint where it has one


def check_memory(cfg, obs_dim, act_dim):
    """Refuse a batch whose iteration needs over half this machine's memory. A rough bound:
    per row the float64 batch, its float32 copies and the activations double backprop keeps;
    per parameter about 40 bytes, twice (policy and value net)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # not a POSIX system: no check
        return
    h = cfg.hidden_sizes
    need = (cfg.batch_steps * (8 * (2 * obs_dim + act_dim + 5) + 16 * obs_dim + 32 * sum(h))
            + 80 * sum((a + 1) * b for a, b in itertools.pairwise([obs_dim, *h, act_dim + 1])))
    if need > total / 2:
        raise UserError(f"--batch-steps {cfg.batch_steps:,} with --hidden {cfg.hidden} needs "
                        f"about {need / 2 ** 30:.1f} GiB for one iteration on {cfg.env}, more "
                        f"than half of this machine's {total / 2 ** 30:.1f} GiB")


def check_config(cfg):
    """The guards of a run's settings, in the order a user reads their refusals: the env id
    (a typo first), then each setting (validate), then the budget and the parts (bounds)."""
    check_env_id(cfg.env)
    cfg.validate()
    check_bounds(cfg)


def guarded_trainer(cfg, checked=False):
    """The Trainer of ``cfg``, once the guards above pass (before its first batch);
    ``checked``: check_config has passed already (config_of, load_checkpoint)."""
    if not checked:
        check_config(cfg)
    env = make_env(cfg.env)  # its spaces size the networks: checked before they are made
    check_memory(cfg, env.observation_space.shape[0], env.action_space.shape[0])
    return Trainer(cfg, eval_env=env)  # the env made once: it evaluates


# ------------------------------------------ the training state, for a bit-for-bit resume
def get_env_state(env):
    """What continues the current episode bit for bit after a restart: the env's RNG, the
    wrappers' counters and, for MuJoCo, the whole MjData (derived quantities too)."""
    base, limit = env.unwrapped, find_wrapper(env, gym.wrappers.TimeLimit)
    warmup = find_wrapper(env, OUStartStates)
    state = {"np_random": base.np_random.bit_generator.state,
             "elapsed": limit._elapsed_steps if limit else None,
             "warmup": warmup and {"noise": warmup.noise.state_dict(),
                                   "counts": (warmup.steps_taken, warmup.falls)}}
    if hasattr(base, "model") and hasattr(base, "data"):
        state["mujoco"] = copy.copy(base.data)
    elif hasattr(base, "state"):  # classic control
        state["state"] = copy.deepcopy(base.state)
    return state


def set_env_state(env, state):
    base, limit = env.unwrapped, find_wrapper(env, gym.wrappers.TimeLimit)
    base.np_random.bit_generator.state = state["np_random"]
    if limit:
        limit._elapsed_steps = state["elapsed"]
    if state["warmup"] is not None:
        warmup = find_wrapper(env, OUStartStates)
        warmup.noise.load_state_dict(state["warmup"]["noise"])
        warmup.steps_taken, warmup.falls = state["warmup"]["counts"]
    if "mujoco" in state:
        import mujoco
        saved = state["mujoco"]
        sizes = ("qpos", "qvel", "act", "ctrl", "xpos", "cvel")  # differ between the models
        if not isinstance(saved, mujoco.MjData) or any(
                getattr(saved, n).shape != getattr(base.data, n).shape for n in sizes):
            raise ValueError("its simulator state is of another model")
        mujoco.mj_copyData(base.data, base.model, saved)
    elif "state" in state:
        base.state = copy.deepcopy(state["state"])


STATE = {"policy": "policy", "value": "value", "vf_optimizer": "vf_optimizer",  # key: the
         "obs_norm": "obs_norm", "return_norm": "reward_scaler.norm"}  # state_dict's owner


def command():
    """How this file was started, for the commands it suggests: ``trpo-ou`` (pip install .)
    or the script itself (also when another script calls train())."""
    return "trpo-ou" if os.path.basename(sys.argv[0]) == "trpo-ou" else "python trpo_ou.py"


def first_line(e):
    """An exception's message, cut to its first line (torch's run to many)."""
    return (str(e).strip() or type(e).__name__).splitlines()[0]


def sampler_state(sampler):
    """One Sampler's part of a checkpoint: its env, observation, noises and the episode in
    progress (its reward scaling's sum is the Trainer's, added by state_of)."""
    noise = sampler.policy_noise
    return {"env": get_env_state(sampler.env), "obs": sampler.obs, "eps": noise.eps,
            "colored": noise.colored and noise.colored.state_dict(),
            "explore": sampler.explore.state_dict(),
            "episode": (sampler.episode_return, sampler.episode_length)}


def load_sampler(sampler, saved):
    """Put a Sampler back where sampler_state found it; returns its reward scaling's sum."""
    set_env_state(sampler.env, saved["env"])
    sampler.obs = saved["obs"]
    sampler.episode_return, sampler.episode_length, running = saved["episode"]
    # eps continues the episode in progress (a checkpoint holds the last episode's when none
    # is in progress)
    sampler.policy_noise.eps = saved["eps"] if sampler.episode_length else None
    if sampler.policy_noise.colored:  # the sequence and the position in it
        sampler.policy_noise.colored.load_state_dict(saved["colored"])
    sampler.explore.load_state_dict(saved["explore"])
    return running


def samplers_of(sampler):
    return sampler.samplers if isinstance(sampler, Segments) else [sampler]


def state_of(trainer):
    """What checkpoint.pt holds: all that continues the run bit for bit. Its "sampler" is one
    Sampler's state with the rng's, or at --workers N the rng's and each worker's."""
    s = trainer.sampler
    parts, rng = ((s.saved, s.rng_state()) if isinstance(s, Workers) else
                  ([sampler_state(x) for x in samplers_of(s)], trainer.rng.bit_generator.state))
    parts = [{**part, "episode": (*part["episode"], running)}
             for part, running in zip(parts, trainer.reward_scaler.running, strict=True)]
    return {"config": dataclasses.asdict(trainer.cfg),
            **{key: operator.attrgetter(owner)(trainer).state_dict()
               for key, owner in STATE.items()},
            "sampler": {**parts[0], "rng": rng} if len(parts) == 1 else
                       {"rng": rng, "workers": parts},
            "counters": (trainer.iteration, trainer.agent_steps, trainer.episodes,
                         trainer.time_s, trainer.next_eval)}


def load_state(trainer, state):
    """Put ``trainer`` back where ``state_of`` found it (KeyError, ... when it does not fit)."""
    for key, owner in STATE.items():
        operator.attrgetter(owner)(trainer).load_state_dict(state[key])
    saved, samplers = state["sampler"], samplers_of(trainer.sampler)
    parts = saved["workers"] if len(samplers) > 1 else [saved]
    if len(parts) != len(samplers):
        raise ValueError(f"it holds {len(parts)} workers' states, the run has {len(samplers)}")
    trainer.reward_scaler.running = [load_sampler(s, part) for s, part in zip(samplers, parts)]
    trainer.rng.bit_generator.state = saved["rng"]
    (trainer.iteration, trainer.agent_steps, trainer.episodes, trainer.time_s,
     trainer.next_eval) = state["counters"]


# ------------------------------------ collection in other processes: --workers, --overlap
class WorkerDied(UserError):
    """A collecting process ended or failed: the run stops (its last checkpoint is whole)."""


def use_overlap(overlap):
    """--overlap as given, else on where this process may use two cores, on Linux (forking a
    process that holds macOS system frameworks is not safe there: --overlap risks it)."""
    if overlap is not None:
        return overlap
    return sys.platform.startswith("linux") and len(os.sched_getaffinity(0)) >= 2


class Feed:
    """A worker's stand-in for its PolicyNoise's rng: the draws its parent made for the
    segment, from the one rng, in the order a single process makes them."""
    draws = None

    def standard_normal(self, shape):
        if self.draws is None or self.draws.shape != tuple(shape):
            raise ValueError(f"no policy noise of shape {tuple(shape)} came with the job")
        return self.draws


def ignore_stops(parent):
    """A worker's start: stop signals (blocked since the fork) ignored, as a stop is the
    parent's, which then ends its workers; on Linux, death with the parent (even after its
    kill -9). Returns False if the parent is gone already."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    with contextlib.suppress(OSError, AttributeError):
        import ctypes
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: die with the parent
    return os.getppid() == parent


def collect_worker(conn, out, sampler, policy, obs_norm, parent):
    """A collection worker's life, in a fork of the run's process: per job (the policy's
    weights, obs_norm's state, the noise draws, n) one segment of n steps, its Batch copied
    into ``out`` (arrays in memory shared with the parent: no pickling of the bulk), and
    (returns, lengths, sampler_state) or an error's line sent back. It ends at None or when
    the parent's end of the pipe closes."""
    if not ignore_stops(parent):
        return
    feed = sampler.policy_noise.rng = Feed()
    while (job := conn.recv()) is not None:
        weights, norm, feed.draws, n = job
        try:
            policy.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
            obs_norm.load_state_dict(norm)
            batch, returns, lengths = sampler.collect(policy, obs_norm, n)
            for shared, array in zip(out, batch):
                shared[...] = array
            reply = pickle.dumps((returns, lengths, sampler_state(sampler)))
        except Exception as e:  # noqa: BLE001 (the env's own error, say: the parent stops with it)
            reply = pickle.dumps(f"{type(e).__name__}: {first_line(e)}")
        conn.send_bytes(reply)


def critic_worker(conn, obs, returns, trainer, parent):
    """The critic's process, a fork of the run's: per job (the epochs' minibatch orders) the
    critic's fit (Trainer.fit_critic) on the batch the parent wrote into ``obs`` and
    ``returns`` (shared memory), then the value net's and its optimizer's state sent back,
    as numpy arrays, for the parent to load: the two stay the same after every fit."""
    if not ignore_stops(parent):
        return
    obs_t, returns_t = torch.from_numpy(obs), torch.from_numpy(returns)
    while (orders := conn.recv()) is not None:
        try:
            Trainer.fit_critic(trainer, obs_t, returns_t, orders)
            reply = pickle.dumps(tensors_as(np.asarray, {
                "value": trainer.value.state_dict(),
                "optimizer": trainer.vf_optimizer.state_dict()}))
        except Exception as e:  # noqa: BLE001 (a fault of the fit: the parent stops with it)
            reply = pickle.dumps(f"{type(e).__name__}: {first_line(e)}")
        conn.send_bytes(reply)


def tensors_as(convert, x):
    """``x`` (dicts, lists, tuples) with each tensor, or numpy array, converted: a state_dict
    sent between the processes as plain numpy (tensors_as(np.asarray, ...)), and back."""
    if isinstance(x, dict):
        return {k: tensors_as(convert, v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(tensors_as(convert, v) for v in x)
    return convert(x) if isinstance(x, (torch.Tensor, np.ndarray)) else x


def close_inherited(keep):
    """In a fresh fork: close every file descriptor but stdin, stdout, stderr and ``keep``,
    so that the parent's files (its run lock: a flock lasts while any copy is open) end with
    the parent, whatever this process is doing then."""
    try:
        fds = [int(fd) for fd in os.listdir("/dev/fd")]  # Linux and macOS
    except OSError:  # no /dev/fd here: every number up to the limit
        os.closerange(3, keep)
        os.closerange(keep + 1, os.sysconf("SC_OPEN_MAX"))
        return
    for fd in fds:
        if fd > 2 and fd != keep:
            with contextlib.suppress(OSError):
                os.close(fd)


def shared_arrays(shapes, dtype):
    """Arrays of ``shapes`` in one anonymous mmap: shared with the processes forked after."""
    sizes, item = [math.prod(shape) for shape in shapes], np.dtype(dtype).itemsize
    memory, offsets = mmap.mmap(-1, max(1, item * sum(sizes))), np.cumsum([0, *sizes])
    return [np.frombuffer(memory, dtype, size, item * offset).reshape(shape)
            for shape, size, offset in zip(shapes, sizes, offsets)]


class Workers:
    """The Trainer's sampler at --workers N or with --overlap: each of its Samplers in a
    forked process of its own, collecting what Segments (or the Sampler) would in this
    process, so the rows are the same; the i.i.d. policy noise is drawn here, from the one
    rng, in the same order. One more process fits the critic (the Trainer's fit_critic is
    this one's) while this one takes the TRPO step, which needs only the advantages; ready()
    takes the fitted critic back. With ``overlap``, ready() first sends the next batch's
    jobs, so the envs step while this process evaluates and saves (the batch needs the
    policy and obs_norm, not the critic); without, ``collect`` sends them. ``saved`` holds
    each Sampler's state after the last batch handed out: a checkpoint's (the workers may be
    a batch further). ``close`` ends the processes and puts that state back in this one's."""

    def __init__(self, trainer, overlap):
        self.trainer, self.overlap, self.pending, self.rng_saved = trainer, overlap, None, None
        self.died, self.fitting = None, False  # died: a WorkerDied for the next collect
        self.samplers = samplers_of(trainer.sampler)
        self.saved = [sampler_state(s) for s in self.samplers]
        n, size = trainer.cfg.batch_steps, trainer.cfg.batch_steps // len(self.samplers)
        obs_dim, act_dim = (trainer.eval_env.observation_space.shape[0],
                            trainer.policy.log_std.shape[0])
        shapes = Batch((size, obs_dim), (size, act_dim), (size,), (size, obs_dim),
                       (size,), (size,), (size,))
        self.colored = trainer.cfg.policy_noise_beta > 0  # its own generators: no draws here
        self.pids, self.conns, self.shared = [], [], []
        parent = os.getpid()
        try:
            for sampler in self.samplers:
                out = Batch(*shared_arrays(shapes, np.float64))
                self.shared.append(out)
                self.fork(lambda conn, s=sampler, out=out: collect_worker(
                    conn, out, s, trainer.policy, trainer.obs_norm, parent))
            self.batch_obs, self.batch_returns = shared_arrays([(n, obs_dim), (n,)], np.float32)
            self.fork(lambda conn: critic_worker(conn, self.batch_obs, self.batch_returns,
                                                 trainer, parent))
            trainer.fit_critic = self.fit_critic  # this Trainer's, until close()
        except BaseException:
            self.close()
            raise

    def fork(self, work):
        """A forked process that runs ``work(its end of a pipe)``, then exits."""
        ours, theirs = multiprocessing.Pipe()
        stops = {signal.SIGINT, signal.SIGTERM}
        signal.pthread_sigmask(signal.SIG_BLOCK, stops)  # until the pid is ours to end
        try:
            pid = os.fork()
            if pid == 0:  # the worker: it never returns into the caller's code
                code = 0
                try:
                    close_inherited(keep=theirs.fileno())  # the run lock's among them
                    work(theirs)
                except EOFError:  # the parent's end closed: the run is over
                    pass
                except BaseException as e:  # noqa: BLE001 (said, if the parent still listens)
                    code = 1
                    with contextlib.suppress(BaseException):
                        theirs.send(f"{type(e).__name__}: {first_line(e)}")
                finally:
                    os._exit(code)
            self.pids.append(pid)
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, stops)
        theirs.close()
        self.conns.append(ours)

    def name(self, i):
        n = len(self.samplers)
        return f"collection worker {i + 1} of {n}" if i < n else "the critic's process"

    @property
    def warmup_steps_taken(self):  # [OU] as of the batches handed out
        return sum(s["env"]["warmup"]["counts"][0] for s in self.saved if s["env"]["warmup"])

    def rng_state(self):
        """The rng's state after the last batch handed out and its critic's orders."""
        return self.rng_saved if self.pending else self.trainer.rng.bit_generator.state

    def fit_critic(self, obs, returns, orders):  # started; ready() takes it back
        self.batch_obs[...], self.batch_returns[...] = obs.numpy(), returns.numpy()
        self.fitting = True
        self.talk(len(self.samplers), self.conns[-1].send, orders)

    def ready(self, policy, obs_norm):
        cfg = self.trainer.cfg
        if self.overlap and self.trainer.env_steps < cfg.total_steps:  # a next batch
            try:
                self.send(policy, obs_norm, cfg.batch_steps)
            except WorkerDied as e:  # said at the next collect: this iteration's row first
                self.died = e
        if self.fitting:  # the critic this iteration's row and the next GAE need
            reply = self.talk(len(self.samplers), self.conns[-1].recv)
            self.fitting = False
            if isinstance(reply, str):
                raise WorkerDied(f"{self.name(len(self.samplers))} failed: {reply}")
            state = tensors_as(torch.from_numpy, reply)
            self.trainer.value.load_state_dict(state["value"])
            self.trainer.vf_optimizer.load_state_dict(state["optimizer"])

    def send(self, policy, obs_norm, n):
        self.rng_saved = self.trainer.rng.bit_generator.state  # before the batch's draws,
        self.pending = n  # which close() undoes if the batch is never handed out
        weights = {k: v.detach().numpy().copy() for k, v in policy.state_dict().items()}
        draws = (None if self.colored else
                 self.trainer.rng.standard_normal((n, policy.log_std.shape[0])))
        size = n // len(self.samplers)
        for i in range(len(self.samplers)):
            job = (weights, obs_norm.state_dict(),
                   None if draws is None else draws[i * size:(i + 1) * size], size)
            self.talk(i, self.conns[i].send, job)

    def collect(self, policy, obs_norm, n):
        if n != self.trainer.cfg.batch_steps:  # the size of the shared memory
            raise ValueError(f"Workers collect batches of {self.trainer.cfg.batch_steps} "
                             f"steps, not {n}")
        if self.died:
            raise self.died
        if not self.pending:
            self.send(policy, obs_norm, n)
        replies = [self.talk(i, self.conns[i].recv) for i in range(len(self.samplers))]
        for i, reply in enumerate(replies):
            if isinstance(reply, str):
                raise WorkerDied(f"{self.name(i)} failed: {reply}")
        self.saved, self.pending = [reply[2] for reply in replies], None
        return Segments.join([(out, *reply[:2]) for out, reply in  # join copies them out
                              zip(self.shared, replies)])

    def talk(self, i, call, *args):  # a pipe's call; a worker gone: one line
        try:
            return call(*args)
        except (EOFError, OSError):
            raise WorkerDied(f"{self.name(i)} (process {self.pids[i]}) "
                             f"{self.end_of(i)}") from None

    def end_of(self, i):
        for _ in range(100):  # its pipe closes as it dies: it is reaped a moment later
            with contextlib.suppress(ChildProcessError):
                pid, status = os.waitpid(self.pids[i], os.WNOHANG)
                if pid:
                    self.pids[i] = None
                    return (f"was killed by signal {os.WTERMSIG(status)}"
                            if os.WIFSIGNALED(status) else
                            f"exited with status {os.WEXITSTATUS(status)}")
            time.sleep(0.01)
        return "stopped answering"

    def close(self):
        """End the processes; this one goes on from the last batch handed out (a critic fit
        not taken back is dropped: the critic stays the last row's)."""
        self.trainer.__dict__.pop("fit_critic", None)
        for conn in self.conns:
            conn.close()
        for pid in filter(None, self.pids):
            with contextlib.suppress(ProcessLookupError, ChildProcessError):
                os.kill(pid, signal.SIGKILL)  # its state is ours already (saved)
                os.waitpid(pid, 0)
        self.pids, self.fitting = [], False
        for sampler, saved in zip(self.samplers, self.saved):
            load_sampler(sampler, {**saved, "episode": (*saved["episode"], None)})
        if self.pending:  # the draws of a batch never handed out: undone
            self.trainer.rng.bit_generator.state = self.rng_saved
        self.pending, self.shared = None, []  # the mmaps go with their last views


@contextlib.contextmanager
def collecting(trainer, overlap=None):
    """Within it, ``trainer`` collects in worker processes where --workers N > 1 or
    ``use_overlap(overlap)``, else in this one; after it, in this one again, from where the
    last batch it handed out left off."""
    if trainer.cfg.workers == 1 and not use_overlap(overlap):
        yield trainer
        return
    if not hasattr(os, "fork"):
        raise UserError("--workers and --overlap need os.fork (Linux, macOS); pass "
                        "--workers 1 --no-overlap")
    if not sys.platform.startswith("linux"):
        print("note: --workers and --overlap fork this process; outside Linux that is not "
              "known to be safe, and a worker outlives a kill -9 of the run until its segment "
              "ends", file=sys.stderr)
    plain = trainer.sampler
    trainer.sampler = workers = Workers(trainer, use_overlap(overlap))
    try:
        yield trainer
    finally:
        try:
            workers.close()
        finally:
            trainer.sampler = plain


# ----------------------------------------------------------- run directories, resume
CHECKPOINT_ERRORS = (OSError, EOFError, RuntimeError, KeyError, TypeError, ValueError,
                     AttributeError, IndexError, pickle.UnpicklingError)


class PlantedLink(UserError):
    """A write would follow a symbolic link planted where the run writes a file."""


def open_no_link(path, flags, mode):
    """open(path, mode) for writing, refusing a symbolic link at ``path`` (O_NOFOLLOW)."""
    try:
        fd = os.open(path, flags | getattr(os, "O_NOFOLLOW", 0), 0o666)
    except OSError as e:
        if e.errno == errno.ELOOP or os.path.islink(path):
            raise PlantedLink(f"{path} is a symbolic link: refused, nothing is written "
                              "through it; remove the link") from None
        raise
    return os.fdopen(fd, mode, **({} if "b" in mode else {"newline": ""}))


def atomic_write(path, write, mode="w"):
    """write(f) into a temporary, renamed over ``path``: a crash never leaves a half file, a
    failed write (a full disk) leaves ``path`` as it was, and its OSError names ``path``.
    A symbolic link planted as the temporary is refused (PlantedLink), never followed."""
    tmp = f"{path}.tmp"
    try:
        with open_no_link(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode) as f:
            write(f)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as e:  # torch.save wraps a full disk's OSError in one
        if not isinstance(error := e if isinstance(e, OSError) else e.__context__, OSError):
            raise
        if error.filename in (None, tmp):
            error.filename, error.filename2 = path, None
        raise error from None
    finally:
        if os.path.exists(tmp) and not os.path.islink(tmp):  # a planted link is left to its owner
            os.remove(tmp)


def saved_config(saved):
    """The Config of a saved dict (config.json, a checkpoint's): a file older than the named
    sets of defaults ran at v1; a setting since dropped (checkpoint_every) is left out."""
    names = {f.name for f in dataclasses.fields(Config)}
    return Config(**{"defaults": "v1", **{k: v for k, v in saved.items() if k in names}})


NUMERIC = "fiub"  # the dtype kinds a checkpoint's numpy arrays may have: no objects


def checkpoint_types():
    """What torch's safe loader may rebuild in a checkpoint beyond tensors, numbers, strings,
    lists and dicts: numpy arrays and scalars of float and integer dtypes (normaliser, noise
    and RNG states) and MuJoCo's MjData (the simulator state, from bytes that MuJoCo's own
    code parses). Each rebuilds data; none is a function to call."""
    types = [np.ndarray, np.dtype, np._core.multiarray._reconstruct, np._core.multiarray.scalar,
             *(type(np.dtype(c)) for c in "fdqi")]
    with contextlib.suppress(ImportError):
        import mujoco
        types.append(mujoco.MjData)
    return types


def non_numeric(x):
    """The first numpy array or scalar in ``x`` (dicts, lists, tuples) whose dtype is not
    numeric, e.g. an object array rebuilt by the safe loader; None if there is none."""
    if isinstance(x, dict):
        x = list(x.values())
    if isinstance(x, (list, tuple)):
        return next((bad for v in x if (bad := non_numeric(v)) is not None), None)
    return x if isinstance(x, (np.ndarray, np.generic)) and x.dtype.kind not in NUMERIC else None


def load_checkpoint(path):
    """The checkpoint dict of a checkpoint file or run directory, and its Config. It is read
    by torch's safe loader (weights_only): a file that asks to build anything else, a
    pickle payload that would run code among them, is refused and nothing of it runs."""
    if os.path.isdir(path) and not os.path.normpath(path).endswith(".pt"):  # a run directory
        path = os.path.join(path, "checkpoint.pt")
    if not os.path.isfile(path):
        raise UserError(f"no checkpoint at {path}" + (": it is a folder" * os.path.isdir(path)))
    bad = None
    try:  # torch.load checks no CRC: a flipped bit would load as a changed number
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                bad = zf.testzip()
        else:  # torch's legacy format is a pickle: anything else is no checkpoint at all
            with open(path, "rb") as f:
                if f.read(1) != b"\x80":
                    raise UserError(f"{path} is not a checkpoint (trpo_ou.py writes a zip "
                                    "archive of torch's, RUN_DIR/checkpoint.pt)")
    except (zipfile.BadZipFile, EOFError, ValueError) as e:
        bad = f"its archive ({e})"
    except OSError as e:
        raise UserError(f"cannot read {path}: {e.strerror or e}") from None
    if bad is not None:
        raise UserError(f"damaged checkpoint {path}: {bad} fails its checksum; nothing of it "
                        "was used") from None
    try:
        with torch.serialization.safe_globals(checkpoint_types()), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's on foreign pickles: the error says it
            ckpt = torch.load(path, weights_only=True)
    except CHECKPOINT_ERRORS as e:
        if names := re.findall(r"GLOBAL (\S+)", str(e)):  # the safe loader's refusal
            raise UserError(f"refused {path}: it asks to build {names[0]}, which no checkpoint "
                            "holds (it may be code to run); nothing of it was run") from None
        if "WeightsUnpickler error:" in str(e):  # the safe loader's refusal of another kind
            why = str(e).split("WeightsUnpickler error:")[1].strip().splitlines()[0]
            if "but got " in why:
                raise UserError(f"refused {path}: it asks to build {why.split('but got ')[-1]}"
                                ", which no checkpoint holds; nothing of it was run") from None
            raise UserError(f"damaged or foreign checkpoint {path}: the safe loader refused it "
                            f"({why.rstrip('.')}); nothing of it was run") from None
        raise UserError(f"damaged or foreign checkpoint {path}: {first_line(e)}") from None
    if (bad := non_numeric(ckpt)) is not None:
        raise UserError(f"refused {path}: it holds a numpy array of dtype {bad.dtype}, which no "
                        "checkpoint holds")
    try:
        cfg = saved_config(ckpt["config"])
        ckpt["policy"], ckpt["obs_norm"], ckpt["counters"]  # present?
        check_config(cfg)  # the settings it would run with
    except UserError as e:
        raise UserError(f"checkpoint {path} holds a bad setting: {e}") from None
    except CHECKPOINT_ERRORS as e:
        raise UserError(f"damaged or foreign checkpoint {path}: {type(e).__name__}: "
                        f"{first_line(e)}") from None
    return ckpt, cfg


def versions():
    def version(name):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):  # else None
            return importlib.metadata.version(name)
    return {"python": sys.version.split()[0],
            **{name: version(name) for name in ("torch", "gymnasium", "mujoco", "numpy")}}


def code_version():
    """The git commit of this file's checkout, and whether its tracked files are unchanged."""
    def git(*args):
        return subprocess.run(["git", "-C", os.path.dirname(os.path.abspath(__file__)), *args],
                              capture_output=True, text=True, timeout=10, check=True).stdout
    try:
        return {"commit": git("rev-parse", "HEAD").strip(),
                "clean": git("status", "--porcelain", "--untracked-files=no").strip() == ""}
    except (OSError, subprocess.SubprocessError):  # pip-installed: the package's version
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            return {"commit": None, "clean": None,
                    "version": importlib.metadata.version("trpo-ou")}
        return {"commit": None, "clean": None, "version": None}


def resume_trainer(run_dir, total_steps=None):
    """The Trainer of the run in ``run_dir`` and the History of progress.csv up to its
    checkpoint (kept_history). ``total_steps`` gives it a new budget (to extend it)."""
    ckpt, cfg = load_checkpoint(os.path.join(run_dir, "checkpoint.pt"))
    try:  # config.json, a dict, whose settings must validate too
        with open(os.path.join(run_dir, "config.json")) as f:
            config = json.load(f)
        saved_config(config).validate()
    except (OSError, ValueError, TypeError, AttributeError) as e:
        raise UserError(f"{run_dir} has no readable config.json ({type(e).__name__}: {e})")
    if config.get("env") != cfg.env:
        raise UserError(f"checkpoint in {run_dir} is for {cfg.env}, the run for "
                        f"{config.get('env')}")
    said, saved = dataclasses.asdict(saved_config(config)), dataclasses.asdict(cfg)
    for name in saved:  # total_steps: config.json has the newest (--total-steps writes it first)
        if name != "total_steps" and said[name] != saved[name]:
            raise UserError(f"config.json in {run_dir} says --{name.replace('_', '-')} "
                            f"{said[name]!r}, its checkpoint {saved[name]!r}: the run trains "
                            f"with the checkpoint's; set config.json back to it")
    cfg.total_steps = max(cfg.total_steps, said["total_steps"])
    trainer = guarded_trainer(cfg, checked=True)  # by load_checkpoint
    try:
        load_state(trainer, ckpt)
    except (*CHECKPOINT_ERRORS, ImportError) as e:
        raise UserError(f"checkpoint in {run_dir} does not fit {cfg.env}: {first_line(e)}")
    history = kept_history(os.path.join(run_dir, "progress.csv"), trainer.iteration,
                           ckpt.get("progress"))
    if total_steps is not None and total_steps != cfg.total_steps:  # its own: nothing to do
        if total_steps <= trainer.env_steps:
            raise UserError(f"{run_dir} already has {trainer.env_steps:,} steps: "
                            "--total-steps must be more")
        cfg.total_steps = config["total_steps"] = total_steps  # the checkpoint gets it too
        atomic_write(os.path.join(run_dir, "config.json"), lambda f: json.dump(config, f, indent=2))
    return trainer, history


def csv_line(row):
    """One row of progress.csv as the text written for it (the header: a row of COLUMNS)."""
    buffer = io.StringIO()
    csv.DictWriter(buffer, COLUMNS).writerow(row)
    return buffer.getvalue()


HEADER = csv_line(dict(zip(COLUMNS, COLUMNS)))


class History(NamedTuple):
    """What a resume keeps of progress.csv: its text (the header and one row per
    checkpointed iteration) and the lines to say about it (dropped or rebuilt rows)."""
    text: str
    notes: list


def kept_history(progress, iterations, saved=None):
    """progress.csv's history up to iteration ``iterations``, the checkpoint's. A checkpoint
    carries its rows' text (``saved``): the file must begin with it; one that does not is
    kept aside as progress.csv.damaged and rebuilt from the checkpoint. An older checkpoint
    carries none: the file must hold one whole row for each iteration 1..k, else it is
    refused, naming its first bad line. Rows after the checkpoint are dropped (recomputed)."""
    try:
        with open(progress, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        data = None
    except OSError as e:
        raise UserError(f"cannot read {progress} ({e.strerror or e}): a resume needs its rows "
                        "up to the checkpoint") from None
    notes, later = [], 0
    if saved is not None:
        if data is not None and data.startswith(saved.encode()):
            later = data[len(saved):].count(b"\n") + (not data.endswith(b"\n"))
        else:
            have = [] if data is None else data.split(b"\n")
            first = next((i + 1 for i, line in enumerate(saved.encode().split(b"\n"))
                          if i >= len(have) or have[i] != line), 1)
            aside = keep_aside(progress, data)
            notes.append(f"{progress} " + ("was missing" if data is None else
                         f"differed from the checkpoint's rows from line {first} on (a copy "
                         f"is kept as {aside})") + f": rebuilt from checkpoint.pt, iterations "
                         f"1-{iterations}")
        text = saved
    else:
        text, later = old_history(progress, data, iterations)
    if later:
        notes.append(f"dropped {plural(later, 'row')} of {progress} after iteration "
                     f"{iterations}, the checkpoint's: they are recomputed")
    return History(text, notes)


def old_history(progress, data, iterations):
    """(text, rows after the checkpoint) of a progress.csv whose checkpoint carries no rows
    (one of an older version): each of rows 1..k must be whole, or it is refused."""
    def refuse(line, why):
        raise UserError(f"{progress} line {line} is damaged ({why}); the checkpoint holds "
                        f"iterations 1-{iterations}: restore the file from a copy, or start the "
                        "run again with --overwrite; it is left as it was")
    if data is None:
        refuse(1, "the file is missing")
    try:
        lines = data.decode("utf-8").split("\n")
    except UnicodeDecodeError as e:
        refuse(data[:e.start].count(b"\n") + 1, "not UTF-8 text")
    header = next(csv.reader([lines[0]]), [])
    unknown = ", ".join(sorted(set(header) - set(COLUMNS)))
    if "iteration" not in header or unknown:
        why = (f"it has columns trpo_ou.py does not write ({unknown})" if "iteration" in header
               else "its header has no iteration column")
        raise UserError(f"{progress} is damaged or not trpo_ou.py's: {why}; it is left as it "
                        "was")
    rows = []
    for i in range(1, iterations + 1):
        if i >= len(lines) or not lines[i]:
            refuse(i + 1, f"iteration {i} is missing")
        fields = next(csv.reader([lines[i]]), [])
        row = dict(zip(header, fields))
        if len(fields) != len(header) or "\0" in lines[i]:
            refuse(i + 1, f"{len(fields)} fields, not {len(header)}")
        if row["iteration"] != str(i):
            refuse(i + 1, f"iteration {row['iteration']!r} where {i} belongs")
        if not all(v == "" or number(v) for v in fields):
            refuse(i + 1, "a field that is not a number")
        rows.append(row)
    later = sum(1 for line in lines[iterations + 1:] if line)
    return HEADER + "".join(csv_line(r) for r in rows), later


def number(text):
    with contextlib.suppress(ValueError):
        return math.isfinite(float(text)) or text.lower() in ("nan", "inf", "-inf")
    return False


def keep_aside(progress, data):
    """A copy of ``data``, progress.csv's damaged bytes, beside it: its name."""
    if data is None:
        return None
    for k in itertools.count():
        aside = f"{progress}.damaged" + (f".{k}" if k else "")
        if not os.path.lexists(aside):
            atomic_write(aside, lambda f: f.write(data), "wb")
            return aside


class InUse(UserError):
    """Another process holds the run directory's lock."""


def lock_run_dir(run_dir):
    """Make ``run_dir`` this process's alone: an exclusive flock on run_dir/run.lock, which
    names the writer's PID. The OS drops it when the process ends, kill -9 included, so it
    is never stale. A run that experiments/reproduce.py starts gets that script's locked
    open file as TRPO_OU_LOCK_FD, and takes the same lock again. Returns the open file (the
    lock lasts while it is open), or None where there is no flock (Windows: one writer is
    then the user's care) or no run.lock can be made (a folder no one can write in)."""
    try:
        import fcntl
    except ImportError:
        return None
    path, inherited = os.path.join(run_dir, "run.lock"), os.environ.get("TRPO_OU_LOCK_FD", "")
    f = None
    with contextlib.suppress(OSError, ValueError):  # not that file after all: lock afresh
        if inherited.isdigit() and os.path.samestat(os.fstat(int(inherited)), os.stat(path)):
            f = os.fdopen(int(inherited), "a+", closefd=False)
    given = f is not None
    if not given:
        try:
            f = open_no_link(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, "a+")
        except PlantedLink:
            raise
        except OSError:  # a read-only folder: a run.lock there still locks, read-only
            try:
                f = open_no_link(path, os.O_RDONLY, "r")
            except PlantedLink:
                raise
            except OSError:
                return None
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        owner = f.read().strip() or "unknown"
        f.close()
        raise InUse(f"{run_dir} is in use by process {owner}: a run directory has one "
                    "writer; wait for it to end, or stop it") from None
    except OSError as e:  # a filesystem without flock (Lustre without -o flock), ...
        f.close()
        raise UserError(f"cannot lock {path}: {e.strerror or e}") from None
    if not given:  # reproduce.py names its run's PID itself
        with contextlib.suppress(OSError):  # best effort: the PID only names the holder
            f.truncate(0)
            f.write(f"{os.getpid()}\n")
            f.flush()
    return f


def open_run(cfg, run_dir, resume, overwrite, total_steps):
    """Load the run in ``run_dir`` to resume it (``total_steps``: a new budget), or start a
    new one there (config.json), holding its lock. Returns (trainer, the rows of
    progress.csv it keeps, the lock's open file)."""
    config_path, ckpt_path, progress = (os.path.join(run_dir, name) for name in
                                        ("config.json", "checkpoint.pt", "progress.csv"))
    if os.path.exists(run_dir) and not os.path.isdir(run_dir):
        raise UserError(f"{run_dir} is not a directory")
    if resume:
        if not os.path.isdir(run_dir):
            raise UserError(f"no run directory {run_dir}")
        # the lock first where a run is (in its first iteration it has no checkpoint yet);
        # a folder without one is left as it was
        has_run = os.path.exists(ckpt_path) or os.path.exists(config_path)
        lock = lock_run_dir(run_dir) if has_run else None
        try:
            if not os.path.exists(ckpt_path):
                raise UserError(f"no checkpoint.pt in {run_dir} to resume" + (
                    ": it stopped in its first iteration; start it again with its flags and "
                    "--overwrite" if os.path.exists(config_path) else ""))
            return (*resume_trainer(run_dir, total_steps), lock)
        except BaseException:
            if lock:
                lock.close()
            raise
    trainer = guarded_trainer(cfg)  # the settings are checked before anything is written
    os.makedirs(os.path.dirname(os.path.abspath(run_dir)), exist_ok=True)
    try:  # of two runs started at once on a new folder, one makes it: mkdir is atomic
        os.mkdir(run_dir)
        created = True
    except FileExistsError:
        created = False
    lock, in_use = None, False
    try:
        try:
            lock = lock_run_dir(run_dir)
        except InUse:  # it lost the folder to another run, which may have made it
            in_use = True
            raise
        old = [path for path in (ckpt_path, progress) if os.path.exists(path)]
        if old and not overwrite:
            raise UserError(f"{run_dir} already holds a run: " + (
                "--resume it, or pass --overwrite" if ckpt_path in old else
                "it stopped in its first iteration; pass --overwrite to start it again"))
        for path in old:  # --overwrite: none of the old run
            os.remove(path)
        config = {**dataclasses.asdict(cfg), "variant": cfg.variant, "versions": versions(),
                  "code": code_version()}
        atomic_write(config_path, lambda f: json.dump(config, f, indent=2))
    except BaseException:  # a full disk, say: no empty run directory is left behind
        if created and not in_use:  # the lock file goes while still held: no one else
            # has it (a run that lost the lock to another leaves the winner's folder alone)
            with contextlib.suppress(OSError):
                os.remove(os.path.join(run_dir, "run.lock"))
            with contextlib.suppress(OSError):
                os.rmdir(run_dir)
        if lock:
            lock.close()
        raise
    say(f"training {cfg.variant} on {cfg.env}, seed {cfg.seed}, for {cfg.total_steps:,} "
          f"steps into {run_dir}")
    return trainer, History(HEADER, []), lock


class StopRequested(Exception):
    """A stop signal arrived (SIGINT, SIGTERM); args[0] is its number."""


def train(cfg, run_dir, resume=False, overwrite=False, quiet=False, total_steps=None,
          overlap=None):
    """Train into ``run_dir`` (config.json, progress.csv, checkpoint.pt after each iteration);
    or with ``resume`` continue the run there, to ``total_steps`` if given. One process
    writes a run directory at a time (``lock_run_dir``). ``overlap``: see ``collecting``.
    Returns the Trainer."""
    trainer, history, lock = open_run(cfg, run_dir, resume, overwrite, total_steps)
    with lock or contextlib.nullcontext():
        return train_locked(trainer, history, run_dir, quiet, overlap)


def train_locked(trainer, history, run_dir, quiet, overlap=None):
    cfg, steps, saved = trainer.cfg, trainer.env_steps, trainer.iteration  # saved: checkpointed
    progress, ckpt_path = (os.path.join(run_dir, n) for n in ("progress.csv", "checkpoint.pt"))
    for note in history.notes:  # rows dropped or rebuilt
        print(note, file=sys.stderr)

    def kept():  # what a stopped run keeps, and how to go on
        return (f"checkpoint.pt holds its last whole iteration; continue with: {command()} "
                f"--resume {shlex.quote(run_dir)}" if os.path.exists(ckpt_path) else
                "there is no checkpoint yet; start it again with --overwrite")

    def written(write, *args):  # a failed write (a full disk): one line, and what is kept
        try:
            write(*args)
        except OSError as e:  # the fix: free space, or what the error says
            fix = "free space; " if e.errno in (errno.ENOSPC, errno.EDQUOT) else ""
            raise UserError(f"{e.strerror or e} while writing {e.filename or progress}; nothing "
                            f"already written is lost: {fix}{kept()}") from None

    if saved and steps >= cfg.total_steps:
        if history.notes:  # its history rebuilt
            written(atomic_write, progress, lambda f: f.write(history.text))
        say(f"{run_dir} is finished ({steps:,} of {cfg.total_steps:,} steps); extend it "
              f"with --resume {shlex.quote(run_dir)} --total-steps N")
        return trainer
    if saved:
        say(f"resuming {run_dir}: {steps:,} of {cfg.total_steps:,} steps done, "
              f"{cfg.total_steps - steps:,} left")
    # A stop signal ends the run at once, wherever it is (a second one then does nothing),
    # but while a row and its checkpoint are being written it waits for both: progress.csv
    # then has a row per checkpointed iteration. (After a kill -9 between the two, a resume
    # drops the rows after the checkpoint.)
    previous, stop, saving = {}, [], []

    def on_signal(signum, frame):
        if not stop:
            stop.append(signum)
            if not saving:
                raise StopRequested(signum)

    history = [history.text]  # progress.csv's text so far, which each checkpoint carries

    def save(f, row):  # the row, flushed before its checkpoint
        saving.append(row)
        try:
            line = csv_line(row)
            written(lambda: (f.write(line), f.flush()))
            history.append(line)
            state = {**state_of(trainer), "progress": "".join(history)}
            written(atomic_write, ckpt_path, functools.partial(torch.save, state), "wb")
        finally:
            saving.clear()
        if stop:
            raise StopRequested(stop[0])
    try:
        previous.update((s, signal.signal(s, on_signal)) for s in (signal.SIGINT, signal.SIGTERM))
        if PENDING:  # a signal before this one took over, swallowed on its way (by an import)
            raise StopRequested(PENDING[0])
        written(atomic_write, progress, lambda f: f.write(history[0]))  # the rest is redone
        with (open_no_link(progress, os.O_WRONLY | os.O_APPEND, "a") as f,
              collecting(trainer, overlap)):
            t0, accepted, nonfinite = time.perf_counter(), False, []
            for row in trainer.run():
                save(f, row)
                accepted = accepted or row["accepted"]
                if row["nonfinite"] or not math.isfinite(row["value_loss"]):
                    nonfinite.append(row["iteration"])
                    if len(nonfinite) == 1:  # as it happens, once; the run goes on
                        print(f"warning: iteration {row['iteration']} has non-finite values "
                              f"(nonfinite {row['nonfinite']}, value_loss "
                              f"{row['value_loss']:g}): its TRPO step is rejected, its critic "
                              "fit skipped or diverged; check --vf-lr and the other scales",
                              file=sys.stderr, flush=True)
                if not quiet:  # the speed of the whole session, not of the last iteration
                    rate = (trainer.env_steps - steps) / (time.perf_counter() - t0)
                    say(progress_line(row, cfg, rate), flush=True)
    except StopRequested as e:
        print(f"stopped by signal {e.args[0]}; {kept()}", file=sys.stderr)
        raise SystemExit(128 + e.args[0])
    except WorkerDied as e:
        raise UserError(f"{e}; {kept()}") from None
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    say(f"finished {run_dir}: final evaluation return {row['eval_return']:.1f}, the mean of "
          f"{plural(cfg.eval_episodes, 'episode')} from eval seeds {cfg.eval_seed}+ (--eval "
          f"scores 10 by default), {trainer.time_s / 60:.1f} min of training; watch it: "
          f"{command()} --eval {shlex.quote(run_dir)}")
    if nonfinite:
        print(f"note: {plural(len(nonfinite), 'iteration')} of this session had non-finite "
              f"values, the first {nonfinite[0]} (progress.csv: nonfinite, value_loss)",
              file=sys.stderr)
    if not accepted:  # a policy that never changed: say so, beside the numbers
        print("note: no TRPO step of this session was accepted (its rows of progress.csv: "
              "accepted 0), so the policy did not change: check its settings", file=sys.stderr)
    return trainer


def say(*args, **kwargs):
    """print, but a closed stdout (``| head``) is no failure: the run goes on quietly."""
    try:
        print(*args, **kwargs)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit


def progress_line(row, cfg, rate):
    """One iteration's line; ``rate``: the steps per second the time left is estimated at."""
    fmt = lambda v: f"{v:8.1f}" if v != "" else "       -"
    left = (cfg.total_steps - row["env_steps"]) / max(rate, 1e-9)
    return (f"it {row['iteration']:4d}  steps {row['env_steps']:8d}  "
            f"train {fmt(row['train_return'])}  eval {fmt(row['eval_return'])}  "
            f"kl {row['kl']:.4f}  {row['fps']:6.0f} steps/s  left {max(left, 0) / 60:5.1f} min")


def plural(n, word):
    return f"{n} {word}{'' if n == 1 else 's'}"


# ------------------------------------------------------------------- watch a policy
def load_policy(path):
    """(config, policy, obs_norm) of a checkpoint file or run directory."""
    ckpt, cfg = load_checkpoint(path)
    try:
        obs_dim, act_dim = len(ckpt["obs_norm"]["mean"]), len(ckpt["policy"]["log_std"])
        policy = GaussianPolicy(obs_dim, act_dim, cfg.hidden_sizes)
        policy.load_state_dict(ckpt["policy"])
    except CHECKPOINT_ERRORS as e:
        raise UserError(f"damaged policy in checkpoint {path}: {first_line(e)}") from None
    obs_norm = RunningNorm(obs_dim, cfg.obs_clip, cfg.norm_obs)
    obs_norm.load_state_dict(ckpt["obs_norm"])
    return cfg, policy, obs_norm


def watch(path, episodes=None, video=None):
    """Score a saved policy as the run evaluated it; film its first episode into the GIF
    ``video`` if given. ``episodes``: 10, or 1 with a video (only the first is filmed)."""
    episodes = (1 if video else 10) if episodes is None else episodes
    if not 0 < episodes <= CAPS["eval_episodes"]:
        raise UserError(f"--episodes must be in [1, {CAPS['eval_episodes']:,}], got {episodes}")
    if video and not video.endswith(".gif"):
        raise UserError(f"--video must end in .gif, got {video}")
    if video and not os.path.isdir(folder := os.path.dirname(os.path.abspath(video))):
        raise UserError(f"--video {video}: its folder " + ("is a file" if os.path.exists(folder)
                        else "does not exist"))  # before the filming
    if video and not os.access(folder, os.W_OK):  # a read-only mount too, even for root
        raise UserError(f"--video {video}: its folder cannot be written")
    cfg, policy, obs_norm = load_policy(path)
    if video and sys.platform.startswith("linux") and not os.environ.get("MUJOCO_GL"):
        os.environ["MUJOCO_GL"] = "egl"  # off-screen: no display needed (unset or empty)
    env = make_env(cfg.env, render_mode="rgb_array" if video else None)
    if (env.observation_space.shape[0], env.action_space.shape[0]) != \
            (len(obs_norm.mean), len(policy.log_std)):
        raise UserError(f"checkpoint {path} does not fit the spaces of {cfg.env}")
    renderer = getattr(env.unwrapped, "mujoco_renderer", None)
    if renderer is not None:  # Gymnasium 1.4's default free camera does not follow the robot
        import mujoco
        track = mujoco.mj_name2id(env.unwrapped.model, mujoco.mjtObj.mjOBJ_CAMERA, "track")
        renderer.camera_id = track if track != -1 else renderer.camera_id
    fps = env.metadata.get("render_fps", 30)
    every, frames = max(1, round(fps / 25)), []  # at most 25 frames/s: a small file

    def film(episode, t):  # render only the frames the file keeps (rendering is slow)
        if episode == 0 and t % every == 0:
            frames.append(env.render())
    try:
        with warnings.catch_warnings():  # GLFW warns before it fails (no display): one line
            warnings.filterwarnings("ignore", module="glfw")
            returns, lengths = evaluate(env, policy, obs_norm, episodes, cfg.eval_seed,
                                        film if video else None)
    except Exception as e:  # no EGL, no OSMesa, no pygame ...: with a video, rendering may fail
        if not video:
            raise
        gl = "osmesa" if os.environ.get("MUJOCO_GL") != "osmesa" else "egl"  # the other one
        hint = "" if isinstance(e, gym.error.DependencyNotInstalled) else f"; try MUJOCO_GL={gl}"
        message = f"rendering failed ({type(e).__name__}: {e}){hint}"
        hook, sys.unraisablehook = sys.unraisablehook, lambda _: None  # the half-made viewer's
        while e is not None:  # __del__ fails in turn: free it now, unheard
            e.__traceback__, e = None, e.__cause__ or e.__context__
        sys.unraisablehook = hook
        raise UserError(message) from None
    if episodes == 1:
        print(f"{cfg.env}: 1 episode, return {returns[0]:.1f}, length {lengths[0]}")
    else:
        print(f"{cfg.env}: {plural(episodes, 'episode')}, return {returns.mean():.1f} +- "
              f"{returns.std():.1f} (min {returns.min():.1f}, max {returns.max():.1f}), length "
              f"{lengths.mean():.0f} (min {lengths.min()}, max {lengths.max()})")
    if video:  # by Pillow (a matplotlib dependency), at half size; a failed write keeps
        from PIL import Image  # an older file whole
        images = [Image.fromarray(f).reduce(2) for f in frames]
        atomic_write(video, lambda f: images[0].save(f, format="GIF", save_all=True, loop=0,
                     append_images=images[1:], duration=1000 * every / fps), "wb")
        print(f"wrote {video} ({len(frames)} frames of a {lengths[0]}-step episode)")
    env.close()
    return returns, lengths


# ------------------------------------------------------------------------------- CLI
def count(text):
    """A whole-number flag value: 100000, 100_000 and 1e5 all mean 100,000."""
    with contextlib.suppress(ValueError):
        return int(text)  # exact, however long; int() reads 100_000 too
    with contextlib.suppress(ValueError, OverflowError):
        if (value := float(text)).is_integer():  # 1e5
            return int(value)
    raise argparse.ArgumentTypeError(f"not a whole number: {text!r}")


EVAL_FLAGS = {"eval", "episodes", "video"}  # what --eval takes
RESUME_FLAGS = {"resume", "total_steps", "quiet", "overlap"}  # what --resume takes


def a_path(text):
    """A path flag's value: any text but an empty one (which would mean the folder here)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    return text


HELP_GROUPS = {  # --help's groups: each Config field in one of them
    "the run": "defaults env seed total_steps workers",
    "TRPO": "batch_steps hidden log_std_init gamma gae_lambda max_kl damping cg_iters "
            "backtrack_iters backtrack_coef vf_lr vf_epochs vf_minibatch norm_obs norm_reward "
            "obs_clip reward_clip",
    "the strategy [OU] (the paper's)": "ou_start ou_explore ou_theta ou_sigma ou_dt ou_x0 "
                                       "warmup_steps",
    "the study's own knobs (not the paper's)": "explore_noise warmup_sigma warmup_dt "
                                               "warmup_x0 warmup_prob warmup_retries "
                                               "policy_noise_rho policy_noise_beta",
    "evaluation": "eval_every eval_episodes eval_seed",
}
EXAMPLES = """examples:
  python trpo_ou.py --env Walker2d-v5 --ou              TRPO + the OU strategy, 1M steps
  python trpo_ou.py --env Hopper-v5 --logdir runs/hop   plain TRPO into runs/hop
  python trpo_ou.py --env Walker2d-v5 --policy-noise-beta 1   pink policy noise
  python trpo_ou.py --resume runs/hop --total-steps 2e6 continue a run, to a new budget
  python trpo_ou.py --eval runs/hop --video hop.gif     score a policy and film it"""


def build_parser():
    # No argparse defaults: the namespace holds exactly the flags given (Config the rest).
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog=EXAMPLES.replace("python trpo_ou.py", command()),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                argument_default=argparse.SUPPRESS)
    groups = {title: p.add_argument_group(title) for title in HELP_GROUPS}
    group_of = {name: groups[title] for title, names in HELP_GROUPS.items()
                for name in names.split()}
    groups["the strategy [OU] (the paper's)"].add_argument(
        "--ou", action="store_true", help="the paper's strategy: both --ou-start and "
        "--ou-explore")
    sets = "; ".join(f"{name}: " + (", ".join(f"--{k.replace('_', '-')} {v}" for k, v in
                                              changes.items()) or "the newest")
                     for name, changes in DEFAULTS.items())
    for f in dataclasses.fields(Config):
        shown = "unset" if f.default is None else f.default
        kwargs = ({"action": argparse.BooleanOptionalAction} if f.type is bool else
                  {"type": count if f.type is int else f.type, "choices": f.metadata["choices"]})
        more = f" ({sets})" if f.name == "defaults" else ""
        group_of[f.name].add_argument("--" + f.name.replace("_", "-"), **kwargs,
                                      help=f"{f.metadata['help']}{more} (default: {shown})")
    run = groups["the run"]
    run.add_argument("--logdir", type=a_path,
                     help="run directory (default: runs/ENV_VARIANT_seedSEED_TIME)")
    run.add_argument("--overwrite", action="store_true", help="reuse a run directory with a run")
    run.add_argument("--resume", type=a_path, metavar="RUN_DIR", help="continue the run in "
                     "RUN_DIR to its budget, or with --total-steps to a new one")
    run.add_argument("--overlap", action=argparse.BooleanOptionalAction, help="step the env "
                     "and fit the critic in processes of their own, beside the TRPO step (the "
                     "same rows; default: on under Linux with two cores)")
    run.add_argument("--quiet", action="store_true", help="no progress line per iteration")
    run.add_argument("--eval", type=a_path, metavar="PATH", help="score a run directory or "
                     "checkpoint file")
    run.add_argument("--episodes", type=count, help="with --eval: episodes (default: 10, or 1 "
                     "with --video)")
    run.add_argument("--video", type=a_path, metavar="FILE.gif",
                     help="with --eval: film the first episode")
    p.error = lambda message: sys.exit(f"trpo_ou.py: error: {message} (see --help)")  # one line
    return p


def check_gl():
    """A MUJOCO_GL that MuJoCo refuses fails its every import (a checkpoint's load too)."""
    with contextlib.suppress(ImportError):  # not installed: the env's own error says what to do
        try:
            import mujoco  # noqa: F401
        except RuntimeError as e:
            raise UserError(f"{e} (egl renders headless, osmesa without a GPU; unset, "
                            "trpo_ou.py films with egl)") from None


def check_flags(given):
    """Refuse, by name, the flags given that do nothing with --eval or --resume."""
    def refuse(names, why, verbs=("does", "do")):  # "--video does", "--episodes, --video do"
        if names:
            flags = ", ".join("--" + k.replace("_", "-") for k in sorted(names))
            raise UserError(f"{flags} {verbs[len(names) > 1]} {why}")
    keys = given.keys()
    if "eval" in given and "resume" in given:
        raise UserError("--eval and --resume do not go together")
    refuse(keys & EVAL_FLAGS if "eval" not in given else (), "only with --eval", ("works", "work"))
    refuse(keys - EVAL_FLAGS if "eval" in given else (), "nothing with --eval")
    refuse(keys - RESUME_FLAGS if "resume" in given else (), "not for --resume: a resumed run "
           "keeps its settings (only --total-steps extends it)", ("is", "are"))
    if "ou" in given and False in (given.get("ou_start"), given.get("ou_explore")):  # [OU]
        raise UserError("--ou turns both parts on: it does not go with --no-ou-start or "
                        "--no-ou-explore")


# [OU] Settings that act only with a part of the strategy: given without it they do nothing.
PART_OF = {**dict.fromkeys(("warmup_steps", "warmup_prob", "warmup_retries", "warmup_sigma",
                            "warmup_dt", "warmup_x0"), ("ou_start",)),
           "explore_noise": ("ou_explore",),
           **dict.fromkeys(("ou_theta", "ou_sigma", "ou_dt", "ou_x0"), ("ou_start", "ou_explore"))}


def config_of(given, check=True):
    """The Config of the training flags in ``given`` (build_parser's namespace), checked
    (check_config) unless ``check`` is false: main() leaves that to train()."""
    base = DEFAULTS.get(given.get("defaults", Config.defaults), {})  # validate() names a bad one
    cfg = Config(**{**base, **{f.name: given[f.name] for f in dataclasses.fields(Config)
                               if f.name in given}})
    if "ou" in given:
        cfg.ou_start = cfg.ou_explore = True  # [OU]
    for name, parts in PART_OF.items():  # [OU] a flag that would do nothing is refused
        if name in given and not any(getattr(cfg, part) for part in parts):
            needs = " or ".join("--" + p.replace("_", "-") for p in (*parts, "ou"))
            raise UserError(f"--{name.replace('_', '-')} does nothing without {needs}")
    if check:
        check_config(cfg)
    return cfg


def negative_values(argv):
    """argv with a negative number in scientific form (-1e5), which argparse reads as a flag,
    joined to the flag before it (--log-std-init=-1e5)."""
    out = []
    for token in argv:
        if (token.startswith("-") and out and out[-1].startswith("--") and "=" not in out[-1]
                and number(token)):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


PENDING = []  # stop signals main() caught, in case a library swallowed the interrupt


def stop_now(signum, frame):
    PENDING.append(signum)
    raise KeyboardInterrupt


def main(argv=None):
    # A stop signal, SIGINT or SIGTERM, ends the program with one line and 128 + its number,
    # wherever it lands (train() has handlers of its own, which wait for a row's checkpoint)
    previous = {s: signal.signal(s, stop_now) for s in (signal.SIGINT, signal.SIGTERM)}
    PENDING.clear()
    try:
        given = vars(build_parser().parse_args(negative_values(sys.argv[1:] if argv is None
                                                               else argv)))
        check_flags(given)
        check_gl()
        if PENDING:  # swallowed inside an import (mujoco's, say): stop all the same
            raise KeyboardInterrupt
        if "eval" in given:
            watch(given["eval"], given.get("episodes"), given.get("video"))
        elif "resume" in given:
            train(None, given["resume"], resume=True, quiet="quiet" in given,
                  total_steps=given.get("total_steps"), overlap=given.get("overlap"))
        else:
            cfg = config_of(given, check=False)  # train() checks it, before writing anything
            run_dir = given.get("logdir") or os.path.join(
                "runs", f"{cfg.env}_{cfg.variant}_seed{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}")
            train(cfg, run_dir, overwrite="overwrite" in given, quiet="quiet" in given,
                  overlap=given.get("overlap"))
    except UserError as e:
        sys.exit(f"trpo_ou.py: error: {e}")
    except OSError as e:  # a folder that cannot be written, ...
        sys.exit(f"trpo_ou.py: error: {e.strerror or e}: {e.filename or '(no file named)'}")
    except KeyboardInterrupt:  # before training started, or in --eval: nothing half written
        signum = PENDING[0] if PENDING else signal.SIGINT
        print(f"trpo_ou.py: stopped by signal {signum}; nothing was half-written",
              file=sys.stderr)
        raise SystemExit(128 + signum) from None
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        PENDING.clear()  # for a later train() of the same process


if __name__ == "__main__":
    main()
