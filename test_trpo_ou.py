"""Tests for trpo_ou.py and ou_noise.py: math against independent references, the OU
strategy's pieces, determinism, resume, bad input and the real command line.

Run:  python -m pytest -q test_trpo_ou.py
"""

import contextlib
import csv
import dataclasses
import errno
import glob
import io
import itertools
import json
import math
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch.distributions import Normal, kl_divergence

import trpo_ou
from ou_noise import ColoredNoise, OUNoise, WhiteNoise, powerlaw_noise

HERE = os.path.dirname(os.path.abspath(__file__))
TINY_FLAGS = "--batch-steps 100 --hidden 16,16 --vf-epochs 2 --eval-every 0 --eval-episodes 1"
TIMING = {"fps", "time_s"}  # wall-clock columns, the only ones allowed to differ between runs
torch.set_num_threads(1)


def tiny_config(**kw):
    base = {"env": "Pendulum-v1", "total_steps": 2000, "batch_steps": 400, "hidden": "16,16",
            "vf_epochs": 2, "eval_every": 1000, "eval_episodes": 1}
    return trpo_ou.Config(**{**base, **kw})


def read_rows(path, drop=TIMING):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def call_main(main, *args):
    """main(args) in this process, as a CompletedProcess: the same code path as the command
    line without the seconds of a fresh interpreter. The message of sys.exit(msg), which the
    interpreter would print, goes to stderr."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in args])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
            if isinstance(e.code, str):
                print(e.code, file=err)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def run_main(*args):
    return call_main(trpo_ou.main, *args)


def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, os.path.join(HERE, "trpo_ou.py"), *args],
                          capture_output=True, text=True, timeout=timeout, cwd=HERE, check=False)


# ------------------------------------------------------------------ TRPO math
@pytest.mark.parametrize("seed", range(5))
def test_conjugate_gradient_matches_direct_solve(seed):
    g = torch.Generator().manual_seed(seed)
    n = 12
    m = torch.randn(n, n, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(n, dtype=torch.float64)
    b = torch.randn(n, generator=g, dtype=torch.float64)
    x = trpo_ou.conjugate_gradient(lambda v: a @ v, b, iters=3 * n, residual_tol=1e-20)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-6, atol=1e-8)


def test_fisher_vector_product_matches_explicit_hessian():
    torch.manual_seed(0)
    policy = trpo_ou.GaussianPolicy(3, 2, [5], log_std_init=-0.3).double()
    with torch.no_grad():  # a non-trivial point: log_std differs per dimension
        policy.log_std.copy_(torch.tensor([-0.5, 0.2], dtype=torch.float64))
    obs = torch.randn(7, 3, dtype=torch.float64)
    params = list(policy.parameters())
    x0 = torch.nn.utils.parameters_to_vector(params).detach()
    with torch.no_grad():
        old_mean, old_log_std = (t.clone() for t in policy(obs))

    def mean_kl(flat):
        # The same network evaluated functionally at flat parameters.
        shapes = [p.shape for p in params]
        chunks = torch.split(flat, [p.numel() for p in params])
        named = dict(zip([n for n, _ in policy.named_parameters()],
                         [c.reshape(s) for c, s in zip(chunks, shapes)]))
        mean, log_std = torch.func.functional_call(policy, named, (obs,))
        return trpo_ou.gaussian_kl(old_mean, old_log_std, mean, log_std).mean()

    hessian = torch.autograd.functional.hessian(mean_kl, x0)
    mean, log_std = policy(obs)
    kl = trpo_ou.gaussian_kl(old_mean, old_log_std, mean, log_std).mean()
    damping = 0.1
    fvp = trpo_ou.fisher_vector_product(kl, params, damping)
    for k in range(3):
        v = torch.randn(x0.numel(), dtype=torch.float64, generator=torch.Generator().manual_seed(k))
        torch.testing.assert_close(fvp(v), hessian @ v + damping * v, rtol=1e-8, atol=1e-10)


def test_gaussian_math_matches_torch_distributions():
    torch.manual_seed(1)
    m0, m1, a = torch.randn(3, 6, 4).unbind(0)
    s0, s1 = torch.randn(2, 4).unbind(0)
    p, q = Normal(m0, s0.exp()), Normal(m1, s1.exp())
    torch.testing.assert_close(trpo_ou.gaussian_log_prob(a, m0, s0), p.log_prob(a).sum(-1))
    torch.testing.assert_close(trpo_ou.gaussian_kl(m0, s0, m1, s1), kl_divergence(p, q).sum(-1))
    torch.testing.assert_close(trpo_ou.gaussian_entropy(s0), Normal(0.0, s0.exp()).entropy().sum())


def test_numpy_mean_matches_torch_forward():
    policy = trpo_ou.GaussianPolicy(5, 3, [8, 8])
    with torch.no_grad():
        for p in policy.parameters():
            p.normal_()
    obs = np.random.default_rng(0).standard_normal((4, 5))
    expected = policy(torch.as_tensor(obs, dtype=torch.float32))[0].detach().double().numpy()
    np.testing.assert_allclose(policy.numpy_mean()(obs), expected, rtol=1e-5, atol=1e-5)


def test_gae_against_a_plain_loop_with_termination_and_truncation():
    rng = np.random.default_rng(0)
    n, gamma, lam = 30, 0.97, 0.9
    rewards, values, next_values = rng.standard_normal((3, n))
    terminated, episode_ends = np.zeros(n), np.zeros(n)
    terminated[7] = episode_ends[7] = 1  # a death
    episode_ends[18] = 1  # a time limit: bootstrap next_values[18]
    episode_ends[n - 1] = 1  # end of the batch: bootstrap too
    adv, ret = trpo_ou.compute_gae(rewards, values, next_values, terminated, episode_ends,
                                   gamma, lam)
    # Reference: A_t = sum_l (gamma lam)^l delta_{t+l} up to the end of t's episode segment.
    expected = np.zeros(n)
    for t in range(n):
        end = next(e for e in range(t, n) if episode_ends[e])
        for k in range(t, end + 1):
            boot = 0.0 if terminated[k] else next_values[k]
            delta = rewards[k] + gamma * boot - values[k]
            expected[t] += (gamma * lam) ** (k - t) * delta
    np.testing.assert_allclose(adv, expected, rtol=1e-12)
    np.testing.assert_allclose(ret, expected + values, rtol=1e-12)


# ---------------------------------------------------------------- line search
def test_line_search_accepts_only_valid_steps():
    x0, step = torch.zeros(2), torch.tensor([1.0, 0.0])
    # KL grows as |x|^2: the full step (KL 1) and the first backtracks violate max_kl 0.3.
    x, kl, k, ok, surr = trpo_ou.line_search(lambda x: (x[0].item(), (x ** 2).sum().item()), x0,
                                             step, 0.0, max_kl=0.3, backtrack_coef=0.8,
                                             max_backtracks=10)
    assert ok and kl <= 0.3 and k == 3 and torch.allclose(x, 0.8 ** 3 * step)
    assert surr == pytest.approx(0.8 ** 3)  # the surrogate of the step taken


@pytest.mark.parametrize("evaluate", [
    lambda x: (-x[0].item(), 0.0),  # every step makes the surrogate worse
    lambda x: (float("nan") if x.abs().sum() > 0 else 0.0, 0.0),  # non-finite surrogate
    lambda x: (x[0].item(), float("inf") if x.abs().sum() > 0 else 0.0),  # non-finite KL
    lambda x: (x[0].item(), 1.0 if x.abs().sum() > 0 else 0.0),  # KL always above max_kl
])
def test_line_search_rejects_and_returns_x0(evaluate):
    x0 = torch.tensor([0.5, -0.5])
    x, kl, k, ok, surr = trpo_ou.line_search(lambda x: evaluate(x - x0), x0,
                                             torch.tensor([1.0, 0.0]), 0.0, max_kl=0.1,
                                             max_backtracks=5)
    assert not ok and kl == 0.0 and k == 5 and torch.equal(x, x0) and surr == 0.0


def _policy_batch(seed=0, n=64):
    torch.manual_seed(seed)
    policy = trpo_ou.GaussianPolicy(4, 2, [16])
    obs = torch.randn(n, 4)
    with torch.no_grad():
        mean, log_std = policy(obs)
        actions = mean + log_std.exp() * torch.randn(n, 2)
    return policy, obs, actions


def settings(cfg):  # trpo_update's keyword arguments, from a Config
    return {"max_kl": cfg.max_kl, "damping": cfg.damping, "cg_iters": cfg.cg_iters,
            "backtrack_iters": cfg.backtrack_iters, "backtrack_coef": cfg.backtrack_coef}


def _kl_and_ratio(policy, obs, actions, old):
    with torch.no_grad():
        mean, log_std = policy(obs)
        kl = trpo_ou.gaussian_kl(*old, mean, log_std).mean().item()
        ratio = torch.exp(trpo_ou.gaussian_log_prob(actions, mean, log_std)
                          - trpo_ou.gaussian_log_prob(actions, *old))
    return kl, ratio


def test_trpo_update_takes_the_full_natural_step_to_the_trust_region_edge():
    # Small max_kl: the quadratic KL model is accurate, so the full step sqrt(2 delta / x^T F x) x
    # lands at KL = delta (less the tiny damping share) and the line search takes it at once.
    policy, obs, actions = _policy_batch()
    adv = torch.randn(obs.shape[0])
    cfg = trpo_ou.Config(max_kl=1e-4, damping=1e-4, cg_iters=50)
    with torch.no_grad():
        old = tuple(t.clone() for t in policy(obs))
    stats = trpo_ou.trpo_update(policy, obs, actions, adv, **settings(cfg))
    kl, ratio = _kl_and_ratio(policy, obs, actions, old)
    assert stats["nonfinite"] == 0 and stats["backtracks"] == 0 and stats["accepted"] == 1
    assert 0.9 * cfg.max_kl < kl <= cfg.max_kl and math.isclose(stats["kl"], kl, rel_tol=1e-4)
    gain = (ratio * adv).mean().item() - adv.mean().item()  # the surrogate improved by this
    assert gain > 0 and math.isclose(stats["improvement"], gain, rel_tol=1e-3)
    assert not torch.equal(policy.log_std, old[1])  # log_std is inside the trust region


def _overshooting_problem():
    # Without damping, CG's x ~ F^-1 g grows along the ill-conditioned directions of F: here
    # the full step's KL is about 4 against max_kl 0.02, while its surrogate still improves.
    policy, obs, actions = _policy_batch(seed=0)
    adv = torch.linspace(-1, 1, obs.shape[0])
    return policy, obs, actions, adv, trpo_ou.Config(max_kl=0.02, damping=0.0, cg_iters=50)


def test_trpo_update_backtracks_when_the_full_step_overshoots():
    policy, obs, actions, adv, cfg = _overshooting_problem()
    with torch.no_grad():
        old = tuple(t.clone() for t in policy(obs))
    stats = trpo_ou.trpo_update(policy, obs, actions, adv, **settings(cfg))
    kl, _ = _kl_and_ratio(policy, obs, actions, old)
    assert stats["backtracks"] >= 1 and 0 < kl <= cfg.max_kl


@pytest.mark.parametrize("bad", ["nan", "overshoot"])
def test_trpo_update_leaves_parameters_when_no_step_is_accepted(bad):
    if bad == "nan":
        policy, obs, actions = _policy_batch(seed=3)
        adv, cfg = torch.randn(obs.shape[0]), trpo_ou.Config()
        adv[5] = float("nan")
    else:  # a real, non-zero step, but its one try leaves the trust region
        policy, obs, actions, adv, cfg = _overshooting_problem()
        cfg.backtrack_iters = 1
    before = [p.detach().clone() for p in policy.parameters()]
    stats = trpo_ou.trpo_update(policy, obs, actions, adv, **settings(cfg))
    assert stats["kl"] == 0.0 and stats["nonfinite"] == (bad == "nan")
    assert stats["backtracks"] == cfg.backtrack_iters
    assert stats["accepted"] == 0 and stats["improvement"] == 0.0
    assert all(torch.equal(b, p) for b, p in zip(before, policy.parameters()))


# ------------------------------------------------------------------ OU noise
@pytest.mark.parametrize(("theta", "sigma", "mu", "dt"), [
    (0.15, 0.2, 0.0, 1e-2), (1.0, 0.5, 0.3, 0.1), (5.0, 1.0, -1.0, 0.05)])
def test_ou_moments_match_the_sde(theta, sigma, mu, dt):
    chains, steps = 20_000, 60
    noise = OUNoise(chains, theta=theta, sigma=sigma, mu=mu, dt=dt, rng=1)
    xs = np.array([noise.sample() for _ in range(steps)])  # (steps, chains), from x0 = 0
    for k in (1, 10, steps):
        # Exact law of the SDE at time k dt from x = 0.
        mean = mu * (1 - math.exp(-theta * dt * k))
        var = sigma ** 2 / (2 * theta) * (1 - math.exp(-2 * theta * dt * k))
        x = xs[k - 1]
        assert abs(x.mean() - mean) < 5 * math.sqrt(var / chains)
        assert abs(x.var() - var) < 5 * var * math.sqrt(2 / chains)


@pytest.mark.parametrize(("theta", "dt"), [(0.15, 1e-2), (2.0, 0.05)])
def test_ou_stationary_law_and_autocorrelation(theta, dt):
    sigma, chains = 0.3, 20_000
    std = sigma / math.sqrt(2 * theta)
    x0 = np.random.default_rng(7).normal(0.0, std, chains)  # start in the stationary law
    noise = OUNoise(chains, theta=theta, sigma=sigma, dt=dt, x0=x0, rng=2)
    assert math.isclose(noise.stationary_std, std)
    xs = np.array([x0] + [noise.sample() for _ in range(50)])
    assert abs(xs[-1].std() - std) < 5 * std / math.sqrt(2 * chains)
    for k in (1, 10, 50):
        rho = np.corrcoef(xs[0], xs[k])[0, 1]
        assert abs(rho - math.exp(-theta * dt * k)) < 5 * (1 - rho ** 2) / math.sqrt(chains) + 1e-4


def test_ou_euler_is_the_ar1_of_euler_maruyama():
    # theta dt = 0.5 separates the rules: Euler decay 0.5, exact decay e^-0.5 = 0.61.
    theta, sigma, dt, chains = 5.0, 1.0, 0.1, 50_000
    noise = OUNoise(chains, theta=theta, sigma=sigma, dt=dt, rng=3, method="euler")
    xs = np.array([noise.sample() for _ in range(30)])
    a, step_var = 1 - theta * dt, sigma ** 2 * dt
    var = step_var * (1 - a ** 60) / (1 - a ** 2)  # AR(1) variance after 30 steps from 0
    assert abs(xs[-1].var() - var) < 5 * var * math.sqrt(2 / chains)
    slope = (xs[-2] @ xs[-1]) / (xs[-2] @ xs[-2])
    assert abs(slope - a) < 5 * math.sqrt(step_var / (chains * var))


def test_ou_seeding_reset_shape_and_validation():
    a = OUNoise((2, 3), rng=5)
    b = OUNoise((2, 3), rng=np.random.default_rng(5))
    sa = [a.sample() for _ in range(4)]
    assert sa[0].shape == (2, 3)
    np.testing.assert_array_equal(np.array(sa), np.array([b.sample() for _ in range(4)]))
    assert not np.allclose(sa[0], OUNoise((2, 3), rng=6).sample())
    a.reset()
    np.testing.assert_array_equal(a.x, np.zeros((2, 3)))
    c = OUNoise(2, x0=[1.0, -1.0], rng=0)
    c.sample()
    c.reset()
    np.testing.assert_array_equal(c.x, [1.0, -1.0])
    out = c.sample()
    out += 100  # the returned array is a copy
    assert np.all(np.abs(c.x) < 10)
    for kw in ({"theta": 0}, {"sigma": -1}, {"dt": 0}, {"method": "milstein"}):
        with pytest.raises(ValueError):
            OUNoise(1, **kw)


def test_ou_stationary_start_and_white_noise_control():
    chains = 20_000
    noise = OUNoise(chains, theta=0.15, sigma=0.2, dt=1e-2, x0="stationary", rng=8)
    std = noise.stationary_std  # 0.365
    first = noise.x.copy()
    assert abs(first.std() - std) < 5 * std / math.sqrt(2 * chains) and abs(first.mean()) < 0.02
    assert abs(noise.sample().std() - std) < 5 * std / math.sqrt(2 * chains)  # stays stationary
    noise.reset()
    assert abs(np.corrcoef(first, noise.x)[0, 1]) < 0.05  # each reset draws anew
    white = WhiteNoise(chains, std=0.3, rng=9)
    a, b = white.sample(), white.sample()
    assert abs(a.std() - 0.3) < 5 * 0.3 / math.sqrt(2 * chains)
    assert abs(np.corrcoef(a, b)[0, 1]) < 5 / math.sqrt(chains)  # no memory at all


# ----------------------------------------------------------- the OU strategy
class FallingEnv(gym.Env):
    """Terminates at the 5th step after each of its first ``falls`` resets."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,))
    action_space = gym.spaces.Box(-2.0, 2.0, (2,))

    def __init__(self, falls):
        self.falls, self.resets, self.t, self.actions = falls, 0, 0, []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.resets += 1
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        self.actions.append(np.array(action))
        return np.full(1, self.t, dtype=np.float32), 0.0, self.resets <= self.falls and self.t == 5, \
            False, {}


def test_warmup_counts_steps_and_rereset_after_a_fall():
    env = FallingEnv(falls=2)
    wrapped = trpo_ou.OUStartStates(env, steps=10, scale=np.array([2.0, 2.0]), retries=5,
                                    sigma=0.5, rng=0)
    obs, _ = wrapped.reset(seed=0)
    assert env.resets == 3 and wrapped.falls == 2 and wrapped.steps_taken == 5 + 5 + 10
    assert obs[0] == 10  # the episode starts from the state the warm-up reached
    actions = np.array(env.actions)
    assert np.all(np.abs(actions) <= 2.0) and np.any(actions != 0)
    # The first warm-up action is a_0 + scale x_1, x_1 one OU step from x = 0.
    x1 = OUNoise(2, sigma=0.5, rng=0).sample()
    np.testing.assert_allclose(actions[0], np.clip(2.0 * x1, -2, 2))
    # Retries exhausted: a plain reset.
    env = FallingEnv(falls=100)
    wrapped = trpo_ou.OUStartStates(env, steps=10, scale=np.ones(2), retries=2, rng=0)
    obs, _ = wrapped.reset()
    assert env.resets == 4 and wrapped.steps_taken == 15 and obs[0] == 0


@pytest.mark.parametrize("prob", [0.0, 0.3, 1.0])
def test_warmup_prob_gives_that_share_of_episodes_a_warm_up(prob):
    env = FallingEnv(falls=0)
    wrapped = trpo_ou.OUStartStates(env, steps=4, scale=np.ones(2), prob=prob, rng=0)
    n = 2000
    for _ in range(n):
        wrapped.reset()
    share = wrapped.steps_taken / (4 * n)
    assert env.resets == n and abs(share - prob) <= 5 * math.sqrt(prob * (1 - prob) / n)


def test_warmup_sits_under_the_time_limit():
    start = {"steps": 10, "retries": 3, "rng": 0}
    env = trpo_ou.make_env("Pendulum-v1", start_states=start)
    assert isinstance(env, gym.wrappers.TimeLimit) and isinstance(env.env, trpo_ou.OUStartStates)
    env.reset(seed=0)
    length, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        length, done = length + 1, terminated or truncated
    assert length == 200 and env.env.steps_taken == 10  # the agent keeps its full 200 steps


def test_warmup_over_gym_make_keeps_the_full_episode_and_a_deeper_limit_is_refused():
    # The obvious way to wrap: over gym.make's TimeLimit, which then does not count the warm-up.
    env = trpo_ou.OUStartStates(gym.make("Pendulum-v1"), steps=10, rng=0)
    np.testing.assert_array_equal(env.scale, [2.0])  # the action box's half-range, by default
    for episode in range(2):
        env.reset(seed=episode)
        length, done = 0, False
        while not done:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            length, done = length + 1, terminated or truncated
        assert length == 200 and env.steps_taken == 10 * (episode + 1)
    deeper = gym.wrappers.RecordEpisodeStatistics(gym.make("Pendulum-v1"))  # limit inside
    with pytest.raises(ValueError, match="must wrap the TimeLimit itself, or the limit counts"):
        trpo_ou.OUStartStates(deeper)


def test_exploration_noise_reaches_the_env_but_not_the_batch():
    cfg = tiny_config(ou_explore=True, ou_sigma=0.5, norm_obs=False)
    plain, _ = trpo_ou.make_sampler(tiny_config(norm_obs=False), np.random.SeedSequence(0))
    noisy, _ = trpo_ou.make_sampler(cfg, np.random.SeedSequence(0))
    policy = trpo_ou.GaussianPolicy(3, 1, [16])
    sent = []
    step = noisy.env.step
    noisy.env.step = lambda a: (sent.append(a.copy()), step(a))[1]
    batch_plain, _, _ = plain.collect(policy, lambda o: o, 50)
    batch_noisy, _, _ = noisy.collect(policy, lambda o: o, 50)
    # Same seed: the policy samples a_t of the first step agree; the env got a_t + x_t.
    np.testing.assert_allclose(batch_noisy.actions[0], batch_plain.actions[0])
    x1 = OUNoise(1, sigma=0.5, rng=np.random.default_rng(np.random.SeedSequence(0).spawn(4)[2]))
    expected = 2.0 * np.clip(batch_noisy.actions[0] + x1.sample(), -1, 1)  # Pendulum: +-2
    np.testing.assert_allclose(sent[0], expected)


def test_exploration_noise_restarts_from_zero_each_episode():
    cfg = tiny_config(ou_explore=True, ou_sigma=0.5, norm_obs=False)
    sampler, _ = trpo_ou.make_sampler(cfg, np.random.SeedSequence(0))
    states = []
    sample = sampler.explore.sample
    sampler.explore.sample = lambda: (states.append(sampler.explore.x.copy()), sample())[1]
    sampler.collect(trpo_ou.GaussianPolicy(3, 1, [8]), lambda o: o, 450)  # Pendulum: 200 steps
    states = np.array(states)[:, 0]  # the state before each draw
    assert states[0] == 0 and states[200] == 0 and states[400] == 0
    assert np.all(states[1:200] != 0) and np.all(states[201:400] != 0)


def test_white_noise_control_replaces_the_ou_with_its_stationary_std():
    sampler, _ = trpo_ou.make_sampler(tiny_config(ou_explore=True, explore_noise="white", ou_sigma=0.3,
                                          ou_theta=0.5), np.random.SeedSequence(0))
    assert isinstance(sampler.explore, WhiteNoise)
    assert math.isclose(sampler.explore.std, OUNoise(1, theta=0.5, sigma=0.3).stationary_std)


def test_part_1_can_have_its_own_ou_settings():
    def noises(**kw):  # (warm-up noise, exploration noise) of a Sampler with both parts
        cfg = tiny_config(ou_start=True, ou_explore=True, ou_sigma=0.3, ou_dt=0.05, **kw)
        sampler, _ = trpo_ou.make_sampler(cfg, np.random.SeedSequence(0))
        return [(n.sigma, n.dt, n.stationary) for n in (sampler.warmup.noise, sampler.explore)]
    assert noises() == [(0.3, 0.05, False)] * 2  # unset: one set of settings for both
    assert noises(warmup_sigma=0.0, warmup_dt=0.5, warmup_x0="stationary") == [
        (0.0, 0.5, True), (0.3, 0.05, False)]
    assert noises(ou_x0="stationary", warmup_x0="zero") == [(0.3, 0.05, False),
                                                            (0.3, 0.05, True)]


def test_correlated_policy_noise_is_a_unit_ar1_within_episodes():
    rho = 0.9
    sampler, _ = trpo_ou.make_sampler(tiny_config(policy_noise_rho=rho, norm_obs=False),
                              np.random.SeedSequence(3))
    policy = trpo_ou.GaussianPolicy(3, 1, [8])
    with torch.no_grad():
        policy.mean[-1].weight.zero_()  # mean 0, std 1: the stored actions are eps_t itself
    batch, _, _ = sampler.collect(policy, lambda o: o, 4000)  # Pendulum: 20 episodes of 200
    eps = batch.actions[:, 0].reshape(20, 200)
    assert abs(eps.var() - 1) < 0.15
    lag1 = (eps[:, :-1] * eps[:, 1:]).mean() / eps.var()
    assert abs(lag1 - rho) < 0.03
    assert abs(np.corrcoef(eps[:-1, -1], eps[1:, 0])[0, 1]) < 0.6  # fresh at episode starts
    white, _ = trpo_ou.make_sampler(tiny_config(norm_obs=False), np.random.SeedSequence(3))
    plain, _, _ = white.collect(policy, lambda o: o, 400)
    np.testing.assert_array_equal(plain.actions, np.random.Generator(  # rho 0: i.i.d. draws
        np.random.PCG64(np.random.SeedSequence(3).spawn(4)[3])).standard_normal((400, 1)))


def dft_periodogram(x):
    """Mean |DFT|^2 over the rows of x at frequencies k / n, k = 1 .. n/2 - 1, by an explicit
    cosine and sine sum (numpy's FFT, which made the noise, is not used)."""
    n = x.shape[-1]
    k, t = np.arange(1, n // 2)[:, None], np.arange(n)[None, :]
    angle = 2 * np.pi * k * t / n
    return ((x @ np.cos(angle).T) ** 2 + (x @ np.sin(angle).T) ** 2).mean(0), k[:, 0] / n


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0, 2.0])
def test_colored_noise_has_the_power_law_spectrum_and_unit_variance(beta):
    x = powerlaw_noise(beta, (2000, 256), rng=1)
    power, f = dft_periodogram(x)
    slope = np.polyfit(np.log(f), np.log(power), 1)[0]
    # 2,000 sequences: each log power has a std of about 1 / sqrt(2000), and the fitted slope
    # one of about 0.006 over these 127 frequencies; 0.05 is 8 of those
    assert abs(slope + beta) < 0.05, slope
    # E x^2 = 1 at every step; the check's std is about sqrt(2 / effective samples), at most
    # sqrt(2 / 2000) = 0.03 (red: about one independent value per sequence)
    assert abs((x ** 2).mean() - 1) < 0.1
    assert np.abs((x ** 2).mean(0) - 1).max() < 0.25  # the same at each time step
    lag1 = (x[:, :-1] * x[:, 1:]).mean()
    if beta == 0:  # white: no correlation (std 1 / sqrt(510,000))
        assert abs(lag1) < 0.01
    else:  # correlated, more so the redder
        assert lag1 > {0.5: 0.3, 1.0: 0.7, 2.0: 0.95}[beta]


@pytest.mark.parametrize("beta", [0.5, 2.0])
def test_colored_noise_a_step_at_a_time_has_the_same_statistics(beta):
    noise = ColoredNoise(1, beta, length=256, std=2.0, rng=5)
    x = np.array([[noise.sample()[0] for _ in range(256)] for _ in range(1000)]) / 2.0
    assert noise.position == 256  # 1,000 sequences, one per row
    power, f = dft_periodogram(x)
    assert abs(np.polyfit(np.log(f), np.log(power), 1)[0] + beta) < 0.07
    assert abs((x ** 2).mean() - 1) < 0.15


def test_colored_noise_seeding_sequences_state_and_checks():
    np.testing.assert_array_equal(powerlaw_noise(1.0, (3, 100), rng=7),
                                  powerlaw_noise(1.0, (3, 100), rng=7))
    assert not np.allclose(powerlaw_noise(1.0, (3, 100), rng=7), powerlaw_noise(1.0, (3, 100), 8))
    assert powerlaw_noise(0.5, 101, rng=0).shape == (101,)  # odd lengths: no Nyquist term
    noise = ColoredNoise(2, beta=1.0, length=50, std=0.5, rng=3)
    first = np.array([noise.sample() for _ in range(50)])  # one sequence, time first
    again = ColoredNoise(2, beta=1.0, length=50, std=0.5, rng=3)
    np.testing.assert_array_equal(first, [again.sample() for _ in range(50)])
    state = noise.state_dict()  # at a sequence's end: the next sample starts a new one
    ahead = [noise.sample() for _ in range(75)]  # and then mid-sequence, below
    restored = ColoredNoise(2, beta=1.0, length=50, std=0.5, rng=99)
    restored.load_state_dict(state)
    np.testing.assert_array_equal(ahead, [restored.sample() for _ in range(75)])
    state = noise.state_dict()
    assert state["position"] == restored.position == 25  # 50 + 75 = 2 x 50 + 25
    ahead = [noise.sample() for _ in range(60)]  # across the end of a sequence
    restored.load_state_dict(state)
    np.testing.assert_array_equal(ahead, [restored.sample() for _ in range(60)])
    noise.reset()  # a fresh sequence, not the rest of the last one
    assert noise.position == 0 and noise.sequence is None
    for bad in ({"beta": -1}, {"beta": float("nan")}, {"length": 1}, {"length": 2.5},
                {"std": 0}, {"std": float("inf")}):
        with pytest.raises(ValueError):
            ColoredNoise(2, **{"beta": 1.0, **bad})


def test_colored_policy_noise_is_one_sequence_per_episode_and_dimension():
    beta = 1.0
    cfg = tiny_config(env="Hopper-v5", policy_noise_beta=beta, norm_obs=False)
    sampler, rng = trpo_ou.make_sampler(cfg, np.random.SeedSequence(3))
    policy = trpo_ou.GaussianPolicy(11, 3, [8])
    with torch.no_grad():
        policy.mean[-1].weight.zero_()  # mean 0, std 1: the stored actions are eps_t itself
    colored = sampler.policy_noise.colored
    assert (colored.beta, colored.length, colored.shape) == (beta, 1000, (3,))  # the time limit
    reference = ColoredNoise(3, beta, 1000, rng=np.random.default_rng(
        np.random.SeedSequence(3).spawn(5)[4]))  # the noise's own seed
    batch, _, _ = sampler.collect(policy, lambda o: o, 300)
    starts = np.flatnonzero(np.r_[1, batch.episode_ends[:-1]])
    assert len(starts) > 2  # Hopper falls within tens of steps: several episodes
    for start, end in itertools.pairwise([*starts, 300]):  # each episode: a fresh sequence
        reference.reset()
        np.testing.assert_array_equal(batch.actions[start:end],
                                      [reference.sample() for _ in range(end - start)])
    rng_before = rng.bit_generator.state  # the critic's RNG is not drawn from
    sampler.collect(policy, lambda o: o, 10)
    assert rng.bit_generator.state == rng_before


def test_colored_policy_noise_takes_no_rho_and_a_beta_in_range():
    with pytest.raises(trpo_ou.UserError, match="give one of them"):
        tiny_config(policy_noise_rho=0.5, policy_noise_beta=1.0).validate()
    for beta in (-0.1, 2.5, float("nan")):
        with pytest.raises(trpo_ou.UserError, match="--policy-noise-beta must be in"):
            tiny_config(policy_noise_beta=beta).validate()


def test_truncation_bootstraps_from_the_true_final_observation():
    sampler, _ = trpo_ou.make_sampler(tiny_config(norm_obs=False), np.random.SeedSequence(1))
    first_obs = []
    reset = sampler.env.reset

    def recording_reset(**kw):
        out = reset(**kw)
        first_obs.append(out[0])
        return out
    sampler.env.reset = recording_reset
    batch, _, lengths = sampler.collect(trpo_ou.GaussianPolicy(3, 1, [8]), lambda o: o, 450)
    assert lengths == [200, 200] and list(np.flatnonzero(batch.episode_ends)) == [199, 399, 449]
    assert not batch.terminated.any()  # Pendulum only truncates
    # s_200 (the reset observation) is stored as obs[200]; V must see the final s_200' instead.
    np.testing.assert_array_equal(batch.obs[200], first_obs[0])
    assert not np.allclose(batch.next_obs[199], batch.obs[200])
    np.testing.assert_array_equal(batch.next_obs[:199], batch.obs[1:200])  # within an episode
    np.testing.assert_array_equal(batch.next_obs[449], sampler.obs)  # the batch boundary


def test_observation_statistics_are_frozen_during_a_batch(monkeypatch):
    # What the policy acted on must be exactly what the update sees as observations.
    trainer = trpo_ou.Trainer(tiny_config())
    acted_on, updated_on = [], []
    numpy_mean = trainer.policy.numpy_mean

    def recording_numpy_mean():
        mean = numpy_mean()
        return lambda obs: (acted_on[-1].append(obs.copy()), mean(obs))[1]
    monkeypatch.setattr(trainer.policy, "numpy_mean", recording_numpy_mean)
    original = trpo_ou.trpo_update

    def recording_update(policy, obs, *args, **kwargs):
        updated_on.append(obs.clone())
        return original(policy, obs, *args, **kwargs)
    monkeypatch.setattr(trpo_ou, "trpo_update", recording_update)
    for _ in range(2):
        acted_on.append([])
        next(trainer.run())
    for seen, used in zip(acted_on, updated_on):
        torch.testing.assert_close(torch.as_tensor(np.array(seen[:400]), dtype=torch.float32),
                                   used, rtol=0, atol=0)
    assert not torch.allclose(updated_on[0], updated_on[1][:1]) and trainer.obs_norm.count > 800


def test_running_norm_merge_equals_the_statistics_of_all_data():
    rng = np.random.default_rng(4)
    chunks = [rng.normal(3.0, 2.0, (n, 5)) for n in (1, 7, 300, 64)]
    norm = trpo_ou.RunningNorm(5)
    for chunk in chunks:
        norm.update(chunk)
    data = np.concatenate(chunks)
    # The prior (mean 0, var 1, count 1e-4) weighs 1e-4 / 372 of the result.
    np.testing.assert_allclose(norm.mean, data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.var, data.var(0), rtol=1e-5)
    assert math.isclose(norm.count, len(data) + 1e-4)
    x = rng.normal(3.0, 2.0, (4, 5))
    np.testing.assert_allclose(norm(x), np.clip((x - norm.mean) / np.sqrt(norm.var + 1e-8),
                                                -np.inf, np.inf))


def test_reward_scaling_against_a_plain_loop(monkeypatch):
    trainer = trpo_ou.Trainer(tiny_config(env="InvertedPendulum-v5", batch_steps=300))
    seen = []
    collect, gae = trainer.sampler.collect, trpo_ou.compute_gae
    monkeypatch.setattr(trainer.sampler, "collect",
                        lambda *a: (seen.append(collect(*a)), seen[-1])[1])
    monkeypatch.setattr(trpo_ou, "compute_gae", lambda r, *a: (seen.append(r), gae(r, *a))[1])
    next(trainer.run())
    (batch, returns, _), scaled = seen
    assert len(returns) > 3  # several episodes in the batch: the running return restarts
    running, expected = 0.0, []
    for r, end in zip(batch.rewards, batch.episode_ends):
        running = trainer.cfg.gamma * running + r
        expected.append(running)
        running = 0.0 if end else running
    norm = trainer.reward_scaler.norm  # the running statistics after one batch
    np.testing.assert_allclose([norm.mean, norm.var], [np.mean(expected), np.var(expected)],
                               rtol=1e-6)
    std = np.std(expected)  # up to the tiny prior
    np.testing.assert_allclose(scaled, np.clip(batch.rewards / std, -10, 10), rtol=1e-5)


def test_the_discounted_return_of_reward_scaling_carries_over_batches():
    rng = np.random.default_rng(0)
    rewards, done = rng.normal(size=50), rng.random(50) < 0.1
    whole, halves = trpo_ou.RewardScaler(0.9, 10.0), trpo_ou.RewardScaler(0.9, 10.0)
    whole(rewards, done)
    halves(rewards[:23], done[:23])  # a batch that ends mid-episode
    halves(rewards[23:], done[23:])
    assert halves.running == whole.running
    running, sums = 0.0, []
    for r, d in zip(rewards, done):
        running = 0.9 * running + r
        sums.append(running)
        running = 0.0 if d else running
    assert whole.norm.mean == pytest.approx(np.mean(sums), rel=1e-3)  # the prior's 1e-4 count
    off = trpo_ou.RewardScaler(0.9, 10.0, enabled=False)
    assert off(rewards, done) is rewards


def test_the_batch_stores_the_policy_sample_and_the_env_gets_it_clipped():
    sampler, _ = trpo_ou.make_sampler(tiny_config(norm_obs=False), np.random.SeedSequence(2))
    sent = []
    step = sampler.env.step
    sampler.env.step = lambda a: (sent.append(np.array(a)), step(a))[1]
    policy = trpo_ou.GaussianPolicy(3, 1, [8], log_std_init=1.0)  # std e: many samples > 1
    batch, _, _ = sampler.collect(policy, lambda o: o, 100)
    assert (np.abs(batch.actions) > 1).mean() > 0.3
    np.testing.assert_allclose(np.array(sent), 2.0 * np.clip(batch.actions, -1, 1))  # +-2


def test_evaluation_uses_neither_part_of_the_strategy(monkeypatch):
    trainer = trpo_ou.Trainer(tiny_config(ou_start=True, ou_explore=True, batch_steps=1000,
                                          eval_every=1000, eval_episodes=2))
    assert trpo_ou.find_wrapper(trainer.eval_env, trpo_ou.OUStartStates) is None
    draws = []
    sample = trainer.sampler.explore.sample
    monkeypatch.setattr(trainer.sampler.explore, "sample", lambda: (draws.append(1), sample())[1])
    row = next(trainer.run())
    warmup_steps, explore_draws = trainer.sampler.warmup_steps_taken, len(draws)
    assert row["eval_return"] != "" and explore_draws == 1000  # the training steps only
    expected, _ = trpo_ou.evaluate(trpo_ou.make_env("Pendulum-v1"), trainer.policy,
                                   trainer.obs_norm, 2, trainer.cfg.eval_seed)
    assert row["eval_return"] == expected.mean()
    assert trainer.sampler.warmup_steps_taken == warmup_steps and len(draws) == explore_draws


@pytest.mark.parametrize("env_id", ["Walker2d-v5", "Humanoid-v5", "Pendulum-v1"])
def test_env_state_round_trip_continues_bit_for_bit(env_id):
    start = {"steps": 5, "rng": 0}
    env = trpo_ou.make_env(env_id, start)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    for _ in range(30):
        env.step(rng.uniform(low, high))
    state = pickle.loads(pickle.dumps(trpo_ou.get_env_state(env)))  # as in a checkpoint
    actions = rng.uniform(low, high, (40, *low.shape))

    def run(e):  # observations and rewards (Humanoid's reads derived positions), then a reset
        steps = [e.step(a)[:2] for a in actions]
        return [o for o, _ in steps] + [e.reset()[0]], [r for _, r in steps]
    first = run(env)
    other = trpo_ou.make_env(env_id, start)
    other.reset(seed=99)
    trpo_ou.set_env_state(other, state)
    second = run(other)
    np.testing.assert_array_equal(np.array(first[0]), np.array(second[0]))
    assert first[1] == second[1]


# ------------------------------------------------- runs: determinism and resume
def test_same_seed_gives_identical_progress(tmp_path):
    for name in ("a", "b"):
        trpo_ou.train(tiny_config(ou_start=True, ou_explore=True), str(tmp_path / name), quiet=True)
    a, b = read_rows(tmp_path / "a" / "progress.csv"), read_rows(tmp_path / "b" / "progress.csv")
    assert len(a) == 5 and a == b
    assert int(a[-1]["warmup_steps"]) > 0 and a[-1]["eval_return"] != ""
    c = tiny_config(seed=1, ou_start=True, ou_explore=True)
    trpo_ou.train(c, str(tmp_path / "c"), quiet=True)
    assert read_rows(tmp_path / "c" / "progress.csv") != a


@pytest.mark.parametrize("env_id, noise", [("Hopper-v5", {"policy_noise_rho": 0.5}),
                                           ("Humanoid-v5", {"policy_noise_beta": 1.0})])
def test_interrupted_and_resumed_run_matches_an_uninterrupted_one(tmp_path, monkeypatch, env_id,
                                                                  noise):
    cfg = tiny_config(env=env_id, ou_start=True, ou_explore=True, total_steps=2000,
                      batch_steps=200, **noise)  # its noise crosses the checkpoint
    trpo_ou.train(cfg, str(tmp_path / "whole"), quiet=True)
    original, checkpoints = trpo_ou.atomic_write, []

    def crash_before_fifth_checkpoint(path, *args):  # like kill -9 after row 5 is written
        if path.endswith("checkpoint.pt"):
            checkpoints.append(path)
        if len(checkpoints) == 5:
            raise KeyboardInterrupt
        return original(path, *args)
    monkeypatch.setattr(trpo_ou, "atomic_write", crash_before_fifth_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        trpo_ou.train(cfg, str(tmp_path / "cut"), quiet=True)
    assert len(read_rows(tmp_path / "cut" / "progress.csv")) == 5  # row 5, checkpoint at 4
    monkeypatch.setattr(trpo_ou, "atomic_write", original)
    trpo_ou.train(None, str(tmp_path / "cut"), resume=True, quiet=True)
    whole = read_rows(tmp_path / "whole" / "progress.csv")
    assert len(whole) > 5
    assert read_rows(tmp_path / "cut" / "progress.csv") == whole


GOLDEN = ["Walker2d-v5/trpo/seed0", "Walker2d-v5/trpo_ou/seed0",  # v1: plain, both parts
          "Hopper-v5/trpo_v2/seed3", "Hopper-v5/cn1_v2/seed3"]  # v2: plain, colored noise


@pytest.mark.parametrize("run", GOLDEN)
@pytest.mark.committed
def test_the_first_rows_of_committed_runs_come_out_again(run):
    # Rows 1-2 of committed runs, from their config.json: row 1's KL, entropy and critic
    # follow the first update, row 2's training return the updated policy. On another CPU
    # type the same code drifts (1e-8 in row 1's return, 1e-5 in its KL, measured), so the
    # tolerance is relative 1e-3: that drift passes, a change to the update (a damping of
    # 0.11 for 0.1, a step 1% short of the trust region's edge) fails.
    path = os.path.join(HERE, "results", run)
    with open(os.path.join(path, "config.json")) as f:
        cfg = trpo_ou.saved_config(json.load(f))
    cfg.total_steps = 2 * cfg.batch_steps
    rows = list(trpo_ou.Trainer(cfg).run())[:2]
    committed = read_rows(os.path.join(path, "progress.csv"))[:2]
    for i, (row, want) in enumerate(zip(rows, committed)):
        names = ["kl", "entropy", "value_loss", "explained_variance"] + ["train_return"] * i
        for name in names:
            assert row[name] == pytest.approx(float(want[name]), rel=1e-3), (run, i + 1, name)


def test_a_run_of_the_older_code_resumes_and_evaluates(tmp_path):
    # Before every iteration was checkpointed, files held checkpoint_every (10) and
    # progress.csv could hold rows after the checkpoint: every committed policy_seed0.pt does.
    whole, cut = str(tmp_path / "whole"), str(tmp_path / "cut")
    trpo_ou.train(tiny_config(), whole, quiet=True)
    trpo_ou.train(tiny_config(total_steps=1200), cut, quiet=True)
    later = read_rows(os.path.join(whole, "progress.csv"), drop=set())[3]  # row 4
    with open(os.path.join(cut, "progress.csv"), "a", newline="") as f:
        csv.DictWriter(f, trpo_ou.COLUMNS).writerow(later)
    ckpt = trpo_ou.load_checkpoint(os.path.join(cut, "checkpoint.pt"))[0]
    ckpt["config"].update(checkpoint_every=10, total_steps=2000)
    torch.save(ckpt, os.path.join(cut, "checkpoint.pt"))
    with open(os.path.join(cut, "config.json")) as f:
        config = json.load(f)
    config.update(checkpoint_every=10, total_steps=2000)
    with open(os.path.join(cut, "config.json"), "w") as f:
        json.dump(config, f)
    out = run_main("--eval", cut, "--episodes", "1")
    assert out.returncode == 0 and "Pendulum-v1: 1 episode" in out.stdout, out.stderr
    assert run_main("--resume", cut, "--quiet").returncode == 0
    assert read_rows(os.path.join(cut, "progress.csv")) == read_rows(
        os.path.join(whole, "progress.csv"))


@pytest.mark.slow
def test_sigterm_saves_a_checkpoint_and_the_run_resumes(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                             "Pendulum-v1", "--total-steps", "1000000", "--batch-steps", "200",
                             "--hidden", "16,16", "--vf-epochs", "2", "--logdir", str(run),
                             "--quiet"],
                            stderr=subprocess.PIPE, text=True, cwd=HERE)
    deadline = time.time() + 60
    while time.time() < deadline and (not (run / "progress.csv").exists()
                                      or len(read_rows(run / "progress.csv")) < 2):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "--resume" in err and "Traceback" not in err
    ckpt = trpo_ou.load_checkpoint(run / "checkpoint.pt")[0]
    assert ckpt["counters"][0] == len(read_rows(run / "progress.csv"))


def test_a_stop_signal_while_a_row_is_saved_waits_for_its_checkpoint(tmp_path, monkeypatch):
    # The race CI once met: SIGTERM between a row and its checkpoint left one row more than
    # the checkpoint held. Here the signal arrives while the second checkpoint is built.
    state_of, calls = trpo_ou.state_of, []

    def signalled_state_of(trainer):
        calls.append(trainer.iteration)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return state_of(trainer)
    monkeypatch.setattr(trpo_ou, "state_of", signalled_state_of)
    run = tmp_path / "run"
    with pytest.raises(SystemExit) as stopped:
        trpo_ou.train(tiny_config(), str(run), quiet=True)
    assert stopped.value.code == 128 + signal.SIGTERM and calls == [1, 2]
    ckpt = trpo_ou.load_checkpoint(run / "checkpoint.pt")[0]
    assert ckpt["counters"][0] == len(read_rows(run / "progress.csv")) == 2


def test_a_nan_batch_is_rejected_and_the_run_goes_on(monkeypatch):
    trainer = trpo_ou.Trainer(tiny_config())
    next(trainer.run())
    original = trpo_ou.compute_gae

    def poisoned(rewards, *args):
        rewards = rewards.copy()
        rewards[7] = float("nan")  # one NaN reward: NaN advantages and value targets
        return original(rewards, *args)
    monkeypatch.setattr(trpo_ou, "compute_gae", poisoned)
    before = [p.detach().clone() for p in [*trainer.policy.parameters(), *trainer.value.parameters()]]
    row = next(trainer.run())
    after = [*trainer.policy.parameters(), *trainer.value.parameters()]
    assert row["nonfinite"] == 2 and row["kl"] == 0.0  # the policy step and the critic fit
    assert all(torch.equal(b, a) for b, a in zip(before, after))
    monkeypatch.setattr(trpo_ou, "compute_gae", original)
    row = next(trainer.run())
    assert row["nonfinite"] == 0 and row["kl"] > 0
    assert all(torch.isfinite(p).all() for p in trainer.policy.parameters())


def test_a_budget_below_the_first_warm_up_still_trains_one_iteration(tmp_path):
    # the first reset's warm-up (10 steps) already reaches the budget of 10
    trainer = trpo_ou.train(tiny_config(ou_start=True, total_steps=10, batch_steps=10),
                            str(tmp_path), quiet=True)
    assert trainer.iteration == 1 and len(read_rows(tmp_path / "progress.csv")) == 1


def test_a_checkpoint_of_another_env_is_refused(tmp_path):
    trpo_ou.train(tiny_config(), str(tmp_path / "pendulum"), quiet=True)
    trpo_ou.train(tiny_config(env="Hopper-v5"), str(tmp_path / "hopper"), quiet=True)
    os.replace(tmp_path / "pendulum" / "checkpoint.pt", tmp_path / "hopper" / "checkpoint.pt")
    out = run_main("--resume", str(tmp_path / "hopper"))
    assert out.returncode != 0 and "is for Pendulum-v1" in out.stderr and "Traceback" not in out.stderr


# --------------------------------------------------------------- bad input
@pytest.mark.parametrize(("args", "message"), [
    (["--env", "Walkr2d-v5"], "Walkr2d"),
    (["--env", "CartPole-v1"], "Box"),
    (["--total-steps", "0"], "--total-steps"),
    (["--batch-steps", "-5"], "--batch-steps"),
    (["--ou", "--ou-sigma", "-0.1"], "--ou-sigma must be"),
    (["--ou", "--ou-theta", "0"], "--ou-theta must be"),
    (["--ou", "--ou-dt", "0"], "--ou-dt must be"),
    (["--ou", "--warmup-steps", "-1"], "--warmup-steps must be"),
    (["--resume", "no/such/dir"], "no run directory no/such/dir"),
    (["--total-steps", "many"], "not a whole number"),
    (["--total-steps", "1e5.5"], "not a whole number"),
    (["--env", "Walker2d-v3"], "use Walker2d-v5"),
    (["--video", "x.gif"], "--video works only with --eval"),
    (["--episodes", "3", "--video", "x.gif"], "--episodes, --video work only with --eval"),
    (["--eval", "x", "--env", "Hopper-v5"], "--env does nothing with --eval"),
    (["--resume", "x", "--env", "Walker2d-v5"], "--env is not for --resume"),
    (["--resume", "x", "--eval", "y"], "do not go together"),
    (["--policy-noise-rho", "1"], "--policy-noise-rho"),
    (["--ou", "--warmup-prob", "1.5"], "--warmup-prob must be"),
    (["--ou-x0", "one"], "invalid choice"),
    (["--ou", "--warmup-sigma", "-0.1"], "--warmup-sigma must be"),
    (["--ou", "--warmup-dt", "0"], "--warmup-dt must be"),
    (["--ou", "--warmup-sigma", "nan"], "--warmup-sigma must be"),
    (["--ou", "--ou-dt", "inf", "--total-steps", "1"], "--ou-dt must be finite"),
    (["--ou-start", "--warmup-dt", "inf", "--total-steps", "1"], "--warmup-dt must be finite"),
    (["--ou", "--no-ou-explore", "--total-steps", "1"], "does not go with --no-ou-start"),
    (["--log-std-init", "nan"], "--log-std-init must be finite"),
    (["--batch-steps", "1"], "--batch-steps must be >= 2"),  # one step: advantages all 0
    (["--logdir", ""], "argument --logdir: an empty path"),  # not the default runs/...
    (["--eval", " "], "argument --eval: an empty path"),
    (["--no-such-flag"], "unrecognized"),
])
def test_bad_input_is_one_line_and_nonzero(args, message, tmp_path):
    logdir = [] if {"--resume", "--eval"} & set(args) else ["--logdir", str(tmp_path / "run")]
    out = run_main(*args, *logdir)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and message in out.stderr


@pytest.mark.slow
def test_bad_input_through_the_real_command_line():
    # (the other bad inputs are checked in-process, by test_bad_input_is_one_line_and_nonzero)
    cases = [(["--no-such-flag"], "unrecognized"),  # argparse's own error
             (["--env", "Walker2d-v3"], "use Walker2d-v5")]  # an error from inside Gymnasium
    procs = [subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), *args],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=HERE) for args, _ in cases]  # side by side: seconds each
    for proc, (args, message) in zip(procs, cases):
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 1 and "Traceback" not in err, args
        assert len(err.strip().splitlines()) == 1 and message in err, args


def test_overwrite_starts_afresh_and_a_torn_row_is_dropped_on_resume(tmp_path):
    run = str(tmp_path / "run")
    trpo_ou.train(tiny_config(seed=1), run, quiet=True, overlap=False)
    original = trpo_ou.Sampler.collect

    def stop_at_once(self, *args):
        raise KeyboardInterrupt
    trpo_ou.Sampler.collect = stop_at_once
    try:
        with pytest.raises(KeyboardInterrupt):
            trpo_ou.train(tiny_config(seed=2), run, overwrite=True, quiet=True, overlap=False)
    finally:
        trpo_ou.Sampler.collect = original
    assert not os.path.exists(os.path.join(run, "checkpoint.pt"))  # no stale run to resume
    out = run_main("--resume", run, "--quiet")
    assert out.returncode == 1 and "stopped in its first iteration" in out.stderr
    # A run killed mid-row: the torn last line is dropped and recomputed.
    whole = str(tmp_path / "whole")
    trpo_ou.train(tiny_config(), whole, quiet=True, overlap=False)
    expected = read_rows(os.path.join(whole, "progress.csv"))
    ckpt = trpo_ou.load_checkpoint(os.path.join(whole, "checkpoint.pt"))[0]
    cut = str(tmp_path / "cut")
    trpo_ou.train(tiny_config(total_steps=1200), cut, quiet=True, overlap=False)
    with open(os.path.join(cut, "progress.csv"), "a") as f:
        f.write("4,1600,0,8,-1200.5,20")  # half a row, no newline
    ckpt = trpo_ou.load_checkpoint(os.path.join(cut, "checkpoint.pt"))[0]
    ckpt["config"]["total_steps"] = 2000  # continue the same run to the longer budget
    torch.save(ckpt, os.path.join(cut, "checkpoint.pt"))
    trpo_ou.train(None, cut, resume=True, quiet=True, overlap=False)
    assert read_rows(os.path.join(cut, "progress.csv")) == expected


class NoLimitEnv(FallingEnv):
    """Registered without max_episode_steps: there is no TimeLimit in the stack."""

    def __init__(self, render_mode=None):
        super().__init__(falls=0)


gym.register("NoLimit-v0", entry_point=NoLimitEnv)


def test_env_without_time_limit_trains_with_the_strategy():
    env = trpo_ou.make_env("NoLimit-v0", {"steps": 3, "rng": 0})
    assert isinstance(env, trpo_ou.OUStartStates) and not trpo_ou.find_wrapper(
        env, gym.wrappers.TimeLimit)
    trainer = trpo_ou.Trainer(tiny_config(env="NoLimit-v0", ou_start=True, ou_explore=True,
                                          eval_every=0))
    row = next(trainer.run())
    assert row["warmup_steps"] == 10 and row["env_steps"] == 410  # no episode ends: one warm-up
    state = trpo_ou.get_env_state(trainer.sampler.env)
    assert state["elapsed"] is None and state["warmup"]["counts"] == (10, 0)  # no TimeLimit
    other = trpo_ou.make_env("NoLimit-v0", {"steps": 3, "rng": 1})
    trpo_ou.set_env_state(other, state)
    assert other.steps_taken == 10 and other.np_random.bit_generator.state == \
        trainer.sampler.env.np_random.bit_generator.state


@pytest.mark.slow
def test_missing_mujoco_says_how_to_install_it(tmp_path):
    (tmp_path / "mujoco.py").write_text("raise ImportError('no mujoco here')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}  # shadows the real package
    out = subprocess.run([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env", "Walker2d-v5",
                          "--logdir", str(tmp_path / "run")], capture_output=True, text=True,
                         env=env, cwd=HERE, timeout=120, check=False)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "pip install" in out.stderr


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("short") / "run"
    trpo_ou.train(tiny_config(total_steps=400, batch_steps=200), str(run), quiet=True)
    return run


@pytest.fixture(scope="module")
def six_rows(tmp_path_factory):
    run = tmp_path_factory.mktemp("six") / "run"
    trpo_ou.train(tiny_config(total_steps=600, batch_steps=100), str(run), quiet=True)
    return run


DAMAGES = {  # what a user or a crash might leave in progress.csv (lines: header, rows 1-6)
    "row 4 garbage": lambda lines: lines[:4] + [b"x\x07y,zz\r\n"] + lines[5:],
    "a field too many": lambda lines: lines[:4] + [lines[4].rstrip() + b",1\r\n"] + lines[5:],
    "a field too few": lambda lines: lines[:4] + [lines[4].split(b",", 1)[1]] + lines[5:],
    "row 4 deleted": lambda lines: lines[:4] + lines[5:],
    "NOTANUMBER": lambda lines: lines[:4] + [b",".join([*lines[4].split(b",")[:4], b"NOTANUMBER",
                                                        *lines[4].split(b",")[5:]])] + lines[5:],
    "a NUL byte": lambda lines: lines[:4] + [lines[4].replace(b",", b",\0", 1)] + lines[5:],
    "row 4 twice": lambda lines: lines[:5] + lines[4:],
    "invalid UTF-8": lambda lines: lines[:4] + [lines[4].replace(b",", b",\xff", 1)] + lines[5:],
    "last row torn": lambda lines: lines[:6] + [lines[6][:10]],
    "header only": lambda lines: lines[:1],
    "deleted": None,
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_history_is_rebuilt_from_the_checkpoint_and_kept_aside(six_rows, tmp_path,
                                                                         damage):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    progress = run / "progress.csv"
    original = progress.read_bytes()
    if DAMAGES[damage]:
        progress.write_bytes(b"".join(DAMAGES[damage](original.splitlines(keepends=True))))
    else:
        progress.unlink()
    damaged = progress.read_bytes() if progress.exists() else None
    out = run_main("--resume", run, "--total-steps", 800, "--quiet")
    assert out.returncode == 0 and "rebuilt from checkpoint.pt, iterations 1-6" in out.stderr
    assert progress.read_bytes().startswith(original)  # rows 1-6 byte for byte, then 7, 8
    assert [r["iteration"] for r in read_rows(progress)] == [str(i) for i in range(1, 9)]
    if damaged is None:
        assert "was missing" in out.stderr and not (run / "progress.csv.damaged").exists()
    else:  # the damaged file is kept, and named
        assert (run / "progress.csv.damaged").read_bytes() == damaged
        assert "a copy is kept as" in out.stderr and "progress.csv.damaged" in out.stderr


def test_a_checkpoint_with_a_flipped_bit_or_another_models_state_is_refused(six_rows, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    good = (run / "checkpoint.pt").read_bytes()
    import struct
    import zipfile
    with zipfile.ZipFile(run / "checkpoint.pt") as zf:  # where each member's bytes lie
        spans = []
        for info in zf.infolist():
            name_len, extra_len = struct.unpack("<HH", good[info.header_offset + 26:
                                                            info.header_offset + 30])
            start = info.header_offset + 30 + name_len + extra_len
            spans += range(start, start + info.compress_size)
    rng = np.random.default_rng(0)
    for _ in range(5):  # single bit flips in what the checkpoint holds (not its padding)
        flipped = bytearray(good)
        at = int(rng.choice(spans))
        flipped[at] ^= 1 << int(rng.integers(8))
        (run / "checkpoint.pt").write_bytes(bytes(flipped))
        before = {p.name: p.read_bytes() for p in run.iterdir()}
        for args in (["--resume", run, "--total-steps", 800], ["--eval", run]):
            out = run_main(*args)
            assert out.returncode == 1 and "Traceback" not in out.stderr, (at, out.stderr)
            assert len(out.stderr.strip().splitlines()) == 1 and "damaged" in out.stderr
        assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_a_checkpoint_holding_another_models_simulator_state_is_refused(tmp_path):
    runs = {}
    for env in ("Hopper-v5", "Walker2d-v5"):  # the same spaces' kinds, other models
        runs[env] = tmp_path / env
        trpo_ou.train(tiny_config(env=env, total_steps=200, batch_steps=100), str(runs[env]),
                      quiet=True)
    hopper, _ = trpo_ou.load_checkpoint(str(runs["Hopper-v5"]))
    walker, _ = trpo_ou.load_checkpoint(str(runs["Walker2d-v5"]))
    walker["sampler"]["env"]["mujoco"] = hopper["sampler"]["env"]["mujoco"]
    torch.save(walker, runs["Walker2d-v5"] / "checkpoint.pt")
    before = {p.name: p.read_bytes() for p in runs["Walker2d-v5"].iterdir()}
    out = run_main("--resume", runs["Walker2d-v5"], "--total-steps", 400)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "does not fit Walker2d-v5: its simulator state is of another model" in out.stderr
    assert {p.name: p.read_bytes() for p in runs["Walker2d-v5"].iterdir()} == before


def test_config_json_that_disagrees_with_the_checkpoint_is_refused_naming_the_setting(
        six_rows, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "gamma": 0.5}))
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    out = run_main("--resume", run, "--total-steps", 800)
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1
    assert "config.json in" in out.stderr and "says --gamma 0.5, its checkpoint 0.99" in out.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


@pytest.mark.parametrize("name", ["run.lock", "progress.csv.tmp", "checkpoint.pt.tmp",
                                  "config.json.tmp"])
def test_no_write_follows_a_link_planted_in_the_run_directory(six_rows, tmp_path, name):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    (run / "run.lock").unlink(missing_ok=True)
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    (run / name).symlink_to(target)
    out = run_main("--resume", run, "--total-steps", 800)
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and f"{name} is a symbolic link" in out.stderr
    assert target.read_text() == "keep me\n" and (run / name).is_symlink()
    assert not (run / "progress.csv").is_symlink()


@pytest.mark.parametrize("args, says", [
    (["--ou-sigma", "0.9"], "--ou-sigma does nothing without --ou-start or --ou-explore or --ou"),
    (["--warmup-steps", "30"], "--warmup-steps does nothing without --ou-start or --ou"),
    (["--ou-explore", "--warmup-prob", "0.5"], "--warmup-prob does nothing without --ou-start"),
    (["--explore-noise", "white"], "--explore-noise does nothing without --ou-explore or --ou"),
    (["--ou-start", "--explore-noise", "white"], "--explore-noise does nothing without"),
    (["--total-steps", "1e30"], "--total-steps must be at most 100,000,000,000, got 1,000,000"),
    (["--ou", "--ou-sigma", "1e300"], "--ou-sigma must be at most 100, got 1e+300"),
    (["--ou", "--ou-theta", "1e300"], "--ou-theta must be at most 1000, got 1e+300"),
    (["--ou", "--ou-dt", "1e300"], "--ou-dt must be at most 100, got 1e+300"),
    (["--vf-lr", "1e300"], "--vf-lr must be at most 1, got 1e+300"),
    (["--log-std-init", "-1e5", "--total-steps", "0"], "--total-steps must be > 0"),  # parsed
])
def test_flags_that_do_nothing_and_absurd_scales_are_refused(args, says, tmp_path):
    out = run_main(*args, "--logdir", tmp_path / "run")
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert says in out.stderr and not (tmp_path / "run").exists()


def test_negative_numbers_in_scientific_form_are_values():
    assert trpo_ou.negative_values(["--log-std-init", "-1e5", "--ou"]) == [
        "--log-std-init=-1e5", "--ou"]
    assert trpo_ou.negative_values(["--seed", "-3"]) == ["--seed=-3"]
    assert trpo_ou.negative_values(["--ou", "-x"]) == ["--ou", "-x"]  # not a number


def test_a_run_that_goes_non_finite_says_so_as_it_happens_and_at_its_end(tmp_path,
                                                                         monkeypatch):
    def diverge(value_net, *args):
        with torch.no_grad():
            for p in value_net.parameters():
                p.fill_(float("nan"))
    monkeypatch.setattr(trpo_ou, "fit_value", diverge)
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "run", "--quiet",
                   *TINY_FLAGS.split(), "--total-steps", 300)
    assert out.returncode == 0
    warnings_ = [line for line in out.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings_) == 1 and "iteration 1 has non-finite values" in warnings_[0]
    assert "note: 3 iterations of this session had non-finite values, the first 1" in out.stderr


def test_a_run_of_the_installed_command_records_the_package_version(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")
    monkeypatch.setattr(trpo_ou.subprocess, "run", no_git)
    monkeypatch.setattr(trpo_ou.importlib.metadata, "version",
                        lambda name: "0.1.0" if name == "trpo-ou" else None)
    assert trpo_ou.code_version() == {"commit": None, "clean": None, "version": "0.1.0"}


def test_a_new_run_that_loses_its_new_folder_to_another_leaves_it_alone(tmp_path, monkeypatch):
    # Two fresh starts on one new folder at once: this one makes it, the other takes its lock
    # first (here, between the two). The loser is refused and leaves the winner's folder.
    import fcntl
    run, real, held = tmp_path / "run", trpo_ou.lock_run_dir, []

    def other_run_locks_first(run_dir):
        f = open(os.path.join(run_dir, "run.lock"), "a+")  # noqa: SIM115
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        f.write("4242\n")
        f.flush()
        held.append(f)
        return real(run_dir)
    monkeypatch.setattr(trpo_ou, "lock_run_dir", other_run_locks_first)
    out = run_main("--env", "Pendulum-v1", "--logdir", run, *TINY_FLAGS.split())
    assert out.returncode == 1 and "is in use by process 4242" in out.stderr
    assert (run / "run.lock").exists() and os.path.samestat(os.fstat(held[0].fileno()),
                                                           os.stat(run / "run.lock"))
    held[0].close()


def test_suggested_commands_quote_a_path_with_spaces(tmp_path):
    run = tmp_path / "my runs" / "a b"
    out = run_main("--env", "Pendulum-v1", "--logdir", run, *TINY_FLAGS.split(), "--total-steps",
                   200)
    assert f"--eval '{run}'" in out.stdout
    again = run_main("--resume", run)
    assert f"--resume '{run}' --total-steps N" in again.stdout


@pytest.mark.slow
def test_a_closed_stdout_is_no_failure_the_run_goes_on_quietly(tmp_path):
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                             "Pendulum-v1", "--logdir", str(tmp_path / "run"),
                             *TINY_FLAGS.split(), "--total-steps", "1000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=HERE)
    proc.stdout.readline()  # `| head -1`: one line, then the reader is gone
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0 and err == "", err
    assert len(read_rows(tmp_path / "run" / "progress.csv")) == 10


@pytest.mark.parametrize("args, says", [
    (["--eval", "README.md"], "README.md is not a checkpoint"),
    (["--env", "walker2d-v5"], "no such env id; use Walker2d-v5"),
])
def test_messages_say_what_is_wrong(args, says):
    out = run_main(*args)
    assert out.returncode == 1 and says in out.stderr and len(out.stderr.splitlines()) == 1


def test_a_one_episode_eval_has_no_spread(six_rows):
    out = run_main("--eval", six_rows, "--episodes", 1)
    assert out.returncode == 0 and "1 episode, return" in out.stdout and "+-" not in out.stdout


@pytest.mark.slow
def test_a_stop_signal_at_any_moment_stops_with_one_line_and_leaves_a_whole_run(tmp_path):
    # Fault injection: SIGINT or SIGTERM at many moments, from the imports (torch's, about a
    # second) through the first iterations and their writes; two at a time, one per core.
    delays = [0.25, 0.4, 0.6, 0.9, 1.2, 1.5, 1.8, 2.2, 2.7, 3.3]  # after the first line
    for pair in range(0, len(delays), 2):
        procs = []
        for i in range(pair, pair + 2):
            run = tmp_path / f"run{i}"
            procs.append((i, run, subprocess.Popen(
                [sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env", "Pendulum-v1",
                 "--logdir", str(run), *TINY_FLAGS.split(), "--total-steps", "1e5", "--quiet"],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=HERE)))
        start = time.monotonic()
        for i, run, proc in procs:
            time.sleep(max(0.0, start + delays[i] - time.monotonic()))
            proc.send_signal(signal.SIGINT if i % 2 else signal.SIGTERM)
        for i, run, proc in procs:
            _, err = proc.communicate(timeout=60)
            signum = signal.SIGINT if i % 2 else signal.SIGTERM
            assert proc.returncode in (128 + signum, -signum), (delays[i], proc.returncode, err)
            assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, (delays[i], err)
            if not run.exists():
                continue  # stopped before it made its folder
            assert not list(run.glob("*.tmp")), delays[i]
            json.loads((run / "config.json").read_text())  # whole
            if (run / "checkpoint.pt").exists():  # the rows agree with the checkpoint
                ckpt, _ = trpo_ou.load_checkpoint(str(run))
                assert (run / "progress.csv").read_bytes() == ckpt["progress"].encode(), delays[i]
                trainer, history = trpo_ou.resume_trainer(str(run))  # a resume would take it
                assert history.notes == [] and trainer.iteration == ckpt["counters"][0]


def without_saved_rows(run):
    """The run's checkpoint as an older version wrote it: without progress.csv's rows."""
    ckpt, _ = trpo_ou.load_checkpoint(str(run))
    del ckpt["progress"]
    torch.save(ckpt, run / "checkpoint.pt")


@pytest.mark.parametrize("damage, says", [
    ("row 4 garbage", "line 5 is damaged (2 fields, not 18)"),
    ("a field too many", "line 5 is damaged (19 fields, not 18)"),
    ("a field too few", "line 5 is damaged (17 fields, not 18)"),
    ("row 4 deleted", "line 5 is damaged (iteration '5' where 4 belongs)"),
    ("NOTANUMBER", "line 5 is damaged (a field that is not a number)"),
    ("a NUL byte", "line 5 is damaged"),
    ("row 4 twice", "line 6 is damaged (iteration '4' where 5 belongs)"),
    ("invalid UTF-8", "line 5 is damaged (not UTF-8 text)"),
    ("last row torn", "line 7 is damaged"),
    ("header only", "line 2 is damaged (iteration 1 is missing)"),
    ("deleted", "line 1 is damaged (the file is missing)"),
])
def test_a_damaged_history_of_an_older_checkpoint_is_refused_naming_its_line(
        six_rows, tmp_path, damage, says):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    without_saved_rows(run)
    progress = run / "progress.csv"
    if DAMAGES[damage]:
        progress.write_bytes(b"".join(DAMAGES[damage](progress.read_bytes().splitlines(
            keepends=True))))
    else:
        progress.unlink()
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    out = run_main("--resume", run, "--total-steps", 800)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and says in out.stderr, out.stderr
    assert "restore the file from a copy, or start the run again with --overwrite" in out.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


@pytest.mark.parametrize("old", [False, True])
def test_rows_after_the_checkpoint_are_dropped_and_said_to_be(six_rows, tmp_path, old):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    if old:
        without_saved_rows(run)
    progress = run / "progress.csv"
    lines = progress.read_bytes().splitlines(keepends=True)
    progress.write_bytes(b"".join(lines + [lines[6].replace(b"6,", b"7,", 1), b"8,12"]))
    out = run_main("--resume", run, "--total-steps", 800, "--quiet")
    assert out.returncode == 0 and "dropped 2 rows of" in out.stderr and "recomputed" in out.stderr
    assert [r["iteration"] for r in read_rows(progress)] == [str(i) for i in range(1, 9)]


@pytest.mark.parametrize("damage, message", [
    ("no iteration column", "is damaged or not trpo_ou.py's: its header has no iteration"),
    ("a column of the user's", "it has columns trpo_ou.py does not write (note)"),
])
def test_a_foreign_progress_csv_of_an_older_checkpoint_is_refused(six_rows, tmp_path, damage,
                                                                 message):
    run = tmp_path / "run"
    shutil.copytree(six_rows, run)
    without_saved_rows(run)
    progress = run / "progress.csv"
    lines = progress.read_text().splitlines(keepends=True)
    if damage == "no iteration column":
        progress.write_text("".join(lines).replace("iteration,", "iter,", 1))
    else:
        progress.write_text("".join(line.rstrip("\r\n") + ",note\r\n" for line in lines))
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    out = run_main("--resume", run, "--total-steps", 800)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and message in out.stderr, out.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_damaged_checkpoint_and_existing_run_are_refused_without_damage(tmp_path):
    run = tmp_path / "run"
    assert run_main("--env", "Pendulum-v1", "--total-steps", "400", "--batch-steps", "200",
                    "--logdir", str(run)).returncode == 0
    before = {p: (run / p).read_bytes() for p in ("progress.csv", "config.json")}
    again = run_main("--env", "Pendulum-v1", "--logdir", str(run))
    assert again.returncode != 0 and "--overwrite" in again.stderr
    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")
    for args in (["--resume", str(run)], ["--eval", str(run)]):
        out = run_main(*args)
        assert out.returncode != 0 and "damaged" in out.stderr and "Traceback" not in out.stderr
    assert before == {p: (run / p).read_bytes() for p in before}


# ------------------------------------------------------------ CLI and eval
@pytest.mark.slow
def test_command_line_run_logs_every_column_and_evaluates(tmp_path):
    run = tmp_path / "run"
    out = run_cli("--env", "Pendulum-v1", "--ou", "--total-steps", "1000", "--batch-steps", "250",
                  "--eval-every", "500", "--eval-episodes", "2", "--hidden", "16,16",
                  "--vf-epochs", "2", "--logdir", str(run))
    assert out.returncode == 0, out.stderr
    assert "steps/s" in out.stdout
    rows = read_rows(run / "progress.csv", drop=set())
    assert set(trpo_ou.COLUMNS) <= set(rows[0]) and len(rows) == 4
    assert [r["eval_return"] != "" for r in rows] == [False, True, False, True]
    steps = [int(r["env_steps"]) for r in rows]
    assert steps[-1] >= 1000 and steps[-1] == 4 * 250 + int(rows[-1]["warmup_steps"])
    config = json.loads((run / "config.json").read_text())
    assert config["ou_start"] and config["ou_explore"] and "mujoco" in config["versions"]
    scored = run_main("--eval", str(run), "--episodes", "2")  # the same path, in-process
    assert scored.returncode == 0 and "return" in scored.stdout


def test_eval_of_a_checkpoint_uses_the_saved_normaliser(tmp_path, monkeypatch):
    trainer = trpo_ou.train(tiny_config(env="Hopper-v5"), str(tmp_path / "run"), quiet=True)
    returns, lengths = trpo_ou.watch(str(tmp_path / "run" / "checkpoint.pt"), episodes=3)
    expected, expected_lengths = trpo_ou.evaluate(trainer.eval_env, trainer.policy,
                                                  trainer.obs_norm, 3, trainer.cfg.eval_seed)
    np.testing.assert_array_equal(returns, expected)
    np.testing.assert_array_equal(lengths, expected_lengths)
    # Without its normaliser the same policy acts differently.
    trainer.obs_norm.enabled = False
    unnormalised, _ = trpo_ou.evaluate(trainer.eval_env, trainer.policy, trainer.obs_norm, 3,
                                       trainer.cfg.eval_seed)
    assert not np.allclose(unnormalised, expected)
    with pytest.raises(trpo_ou.UserError, match=r"--episodes must be in \[1, 10,000\], got 0"):
        trpo_ou.watch(str(tmp_path / "run"), episodes=0)  # not the default 10
    with pytest.raises(trpo_ou.UserError, match="its folder does not exist"):  # before filming
        trpo_ou.watch(str(tmp_path / "run"), video=str(tmp_path / "none" / "clip.gif"))
    with pytest.raises(trpo_ou.UserError, match="its folder is a file"):
        trpo_ou.watch(str(tmp_path / "run"), video=str(tmp_path / "run" / "config.json" / "c.gif"))
    monkeypatch.setattr(trpo_ou.os, "access", lambda path, mode: False)  # a read-only mount
    monkeypatch.setattr(trpo_ou, "evaluate", lambda *a: pytest.fail("evaluated before the check"))
    with pytest.raises(trpo_ou.UserError, match="its folder cannot be written"):
        trpo_ou.watch(str(tmp_path / "run"), video=str(tmp_path / "clip.gif"))


@pytest.mark.slow
def test_video_is_written(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
    trpo_ou.train(tiny_config(env="InvertedPendulum-v5", total_steps=400, batch_steps=200),
                  str(tmp_path / "run"), quiet=True)
    path = str(tmp_path / "clip.gif")
    try:
        returns, lengths = trpo_ou.watch(str(tmp_path / "run"), video=path)
    except trpo_ou.UserError as e:
        pytest.skip(f"rendering unavailable here: {e}")
    assert len(returns) == 1  # with a video, only the filmed episode is played
    assert sorted(os.listdir(tmp_path)) == ["clip.gif", "run"]  # no temporary left
    if sys.platform.startswith("linux"):  # an empty MUJOCO_GL is an unset one: egl
        class Chosen(Exception):
            pass

        def chosen(*args, **kwargs):  # no filming: only the back end chosen is checked
            raise Chosen(os.environ["MUJOCO_GL"])
        with monkeypatch.context() as m:
            m.setenv("MUJOCO_GL", "")
            m.setattr(trpo_ou, "make_env", chosen)
            with pytest.raises(Chosen, match="^egl$"):
                trpo_ou.watch(str(tmp_path / "run"), video=str(tmp_path / "empty.gif"))
    with open(path, "rb") as f:
        assert f.read(6) in (b"GIF89a", b"GIF87a")
    from PIL import Image
    with Image.open(path) as gif:
        frames = gif.n_frames
    # InvertedPendulum renders at 25 frames/s: every step is a GIF frame.
    out = capsys.readouterr().out
    assert frames == lengths[0] and f"({frames} frames of a {lengths[0]}-step" in out
    assert "\r" not in out  # not a terminal: no carriage-return counter
    old, handler = (tmp_path / "clip.gif").read_bytes(), signal.getsignal(signal.SIGTERM)

    def stopped_mid_write(self, f, *args, **kwargs):  # a SIGTERM while the GIF is written
        f.write(b"GIF89a, half of it")
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the write")
    monkeypatch.setattr(Image.Image, "save", stopped_mid_write)
    with pytest.raises(SystemExit) as stopped:
        trpo_ou.main(["--eval", str(tmp_path / "run"), "--video", path])
    assert stopped.value.code == 143  # 128 + SIGTERM
    assert capsys.readouterr().err == "trpo_ou.py: stopped by signal 15; nothing was " \
        "half-written\n"
    assert sorted(os.listdir(tmp_path)) == ["clip.gif", "run"]  # no temporary left
    assert (tmp_path / "clip.gif").read_bytes() == old
    assert signal.getsignal(signal.SIGTERM) == handler


@pytest.mark.slow
def test_a_renderer_that_fails_or_a_bad_mujoco_gl_is_one_line(tmp_path):
    trpo_ou.train(tiny_config(env="InvertedPendulum-v5", total_steps=400, batch_steps=200),
                  str(tmp_path / "run"), quiet=True)
    bad_gl = ("trpo_ou.py: error: invalid value for environment variable MUJOCO_GL: bogus ("
              "egl renders headless, osmesa without a GPU; unset, trpo_ou.py films with egl)")
    failed = "trpo_ou.py: error: rendering failed ("
    # Gymnasium's renderer refuses glx on any machine; its half-made viewer's __del__ fails in
    # turn, which Python would print as a traceback. GLFW without a display warns twice first.
    cases = {"glx": failed + "RuntimeError: ", "bogus": bad_gl, "glfw": failed}
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    procs = {gl: subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--eval",
                                   str(tmp_path / "run"), "--video", str(tmp_path / f"{gl}.gif")],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env={**env, "MUJOCO_GL": gl}) for gl in cases}  # side by side
    for gl, message in cases.items():
        _, err = procs[gl].communicate(timeout=120)
        assert procs[gl].returncode == 1 and err.startswith(message), (gl, err)
        assert len(err.strip().splitlines()) == 1, (gl, err)
    assert sorted(os.listdir(tmp_path)) == ["run"]


def test_a_run_that_never_steps_says_so_and_hints_name_the_command_used(tmp_path,
                                                                        monkeypatch):
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "a", *TINY_FLAGS.split(),
                   "--total-steps", "200", "--log-std-init", "100")  # every step non-finite
    assert out.returncode == 0 and "watch it: python trpo_ou.py --eval " in out.stdout
    assert out.stderr.endswith("note: no TRPO step of this session was accepted (its rows of "
                               "progress.csv: accepted 0), so the policy did not change: check "
                               "its settings\n")
    assert out.stderr.startswith("warning: iteration 1 has non-finite values (nonfinite 1")
    monkeypatch.setattr(sys, "argv", ["/somewhere/bin/trpo-ou"])  # pip install .'s command
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "b", *TINY_FLAGS.split(),
                   "--total-steps", "200")
    assert out.returncode == 0 and out.stderr == "", out.stderr  # its step was accepted
    assert f"watch it: trpo-ou --eval {tmp_path / 'b'}\n" in out.stdout


def test_a_write_that_fails_otherwise_does_not_say_free_space(tmp_path, monkeypatch):
    run = tmp_path / "run"
    original = trpo_ou.atomic_write

    def folder_gone(path, *args):  # the run directory deleted under a live run, say
        if path.endswith("checkpoint.pt"):
            raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), path)
        return original(path, *args)
    monkeypatch.setattr(trpo_ou, "atomic_write", folder_gone)
    out = run_main("--env", "Pendulum-v1", "--logdir", run, *TINY_FLAGS.split(),
                   "--total-steps", "200")
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "No such file or directory while writing " in out.stderr
    assert "free space" not in out.stderr and "start it again with --overwrite" in out.stderr


def test_a_full_disk_is_one_line_and_loses_nothing(tmp_path, monkeypatch):
    run = tmp_path / "run"
    trpo_ou.train(tiny_config(total_steps=400, batch_steps=200), str(run), quiet=True)
    before = {p: (run / p).read_bytes() for p in ("checkpoint.pt", "config.json")}

    class FullDisk(io.RawIOBase):  # the disk fills after the first write
        def __init__(self, f):
            self.f, self.calls = f, 0

        def writable(self):
            return True

        def write(self, b):
            self.calls += 1
            if self.calls > 1:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return self.f.write(b)
    real_save = torch.save
    with pytest.raises(RuntimeError) as wrapped:  # as on a real full disk: torch's zip writer
        real_save({"x": torch.zeros(3)}, FullDisk(io.BytesIO()))  # wraps the OSError
    assert isinstance(wrapped.value.__context__, OSError)
    monkeypatch.setattr(torch, "save", lambda obj, f: real_save(obj, FullDisk(f)))
    out = run_main("--resume", run, "--total-steps", 800)
    assert out.returncode == 1 and "No space left on device while writing" in out.stderr
    assert f"{run / 'checkpoint.pt'}; nothing already written is lost" in out.stderr
    assert "checkpoint.pt holds its last whole iteration; continue with" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert (run / "checkpoint.pt").read_bytes() == before["checkpoint.pt"]  # the last good one
    assert sorted(os.listdir(run)) == ["checkpoint.pt", "config.json", "progress.csv",
                                    "run.lock"]  # no .tmp
    # Row 3 was written before its checkpoint failed; a resume redoes it.
    assert len(read_rows(run / "progress.csv")) == 3
    # A new run whose config.json cannot be written leaves no empty run directory behind.
    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(trpo_ou.json, "dump", no_space)
    (tmp_path / "new").mkdir()
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "new" / "run", "--defaults",
                   "v1", *TINY_FLAGS.split())
    assert out.returncode == 1 and "No space left on device" in out.stderr
    assert os.listdir(tmp_path / "new") == []


def test_step_counts_accept_scientific_and_underscored_forms():
    assert [trpo_ou.count(t) for t in ("100000", "100_000", "1e5", "1.5e5")] == \
        [100_000, 100_000, 100_000, 150_000]


def test_help_shows_each_default_once():
    out = run_main("--help")
    assert out.returncode == 0 and "(default: None)" not in out.stdout
    text = " ".join(out.stdout.split())  # argparse wraps help lines
    # One per setting, plus --logdir and --episodes.
    assert text.count("(default: ") == len(dataclasses.fields(trpo_ou.Config)) + 2
    assert "(default: 1000000)" in text and "(default: runs/ENV_VARIANT_seedSEED_TIME)" in text


def test_resume_says_what_it_does_and_extends_the_budget(tmp_path):
    args = ["--env", "Pendulum-v1", "--batch-steps", "200", "--eval-every", "500",
            "--eval-episodes", "1", "--hidden", "16,16", "--quiet"]
    short, long = str(tmp_path / "short"), str(tmp_path / "long")
    out = run_main(*args, "--total-steps", "1200", "--logdir", short)
    assert out.returncode == 0 and f"training trpo on Pendulum-v1, seed 0, for 1,200 steps " \
        f"into {short}" in out.stdout and f"--eval {short}" in out.stdout
    out = run_main("--resume", short)
    assert out.returncode == 0 and "is finished (1,200 of 1,200 steps)" in out.stdout
    out = run_main("--resume", short, "--total-steps", "1e3")
    assert out.returncode != 0 and "already has 1,200 steps" in out.stderr
    out = run_main("--resume", short, "--total-steps", "1200")  # its own budget: as without
    assert out.returncode == 0 and "is finished (1,200 of 1,200 steps)" in out.stdout
    out = run_main("--resume", short, "--total-steps", "2_000", "--quiet")
    assert out.returncode == 0 and "1,200 of 2,000 steps done, 800 left" in out.stdout
    assert run_main(*args, "--total-steps", "2000", "--logdir", long).returncode == 0
    extended, whole = read_rows(tmp_path / "short" / "progress.csv"), read_rows(
        tmp_path / "long" / "progress.csv")
    # Identical, but for the evaluation that the short budget's end added at 1,200 steps.
    assert len(extended) == len(whole) == 10 and extended[5]["eval_return"] != ""
    assert whole[5]["eval_return"] == "" and extended[4:] != whole[4:]
    for row in (extended[5], whole[5]):
        row["eval_return"] = row["eval_std"] = ""
    assert extended == whole
    assert json.loads((tmp_path / "short" / "config.json").read_text())["total_steps"] == 2000


def test_eval_of_a_folder_without_checkpoint_is_one_line(tmp_path):
    trpo_ou.train(tiny_config(total_steps=400), str(tmp_path / "run"), quiet=True)
    os.makedirs(tmp_path / "cell")
    os.replace(tmp_path / "run" / "checkpoint.pt", tmp_path / "cell" / "policy_seed0.pt")
    out = run_main("--eval", str(tmp_path / "cell"))
    assert out.returncode == 1 and "no checkpoint at" in out.stderr and out.stderr.count("\n") == 1
    out = run_main("--eval", str(tmp_path / "cell" / "policy_seed0.pt"), "--episodes", "1")
    assert out.returncode == 0 and "Pendulum-v1: 1 episode, return" in out.stdout
    os.makedirs(tmp_path / "run" / "checkpoint.pt")  # a folder where the file should be
    for args in (["--eval", tmp_path / "run"], ["--resume", tmp_path / "run"]):
        out = run_main(*args)
        assert out.returncode == 1 and out.stderr == f"trpo_ou.py: error: no checkpoint at " \
            f"{tmp_path / 'run' / 'checkpoint.pt'}: it is a folder\n", out.stderr


# ---------------------------------------------------------------- learning
@pytest.mark.slow
def test_learns_inverted_pendulum():
    cfg = trpo_ou.Config(env="InvertedPendulum-v5", total_steps=25_000, batch_steps=1000,
                         eval_every=0, eval_episodes=5)
    trainer = trpo_ou.Trainer(cfg)
    first = next(trainer.run())["train_return"]  # 1000 steps of InvertedPendulum: many episodes
    while trainer.env_steps < cfg.total_steps:
        row = next(trainer.run())
    assert first < 50 and row["eval_return"] >= 500


# ---- bad input and faults (issue 21)
@pytest.mark.parametrize("args, says", [
    (["--seed", "-1"], "--seed must be an integer in [0, 2^32 - 1], got -1"),
    (["--seed", "99999999999999999999999"], "got 99999999999999999999999"),
    (["--eval-seed", "-5"], "--eval-seed must be an integer in [0, 2^32 - 1]"),
    (["--batch-steps", "100000000", "--total-steps", "1000"], "at most 10,000,000"),
    (["--batch-steps", "5000", "--total-steps", "1000"], "more than --total-steps 1,000"),
    (["--cg-iters", "100000"], "--cg-iters must be at most 1,000"),
    (["--eval-episodes", "1e9"], "--eval-episodes must be at most 10,000"),
    (["--ou-start", "--warmup-retries", "1e9"], "--warmup-retries must be at most 1,000"),
    (["--hidden", "100000,100000"], "GiB for one iteration on Pendulum-v1, more than half"),
    # [OU] a part switched on, and off again by another setting: it would train something else
    (["--ou-explore", "--ou-sigma", "0"], ("--ou-sigma 0 gives part 2 (exploration) no noise: "
                                           "these settings amount to plain TRPO (no OU flag); "
                                           "give that instead")),
    (["--ou", "--ou-sigma", "0"], "amount to --ou-start alone"),
    (["--ou-start", "--warmup-steps", "0"], "--warmup-steps 0 gives part 1 no warm-up"),
    (["--ou", "--warmup-prob", "0"], "amount to --ou-explore alone"),
    # an env id's typo is named before the budget's checks
    (["--env", "Walker2d-v9", "--batch-steps", "5000", "--total-steps", "1000"],
     "cannot make Walker2d-v9"),
])
def test_bad_settings_are_refused_in_one_line_before_anything_is_made(tmp_path, args, says):
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "run", *args)
    assert out.returncode == 1 and says in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_a_zero_action_warm_up_is_not_refused():  # --ou-start --ou-sigma 0: the study's start_sigma0
    trpo_ou.Config(ou_start=True, ou_sigma=0.0).validate()
    trpo_ou.check_bounds(trpo_ou.Config(ou_start=True, ou_sigma=0.0))


def test_a_run_checks_its_settings_once_and_makes_two_envs(tmp_path, monkeypatch):
    made, checked = [], []
    make_env, check_bounds = trpo_ou.make_env, trpo_ou.check_bounds
    monkeypatch.setattr(trpo_ou, "make_env", lambda *a, **k: made.append(a) or make_env(*a, **k))
    monkeypatch.setattr(trpo_ou, "check_bounds", lambda cfg: checked.append(1) or check_bounds(cfg))
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "run", "--quiet",
                   *TINY_FLAGS.split(), "--total-steps", "100", "--no-overlap")
    assert out.returncode == 0, out.stderr
    assert len(made) == 2 and len(checked) == 1  # the training env and the evaluation env
    with pytest.raises(trpo_ou.UserError, match="at most 1,000"):  # a script's run: checked too
        trpo_ou.train(tiny_config(cg_iters=10 ** 5), str(tmp_path / "script"))
    assert not (tmp_path / "script").exists()


def test_trainer_from_a_script_runs_on_one_thread():
    torch.set_num_threads(2)
    try:
        trpo_ou.Trainer(tiny_config())
        assert torch.get_num_threads() == 1  # as the command line, and faster
    finally:
        torch.set_num_threads(1)


def wait_for_rows(run, n, deadline=60):
    stop = time.time() + deadline
    while time.time() < stop and (not (run / "progress.csv").exists()
                                  or len(read_rows(run / "progress.csv")) < n):
        time.sleep(0.05)


@pytest.mark.slow
def test_a_run_directory_in_use_is_refused_and_kill_9_leaves_a_resumable_run(tmp_path):
    run = tmp_path / "run"
    first = subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                              "Pendulum-v1", "--total-steps", "4000", "--batch-steps", "200",
                              "--hidden", "16,16", "--vf-epochs", "1", "--eval-every", "0",
                              "--logdir", str(run), "--quiet"], cwd=HERE,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_rows(run, 3)
        first.send_signal(signal.SIGSTOP)  # held still, lock and all: it cannot finish meanwhile
        for second in (["--resume", run], ["--env", "Pendulum-v1", "--logdir", run, "--overwrite"]):
            out = run_main(*second)
            assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1, out.stderr
            assert f"{run} is in use by process {first.pid}: a run directory has one writer" in \
                out.stderr
        assert first.poll() is None  # the first run is still there
        first.kill()  # SIGKILL: no handler runs; the OS drops its lock with it
        first.wait(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
    # its files are whole (it may leave checkpoint.pt.tmp, never half a .pt): a row per
    # checkpointed iteration, and a new writer may now go on
    iterations = trpo_ou.load_checkpoint(str(run))[0]["counters"][0]
    assert [int(r["iteration"]) for r in read_rows(run / "progress.csv")][:iterations] == \
        list(range(1, iterations + 1))
    assert run_main("--resume", run, "--quiet").returncode == 0
    assert [int(r["iteration"]) for r in read_rows(run / "progress.csv")] == list(range(1, 21))
    assert sorted(os.listdir(run)) == ["checkpoint.pt", "config.json", "progress.csv", "run.lock"]


def test_the_lock_is_shared_with_the_holder_that_passes_its_open_file(tmp_path, monkeypatch):
    # experiments/reproduce.py locks run.lock, then starts trpo_ou.py with that open file
    import fcntl
    run = tmp_path / "run"
    run.mkdir()
    with open(run / "run.lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        out = run_main("--env", "Pendulum-v1", "--logdir", run, *TINY_FLAGS.split(),
                       "--total-steps", "200")
        assert out.returncode == 1 and "is in use by process" in out.stderr  # another file
        monkeypatch.setenv("TRPO_OU_LOCK_FD", str(held.fileno()))
        out = run_main("--env", "Pendulum-v1", "--logdir", run, *TINY_FLAGS.split(),
                       "--total-steps", "200")
        assert out.returncode == 0, out.stderr  # the same open file: its own lock


class Payload:
    """Unpickling it runs code: it writes the file ``marker``."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


@pytest.mark.parametrize("how", ["eval", "resume"])
def test_a_checkpoint_with_a_pickle_payload_is_refused_and_does_not_run(tmp_path, how):
    run, marker = tmp_path / "run", tmp_path / "marker"
    trpo_ou.train(tiny_config(total_steps=400), str(run), quiet=True)
    ckpt = trpo_ou.load_checkpoint(str(run))[0]
    torch.save({**ckpt, "policy": Payload(marker)}, run / "checkpoint.pt")
    out = run_main("--eval", run) if how == "eval" else run_main("--resume", run,
                                                                  "--total-steps", 800)
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "refused" in out.stderr and "it asks to build exec, which no checkpoint holds" in \
        out.stderr
    assert "nothing of it was run" in out.stderr and not marker.exists()


class ObjectArray:
    """Pickles as a numpy array of dtype object built from allowed types alone (no BUILD of
    the dtype), which torch's safe loader lets through."""

    def __init__(self, items):
        self.items = items

    def __reduce__(self):
        rebuild, args, state = np.array([0.0]).__reduce__()
        return rebuild, args, (state[0], (len(self.items),), ObjectDtype(), state[3],
                               list(self.items))


class ObjectDtype:
    def __reduce__(self):
        return np.dtype, ("O",)


def test_a_checkpoint_with_bad_settings_or_object_arrays_is_one_line(tmp_path):
    run = tmp_path / "run"
    trpo_ou.train(tiny_config(total_steps=400), str(run), quiet=True)
    good = trpo_ou.load_checkpoint(str(run))[0]
    for name, ckpt, says in [
            ("seed", {**good, "config": {**good["config"], "eval_seed": -1}},
             "holds a bad setting: --eval-seed must be an integer in [0, 2^32 - 1], got -1"),
            ("hidden", {**good, "config": {**good["config"], "hidden": 5}},
             "damaged or foreign checkpoint"),
            ("objects", {**good, "obs_norm": {**good["obs_norm"],  # torch.save's own form
                                              "mean": np.array([1.0, 2.0, "x"], dtype=object)}},
             "refused"),
            ("crafted", {**good, "obs_norm": {**good["obs_norm"],  # past the loader's types
                                              "mean": ObjectArray([1.0, 2.0, "x"])}},
             "it holds a numpy array of dtype object")]:
        torch.save(ckpt, tmp_path / f"{name}.pt")
        out = run_main("--eval", tmp_path / f"{name}.pt")
        assert out.returncode == 1 and says in out.stderr, (name, out.stderr)
        assert len(out.stderr.strip().splitlines()) == 1, (name, out.stderr)
    (tmp_path / "plain.pt").write_bytes(pickle.dumps({"config": {}}))  # not torch's format
    out = run_main("--eval", tmp_path / "plain.pt")
    assert out.returncode == 1 and "damaged or foreign checkpoint" in out.stderr
    assert "weights_only" not in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_trpo_update_refuses_actions_that_would_broadcast():
    policy, obs, actions = _policy_batch()  # act_dim 2; (n,) actions would broadcast to (n, n)
    n = obs.shape[0]
    for bad in [(actions[:, 0], torch.randn(n)), (actions, torch.randn(n, 1))]:  # a ValueError:
        with pytest.raises(ValueError, match=r"trpo_update: actions \("):  # python -O keeps it
            trpo_ou.trpo_update(policy, obs, *bad)


def test_a_new_run_that_cannot_take_its_lock_leaves_nothing(tmp_path, monkeypatch):
    import fcntl

    def no_locks(*args):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))
    monkeypatch.setattr(fcntl, "flock", no_locks)
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "run", *TINY_FLAGS.split())
    assert out.returncode == 1 and "cannot lock" in out.stderr and "No locks available" in \
        out.stderr
    assert not (tmp_path / "run").exists()


def test_the_algorithm_half_calls_nothing_below_the_plumbing_banner():
    # The reading rule of STYLE.md: the first half stands alone, near 700 lines (no hard
    # limit: a check is never traded for a line; this bound catches a half that sprawls).
    import ast
    with open(os.path.join(HERE, "trpo_ou.py")) as f:
        source = f.read()
    banner = source.index("\n# PLUMBING")
    first = source[:banner].rsplit("\n", 1)[0]  # up to the ==== line above the banner
    assert first.count("\n") <= 815  # 780 before --workers (Segments, ready, fit_critic)
    below = {node.name for node in ast.parse(source).body[0:]
             if isinstance(node, (ast.FunctionDef, ast.ClassDef))
             and node.lineno > first.count("\n") + 1}
    below |= {t.id for node in ast.parse(source).body if isinstance(node, ast.Assign)
              and node.lineno > first.count("\n") + 1 for t in node.targets
              if isinstance(t, ast.Name)}
    used = {n.id for n in ast.walk(ast.parse(first)) if isinstance(n, ast.Name)}
    assert below and not used & below, sorted(used & below)


def python_blocks(path):
    """The ```python blocks of a Markdown file, as printed."""
    with open(path) as f:
        return re.findall(r"^```python\n(.*?)^```$", f.read(), re.DOTALL | re.MULTILINE)


@pytest.mark.slow
def test_the_reuse_snippets_run_as_printed(tmp_path):
    # each as its own __main__, from a folder outside the checkout, as a user with the
    # project installed would (one interpreter for all: torch's import takes seconds)
    blocks = python_blocks(os.path.join(HERE, "docs", "reuse.md"))
    blocks += python_blocks(os.path.join(HERE, "README.md"))
    assert len(blocks) == 5
    for i, code in enumerate(blocks):
        (tmp_path / f"snippet{i}.py").write_text(code)
    runner = ("import runpy, sys\nfor p in sys.argv[1:]:\n    print('== ' + p, flush=True)\n"
              "    runpy.run_path(p, run_name='__main__')")
    out = subprocess.run([sys.executable, "-c", runner, *(f"snippet{i}.py" for i in range(5))],
                         cwd=tmp_path, timeout=120, capture_output=True, text=True, check=False,
                         env={**os.environ, "PYTHONPATH": HERE})
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr
    assert out.stdout.count("== snippet") == 5
    assert "episode of" in out.stdout and "'accepted'" in out.stdout


@pytest.mark.committed
def test_every_committed_policy_loads_safely_and_one_scores_as_committed():
    paths = sorted(glob.glob(os.path.join(HERE, "results", "*", "*", "policy_seed0.pt")))
    assert len(paths) >= 50
    for path in paths:  # numpy arrays, RNG states and MuJoCo's MjData: all safe to rebuild
        ckpt, cfg = trpo_ou.load_checkpoint(path)
        assert ckpt["config"]["env"] == cfg.env and cfg.env in path
    out = run_main("--eval", os.path.join(HERE, "results", "InvertedPendulum-v5", "trpo",
                                          "policy_seed0.pt"), "--episodes", "1")
    assert out.returncode == 0 and "InvertedPendulum-v5: 1 episode, return 1000.0" in out.stdout


def test_ou_noise_takes_the_command_line_words_for_x0():
    np.testing.assert_array_equal(OUNoise(3, x0="zero").x, np.zeros(3))
    assert OUNoise(3, x0="stationary", rng=0).x.std() > 0
    with pytest.raises(ValueError, match="'zero', 'stationary' or an array"):
        OUNoise(3, x0="zeros")


def test_resume_in_a_folder_without_a_run_leaves_it_as_it_was(tmp_path):
    out = run_main("--resume", tmp_path)
    assert out.returncode == 1 and "no checkpoint.pt in" in out.stderr and os.listdir(tmp_path) == []


def test_a_logdir_that_is_a_file_is_named_so(tmp_path):
    (tmp_path / "file").write_text("")
    out = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "file")
    assert out.returncode == 1 and "file is not a directory" in out.stderr


def test_a_run_stopped_in_its_first_iteration_starts_again_with_overwrite(tmp_path,
                                                                          monkeypatch):
    cfg = tiny_config(total_steps=1200)
    trpo_ou.train(cfg, str(tmp_path / "whole"), quiet=True, overlap=False)
    original = trpo_ou.Sampler.collect

    def killed(self, *args):  # like kill -9 during the first iteration
        raise KeyboardInterrupt
    monkeypatch.setattr(trpo_ou.Sampler, "collect", killed)
    with pytest.raises(KeyboardInterrupt):
        trpo_ou.train(cfg, str(tmp_path / "cut"), quiet=True, overlap=False)
    monkeypatch.setattr(trpo_ou.Sampler, "collect", original)
    assert sorted(os.listdir(tmp_path / "cut")) == ["config.json", "progress.csv", "run.lock"]
    again = run_main("--env", "Pendulum-v1", "--logdir", tmp_path / "cut")
    assert again.returncode == 1 and "stopped in its first iteration; pass --overwrite" in \
        again.stderr
    resumed = run_main("--resume", tmp_path / "cut")
    assert resumed.returncode == 1 and "start it again with its flags and --overwrite" in \
        resumed.stderr
    trpo_ou.train(cfg, str(tmp_path / "cut"), overwrite=True, quiet=True, overlap=False)
    assert read_rows(tmp_path / "cut" / "progress.csv") == \
        read_rows(tmp_path / "whole" / "progress.csv")


def test_every_iteration_is_checkpointed(tmp_path, monkeypatch):
    original, calls = trpo_ou.Sampler.collect, []

    def killed_in_third(self, *args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, *args)
    monkeypatch.setattr(trpo_ou.Sampler, "collect", killed_in_third)
    with pytest.raises(KeyboardInterrupt):
        trpo_ou.train(tiny_config(), str(tmp_path / "run"), quiet=True, overlap=False)
    assert trpo_ou.load_checkpoint(tmp_path / "run" / "checkpoint.pt")[0]["counters"][0] == 2


def test_a_stop_in_the_middle_of_an_iteration_keeps_the_last_whole_one(tmp_path, monkeypatch):
    """The signal lands after a batch was collected (the env has moved on): the run must
    keep the state after the previous iteration, not the one the env is in."""
    cfg = tiny_config(total_steps=2400, ou_explore=True)
    trpo_ou.train(cfg, str(tmp_path / "whole"), quiet=True, overlap=False)
    original, calls = trpo_ou.Sampler.collect, []

    def signalled(self, *args):
        batch = original(self, *args)
        calls.append(1)
        if len(calls) == 4:
            os.kill(os.getpid(), signal.SIGTERM)
        return batch
    monkeypatch.setattr(trpo_ou.Sampler, "collect", signalled)
    with pytest.raises(SystemExit) as stopped:
        trpo_ou.train(cfg, str(tmp_path / "cut"), quiet=True, overlap=False)
    monkeypatch.setattr(trpo_ou.Sampler, "collect", original)
    assert stopped.value.code == 128 + signal.SIGTERM
    assert trpo_ou.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")[0]["counters"][0] == 3
    trpo_ou.train(None, str(tmp_path / "cut"), resume=True, quiet=True, overlap=False)
    assert read_rows(tmp_path / "cut" / "progress.csv") == \
        read_rows(tmp_path / "whole" / "progress.csv")


def test_a_second_stop_signal_does_not_break_the_first_stop(tmp_path, monkeypatch):
    def signalled(self, *args):
        os.kill(os.getpid(), signal.SIGTERM)
    monkeypatch.setattr(trpo_ou.Sampler, "collect", signalled)

    def impatient_print(*args, **kwargs):  # a second SIGTERM while the stop is reported
        if kwargs.get("file") is sys.stderr:
            os.kill(os.getpid(), signal.SIGTERM)
        print(*args, **kwargs)
    monkeypatch.setattr(trpo_ou, "print", impatient_print, raising=False)
    with pytest.raises(SystemExit) as stopped:
        trpo_ou.train(tiny_config(), str(tmp_path / "run"), quiet=True, overlap=False)
    assert stopped.value.code == 128 + signal.SIGTERM


@pytest.mark.slow
def test_a_stop_signal_ends_a_huge_batch_at_once(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                             "Pendulum-v1", "--batch-steps", "1000000", "--total-steps", "1e7",
                             "--logdir", str(run)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=HERE)
    deadline = time.time() + 60
    while time.time() < deadline and not (run / "progress.csv").exists():
        time.sleep(0.1)
    time.sleep(0.5)  # into the collection of the first batch (minutes long)
    sent = time.time()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert time.time() - sent < 5  # about a second, on a loaded machine
    assert proc.returncode == 128 + signal.SIGTERM and "Traceback" not in err
    assert "there is no checkpoint yet" in err
    assert not (run / "checkpoint.pt").exists() and (run / "config.json").exists()


def test_evaluate_scores_the_mean_action_from_plain_resets(tmp_path):
    trainer = trpo_ou.train(tiny_config(env="InvertedPendulum-v5", total_steps=800,
                                        batch_steps=200, log_std_init=-1.0),
                            str(tmp_path / "run"), quiet=True)
    layers = [(m.weight.detach().double().numpy(), m.bias.detach().double().numpy())
              for m in trainer.policy.mean if isinstance(m, torch.nn.Linear)]
    env, expected = gym.make("InvertedPendulum-v5"), []
    for i in range(3):  # a hand-written deterministic loop: the mean action, nothing else
        obs, _ = env.reset(seed=trainer.cfg.eval_seed + i)
        total, done = 0.0, False
        while not done:
            h = np.clip((obs - trainer.obs_norm.mean) / trainer.obs_norm.std, -10, 10)
            for k, (w, b) in enumerate(layers):
                h = h @ w.T + b
                h = np.tanh(h) if k < len(layers) - 1 else h
            action = 3.0 * np.clip(h, -1, 1)  # InvertedPendulum-v5 acts in [-3, 3]
            obs, reward, terminated, truncated, _ = env.step(action)
            total, done = total + reward, terminated or truncated
        expected.append(total)
    returns, _ = trpo_ou.evaluate(trainer.eval_env, trainer.policy, trainer.obs_norm, 3,
                                  trainer.cfg.eval_seed)
    np.testing.assert_allclose(returns, expected, rtol=1e-12)


# ---------------------------------------------------------------- plot.py
# plot.py's own mode: the learning curves of the runs of trpo_ou.py (the study's figures
# and tables are tested in experiments/).

import plot


def plot_main(*args):
    """plot.main(args) here, as (exit status, stdout, stderr)."""
    out = call_main(plot.main, *args)
    return out.returncode, out.stdout, out.stderr


@pytest.fixture(scope="module")
def user_runs(tmp_path_factory):
    """runs/: TRPO on seeds 0 and 1, TRPO + OU on seed 0, as a user makes them."""
    runs = tmp_path_factory.mktemp("plot") / "runs"
    for name, kw in [("trpo0", {}), ("trpo1", {"seed": 1}),
                     ("ou0", {"ou_start": True, "ou_explore": True})]:
        trpo_ou.train(trpo_ou.Config(env="Pendulum-v1", total_steps=800, batch_steps=200,
                                     hidden="16,16", vf_epochs=1, eval_every=400,
                                     eval_episodes=1, **kw), str(runs / name), quiet=True)
    return runs


def test_plot_counts_seeds_not_runs_and_says_when_runs_share_one(user_runs, tmp_path,
                                                                 monkeypatch):
    runs = tmp_path / "runs"
    shutil.copytree(user_runs / "trpo0", runs / "a")
    shutil.copytree(user_runs / "trpo0", runs / "b")  # the same seed, twice
    shutil.copytree(user_runs / "trpo1", runs / "c")
    drawn = []
    monkeypatch.setattr(plot, "save", lambda fig, path: drawn.append(fig))
    code, _, err = plot_main(runs)
    assert code == 0 and "3 runs of TRPO share seed 0" in err
    legend = [t.get_text() for t in drawn[0].axes[0].get_legend().get_texts()]
    assert legend == ["TRPO (3 runs of 2 seeds)"]
    for fig in drawn:
        plot.pyplot().close(fig)


def test_plot_draws_a_users_runs_a_figure_per_env_seeds_pooled(user_runs, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(user_runs, runs)
    pooled = {r.where: r.setting for r in plot.load_run_dirs([runs])}
    assert sorted(pooled.values()) == ["trpo", "trpo", "trpo_ou"]  # the seed is no setting
    code, out, err = plot_main(runs / "trpo0", runs / "ou0")  # two run directories
    figure = runs / "figures" / "curves_Pendulum-v1.png"  # beside them
    assert code == 0 and out == f"wrote {figure}\n", err
    pixels = plot.pyplot().imread(figure)  # a PNG that decodes, with curves on it, not a blank
    assert pixels.ndim == 3 and len(np.unique(pixels.reshape(-1, pixels.shape[2]), axis=0)) > 20
    # A run of another setting (max_kl), one of another env, one from before the accepted
    # and improvement columns: each its own line or figure.
    for name, change in [("kl", {"max_kl": 0.02}), ("other", {"env": "Other-v0"})]:
        shutil.copytree(runs / "trpo0", runs / name)
        config = json.loads((runs / name / "config.json").read_text())
        (runs / name / "config.json").write_text(json.dumps({**config, **change}))
    old = runs / "old"
    shutil.copytree(runs / "trpo1", old)
    with open(runs / "trpo1" / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(old / "progress.csv", "w", newline="") as f:
        columns = [c for c in rows[0] if c not in ("accepted", "improvement")]
        writer = csv.DictWriter(f, columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    settings = {os.path.basename(r.where): (r.env, r.setting) for r in plot.load_run_dirs([runs])}
    assert settings["kl"] == ("Pendulum-v1", "trpo, max_kl=0.02")
    assert settings["trpo0"] == settings["old"] == ("Pendulum-v1", "trpo, max_kl=0.01")
    assert settings["other"] == ("Other-v0", "trpo")
    code, out, err = plot_main(runs, "--figures", tmp_path / "out")
    assert code == 0 and sorted(out.splitlines()) == [
        f"wrote {tmp_path / 'out' / 'curves_Other-v0.png'}",
        f"wrote {tmp_path / 'out' / 'curves_Pendulum-v1.png'}"]
    assert "the runs are of 2 envs (Other-v0, Pendulum-v1): one figure per env" in err


def test_the_training_panel_says_how_many_iterations_it_averages(user_runs, monkeypatch,
                                                                 tmp_path):
    titles, suptitles = [], []

    def keep_titles(fig, path):
        titles.append([ax.get_title() for ax in fig.axes])
        suptitles.append(fig.get_suptitle())
        plot.pyplot().close(fig)
    monkeypatch.setattr(plot, "save", keep_titles)
    runs = plot.load_run_dirs([user_runs])  # 4 iterations each: 2 averaged, not 5
    plot.plot_curves("Pendulum-v1", runs, None, "")
    one = dataclasses.replace(runs[0], train_steps=runs[0].train_steps[:3],
                              train_return=runs[0].train_return[:3])  # 1 averaged
    plot.plot_curves("Pendulum-v1", [one], None, "")
    plot.plot_curves("Pendulum-v1", [one, *runs], None, "")
    assert [t[1] for t in titles] == ["training return (smoothed, 2 iterations)",
                                      "training return",
                                      "training return (smoothed, 1-2 iterations)"]
    assert plot.smooth_window(100) == 5 and plot.smooth_window(9) == 4  # the study's runs: 5
    steps, smoothed = plot.smooth(np.arange(6.0), np.array([1.0, 2, 3, 4, 5, 12]))
    assert steps.tolist() == list(range(6))  # from the first iteration on, window 3
    assert np.allclose(smoothed, [1, 1.5, 2, 3, 4, 7])
    plot.draw_runs([user_runs / "trpo0"], tmp_path)
    plot.draw_runs([user_runs], tmp_path)
    assert [t.split("\n")[0] for t in suptitles[-2:]] == ["Pendulum-v1: 1 run of 1 setting",
                                                          "Pendulum-v1: 3 runs of 2 settings"]


@pytest.mark.parametrize("damage, message", [
    ("empty folder", "no run in it (a run directory of trpo_ou.py holds config.json"),
    ("no config.json", "no config.json (not a run directory of trpo_ou.py?)"),
    ("config.json not JSON", "config.json is damaged: "),
    ("progress.csv empty", "progress.csv is damaged or empty: no header with env_steps"),
    ("progress.csv not a number", "progress.csv, line 3 is damaged (could not convert"),
    ("progress.csv torn", "progress.csv, line 4 is damaged (3 cells, the header has"),
    ("no such folder", "no such folder (pass a run directory or a folder of them)"),
])
def test_plot_refuses_a_bad_run_directory_in_one_line_and_writes_nothing(
        user_runs, tmp_path, damage, message):
    run = tmp_path / "runs" / "run"
    shutil.copytree(user_runs / "trpo0", run)
    progress = run / "progress.csv"
    lines = progress.read_text().splitlines(keepends=True)
    if damage == "empty folder":
        shutil.rmtree(run)
        run.mkdir()
    elif damage == "no config.json":
        (run / "config.json").unlink()
    elif damage == "config.json not JSON":
        (run / "config.json").write_text('{"env": ')
    elif damage == "progress.csv empty":
        progress.write_text("")
    elif damage == "progress.csv not a number":
        progress.write_text("".join(lines[:2] + [lines[2].replace(",", ",x", 1)] + lines[3:]))
    elif damage == "progress.csv torn":
        progress.write_text("".join(lines[:3]) + "4,800,0\n")
    elif damage == "no such folder":
        run = tmp_path / "nowhere"
    code, out, err = plot_main(run)
    assert code == 1 and out == "" and err.startswith("plot.py: error: ") and message in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "runs" / "figures").exists()  # nothing made, not even the folder


def test_plot_of_the_study_needs_its_results_folder_and_refuses_a_mix(tmp_path, user_runs):
    code, _, err = plot_main(user_runs, "--results", tmp_path)
    assert code == 1 and "RUN_DIR and --results do not go together" in err
    code, _, err = plot_main("--docs")  # the docs blocks are experiments/report.py's
    assert code == 1 and "unrecognized arguments: --docs" in err
    code, _, err = plot_main("--results", tmp_path / "none")
    assert code == 1 and err == f"plot.py: error: --results {tmp_path / 'none'} is not a folder\n"


@pytest.mark.slow
def test_the_command_line_plots_runs_without_scipy(user_runs, tmp_path):
    # plot.py needs only requirements.txt: a scipy that cannot be imported changes nothing.
    (tmp_path / "scipy").mkdir()
    (tmp_path / "scipy" / "__init__.py").write_text("raise ImportError('no scipy here')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = subprocess.run([sys.executable, os.path.join(HERE, "plot.py"), str(user_runs),
                          "--figures", str(tmp_path / "f")], capture_output=True, text=True,
                         env=env, timeout=120, check=False)
    assert out.returncode == 0 and (tmp_path / "f" / "curves_Pendulum-v1.png").exists(), out.stderr


def fake_study_run(results, env, setting, seed, final, total=1_000_000):
    """A run of the study's layout, 10 rows to 1M steps, its last three evaluations `final`."""
    run = results / env / setting / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": env, "total_steps": total}))
    lines = ["env_steps,train_return,eval_return"]
    lines += [f"{(i + 1) * 100_000},{final / 2},{final if i >= 7 else 0}" for i in range(10)]
    (run / "progress.csv").write_text("\n".join(lines) + "\n")


def test_a_run_short_of_the_studys_budget_is_not_finished(tmp_path, capsys):
    fake_study_run(tmp_path, "Walker2d-v5", "trpo", 0, 4000)  # 1M steps: finished
    fake_study_run(tmp_path, "Walker2d-v5", "trpo", 1, 4000)
    (tmp_path / "Walker2d-v5" / "trpo" / "seed1" / "config.json").unlink()  # still 1M steps
    quick = tmp_path / "Walker2d-v5" / "trpo" / "seed2"  # a quick check at its own budget
    quick.mkdir()
    (quick / "config.json").write_text(json.dumps({"env": "Walker2d-v5", "total_steps": 4096}))
    (quick / "progress.csv").write_text("env_steps,train_return,eval_return\n4096,1,9999\n")
    fake_study_run(tmp_path, "Walker2d-v5", "trpo", 3, 4000)
    (tmp_path / "Walker2d-v5" / "trpo" / "seed3" / "config.json").write_text(
        json.dumps({"total_steps": "1e6"}))  # not a number: as if there were none
    runs = {r.seed: r.in_progress for r in plot.load_runs(tmp_path)}
    assert runs == {0: False, 1: False, 2: True, 3: False}
    err = capsys.readouterr().err
    assert "budget below the study's 1,000,000 steps, so they count as unfinished: " \
        "Walker2d-v5/trpo/seed2" in err and "seed1 has no readable config.json" in err
    assert "in progress" not in err  # said once: a short run is not also "in progress"


def test_the_colored_noise_figure_draws_each_colour_at_std_1_and_its_spectrum(monkeypatch,
                                                                              tmp_path):
    import plot
    drawn = []
    monkeypatch.setattr(plot, "save", lambda fig, path: drawn.append((fig, path)))
    plot.plot_colored_noise(tmp_path / "c.png", steps=512, spectra=100)
    (fig, _), = drawn
    traces = [ax.lines[0].get_ydata() for ax in fig.axes[:5]]
    spectrum = fig.axes[-1]
    assert [line.get_label() for line in spectrum.lines] == [
        "white (beta 0)", "beta 0.5", "pink (beta 1)", "red (beta 2)", "OU (theta 0.15, dt 0.01)"]
    for beta, line in zip([0, 0.5, 1, 2], spectrum.lines):  # each line is its own spectrum
        f, power = line.get_xdata(), line.get_ydata()
        assert abs(np.polyfit(np.log(f), np.log(power), 1)[0] + beta) < 0.15
    white = traces[0]
    assert abs(white.std() - 1) < 0.1 and abs(np.corrcoef(white[1:], white[:-1])[0, 1]) < 0.15
    # the same seed: the four colours share their random coefficients (white's rfft phases)
    phases = [np.angle(np.fft.rfft(t)[1:-1]) for t in traces[:4]]
    assert all(np.allclose(np.cos(p - phases[0]), 1) for p in phases[1:])
    plot.pyplot().close(fig)


def test_seeds_text_joins_runs_of_seeds():
    assert plot.seeds_text([12, 10, 11, 14]) == "10-12, 14"
    assert plot.seeds_text([3]) == "3" and plot.seeds_text([]) == ""


def test_t_interval_is_the_student_t_interval():
    a = [4100, 4500, 3900, 4700, 4300]
    mean, low, high = plot.t_interval(a)
    half = 2.7764451051977934 * np.std(a, ddof=1) / math.sqrt(5)  # t_{0.975, 4}
    assert (mean, low, high) == (4300, 4300 - half, 4300 + half)
    assert all(math.isnan(v) for v in plot.t_interval([1.0])[1:])
    assert plot.t975(61) < plot.t975(60) and abs(plot.t975(10**6) - plot.Z975) < 1e-5


def test_plot_on_a_full_disk_is_one_line_and_keeps_the_old_files(tmp_path, monkeypatch):
    import matplotlib.figure
    figures, results = tmp_path / "figures", tmp_path / "results"
    figures.mkdir()
    results.mkdir()
    (figures / "fig2_gaussian_noise.png").write_bytes(b"the old figure")

    def full_disk(fig, f, **kw):
        f.write(b"half a png")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    with pytest.raises(SystemExit, match="^plot.py: error: no run with evaluations under"):
        plot.main(["--results", str(results), "--figures", str(figures)])  # writes nothing
    assert (figures / "fig2_gaussian_noise.png").read_bytes() == b"the old figure"
    with pytest.raises(SystemExit, match=r"^plot.py: error: --figures .* is not a folder$"):
        plot.main(["--results", str(results), "--figures", str(figures / "fig2_gaussian_noise.png")])
    monkeypatch.setattr(plot, "load_runs", lambda results: ["a run"])  # the figures come first
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full_disk)
    with pytest.raises(SystemExit) as e:
        plot.main(["--results", str(results), "--figures", str(figures)])
    assert str(e.value).startswith("plot.py: error: No space left on device")
    assert os.listdir(figures) == ["fig2_gaussian_noise.png"]  # no temporary, no half file
    assert (figures / "fig2_gaussian_noise.png").read_bytes() == b"the old figure"
    with pytest.raises(SystemExit, match=r"^plot.py: error: --results .* is not a folder"):
        plot.main(["--results", str(tmp_path / "none"), "--figures", str(figures)])


def test_help_is_grouped_with_examples_and_names_what_each_default_set_changes():
    text = trpo_ou.build_parser().format_help()
    for title in trpo_ou.HELP_GROUPS:
        assert f"\n{title}:\n" in text
    assert "examples:\n  python trpo_ou.py --env Walker2d-v5 --ou" in text
    assert "(v1: --log-std-init 0.0; v2: the newest)" in " ".join(text.split())
    grouped = [n for names in trpo_ou.HELP_GROUPS.values() for n in names.split()]
    assert sorted(grouped) == sorted(f.name for f in dataclasses.fields(trpo_ou.Config))


@pytest.mark.parametrize("kwargs, says", [({"steps": -3}, "steps must be a whole number >= 0"),
                                          ({"steps": 2.5}, "steps must be a whole number"),
                                          ({"retries": float("nan")}, "retries must be"),
                                          ({"prob": 2}, "prob must be in [0, 1]")])
def test_the_warm_up_wrapper_checks_its_own_arguments(kwargs, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        trpo_ou.OUStartStates(gym.make("Pendulum-v1"), **kwargs)
    with pytest.raises(ValueError, match="white noise std"):
        WhiteNoise(2, std=-1.0)


def test_gae_ignores_a_nan_value_after_a_death():
    ones = np.ones(3)
    adv, _ = trpo_ou.compute_gae(ones, ones, np.array([1.0, 1.0, np.nan]), np.array([0, 0, 1.0]),
                                 np.array([0, 0, 1.0]), 0.99, 0.95)
    assert np.isfinite(adv).all()
    with pytest.raises(ValueError, match="the rewards' shape"):
        trpo_ou.compute_gae(ones, ones[:2], ones, ones, ones, 0.99, 0.95)


def wait_for_the_first_line(pid, timeout=30.0):
    """Until the script at ``pid`` has run its first line, which gives SIGINT back to the
    default action. Linux's /proc shows the steps: a child of Popen starts with SIGPIPE at
    its default; Python's start-up ignores SIGPIPE, then (microseconds later) catches SIGINT
    until the script's first line (a Ctrl-C before it is Python's own KeyboardInterrupt,
    not the script's). So the line has run once SIGINT is no longer caught after being
    caught, or, should the start-up be over before the first look, once SIGPIPE is ignored
    and SIGINT not caught in two looks 5 ms apart. A script that has already ended (a
    zombie until its parent waits) has nothing to wait for. Elsewhere, or after
    ``timeout``, it returns at once or then."""
    def mask(field):
        if not alive(pid):  # ended, or a zombie
            raise ProcessLookupError(pid)  # an OSError
        with open(f"/proc/{pid}/status") as f:
            return int(next(line for line in f if line.startswith(field + ":")).split()[1], 16)

    def catches_sigint():
        return mask("SigCgt") >> (signal.SIGINT - 1) & 1

    def past_the_first_line():
        return mask("SigIgn") >> (signal.SIGPIPE - 1) & 1 and not catches_sigint()
    seen, end = False, time.monotonic() + timeout
    with contextlib.suppress(OSError, StopIteration):
        while time.monotonic() < end:
            caught = catches_sigint()
            if seen and not caught:
                return
            if not seen and past_the_first_line():
                time.sleep(0.005)
                if past_the_first_line():
                    return
            seen |= bool(caught)
            time.sleep(0.001)


@pytest.mark.slow
def test_ctrl_c_while_plot_or_reproduce_starts_is_one_line_and_130(tmp_path):
    # plot.py imports matplotlib, reproduce.py torch (checking a grid's flags): seconds
    scripts = [[os.path.join(HERE, "plot.py"), "--results", str(tmp_path)],
               [os.path.join(HERE, "experiments", "reproduce.py"), "--groups", "paper",
                "--print-commands", "--results", str(tmp_path / "r")]]
    for delay in (0.4, 0.9):  # after the first line (Python starts in about 0.05 s)
        procs = [subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, cwd=HERE)
                 for args in scripts]
        for proc in procs:  # a loaded machine starts Python slower than that
            wait_for_the_first_line(proc.pid)
        time.sleep(delay)
        for proc in procs:
            proc.send_signal(signal.SIGINT)
        for proc in procs:
            _, err = proc.communicate(timeout=60)
            assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, (delay, err)
            assert proc.returncode in (130, -signal.SIGINT, 0, 1), (delay, proc.returncode, err)


# ------------------------------------------------------------- --workers and --overlap
def hopper_config(**kw):  # episodes of every length, deaths and resets inside a batch
    base = {"env": "Hopper-v5", "total_steps": 1024, "batch_steps": 256, "hidden": "16,16",
            "vf_epochs": 2, "eval_every": 512, "eval_episodes": 1, "seed": 3}
    return trpo_ou.Config(**{**base, **kw})


def trainer_rows(trainer, overlap=None, stop_after=None):
    """The rows of trainer.run(), here or (overlap True/False) through collecting()."""
    rows = []
    with (contextlib.nullcontext() if overlap is None else
          trpo_ou.collecting(trainer, overlap)):
        for row in trainer.run():
            rows.append({k: v for k, v in row.items() if k not in TIMING})
            if len(rows) == stop_after:
                break
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("setting", [{}, {"ou_start": True, "ou_explore": True},
                                     {"policy_noise_rho": 0.5}, {"policy_noise_beta": 1.0}])
def test_worker_processes_give_the_rows_of_one_process(setting):
    # One worker with the overlap is the run of one process, bit for bit; N workers are the
    # Segments of one process (the same N samplers, collected in turn), with or without it.
    def trainer(workers):  # 3 rows: an evaluation in the second, the end-of-run one in the last
        return trpo_ou.Trainer(hopper_config(workers=workers, total_steps=768, **setting))
    alone = {}
    for workers in (1, 2):
        alone[workers] = trainer_rows(trainer(workers))
        for overlap in (True, False):
            assert trainer_rows(trainer(workers), overlap) == alone[workers], (workers, overlap)
    assert alone[1][0]["train_return"] != alone[2][0]["train_return"]  # two envs: another batch
    # Stopped with a batch on its way: this process takes over from the last row, exactly.
    stopped = trainer(2)
    first = trainer_rows(stopped, overlap=True, stop_after=2)
    assert len(alone[2]) == 3 and first + trainer_rows(stopped) == alone[2]


def test_segments_split_the_batch_and_each_keeps_its_own_reward_sum():
    sampler, _ = trpo_ou.make_sampler(hopper_config(workers=2), np.random.SeedSequence(3))
    assert isinstance(sampler, trpo_ou.Segments) and len(sampler.samplers) == 2
    policy = trpo_ou.GaussianPolicy(11, 3, [8])
    batch, _, _ = sampler.collect(policy, lambda o: o, 256)
    assert batch.obs.shape == (256, 11) and batch.episode_ends[[127, 255]].tolist() == [1, 1]
    np.testing.assert_array_equal(batch.next_obs[127], sampler.samplers[0].obs)  # each its own
    # RewardScaler(segments=2) scales each half as a scaler of its own would
    rewards, done = np.arange(1.0, 9.0), np.array([0, 0, 1, 0, 0, 0, 0, 0])
    both = trpo_ou.RewardScaler(0.9, 10.0, segments=2)
    halves = [trpo_ou.RewardScaler(0.9, 10.0) for _ in range(2)]
    both(rewards, done)
    for half, r, d in zip(halves, rewards.reshape(2, 4), done.reshape(2, 4)):
        half(r, d)
    assert both.running == [h.running[0] for h in halves]
    assert math.isclose(both.running[1], 5 * 0.9 ** 3 + 6 * 0.9 ** 2 + 7 * 0.9 + 8)  # its own


def test_workers_need_a_batch_they_can_split_evenly():
    out = run_main("--env", "Pendulum-v1", "--workers", "3", "--batch-steps", "100")
    assert out.returncode == 1 and "--batch-steps 100 must be a multiple of --workers 3" in \
        out.stderr
    out = run_main("--env", "Pendulum-v1", "--workers", "0")
    assert out.returncode == 1 and "--workers must be >= 1" in out.stderr


def test_a_failing_worker_stops_the_run_with_its_error(tmp_path, monkeypatch):
    def unstable(self, *args):  # runs in the worker, a fork of this process
        raise RuntimeError("the simulator is unstable\nat step 12")
    monkeypatch.setattr(trpo_ou.Sampler, "collect", unstable)
    with pytest.raises(trpo_ou.WorkerDied, match="collection worker 1 of 2 failed: "
                       "RuntimeError: the simulator is unstable$"):
        trainer_rows(trpo_ou.Trainer(hopper_config(workers=2)), overlap=True)
    out = run_main("--env", "Pendulum-v1", "--workers", "2", "--logdir", tmp_path / "run",
                   *TINY_FLAGS.split())
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1
    assert "RuntimeError: the simulator is unstable; there is no checkpoint yet" in out.stderr


@pytest.mark.parametrize("overlap", [True, False])
def test_after_a_dead_worker_this_process_goes_on_from_the_last_row(overlap, monkeypatch):
    # A worker dies during iteration 2's TRPO step: with the overlap, ready() meets it while
    # sending batch 3's jobs and keeps it for the next collect, so row 2 stands; without,
    # collect() meets it. Either way this process then continues from row 2, exactly.
    cfg = hopper_config(workers=2, ou_explore=True, policy_noise_rho=0.5)
    alone = trainer_rows(trpo_ou.Trainer(cfg))
    trainer, rows, update = trpo_ou.Trainer(cfg), [], trpo_ou.trpo_update

    def killing(*args, **kwargs):
        if len(rows) == 1:
            pid = trainer.sampler.pids[1]
            os.kill(pid, signal.SIGKILL)
            while alive(pid):  # dead (a zombie, still to be reaped by the run)
                time.sleep(0.01)
        return update(*args, **kwargs)
    monkeypatch.setattr(trpo_ou, "trpo_update", killing)
    with pytest.raises(trpo_ou.WorkerDied, match=r"collection worker 2 of 2 \(process \d+\) "
                       "was killed by signal 9"), trpo_ou.collecting(trainer, overlap):
        for row in trainer.run():
            rows.append({k: v for k, v in row.items() if k not in TIMING})
    monkeypatch.setattr(trpo_ou, "trpo_update", update)
    assert len(rows) == 2
    assert rows + trainer_rows(trainer) == alone


@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="reads /proc (Linux)")
def test_a_dead_critic_process_stops_the_run_in_one_line_and_the_run_resumes(tmp_path,
                                                                              monkeypatch):
    # It dies while it fits (during the TRPO step): the iteration cannot end, so the run
    # stops with its last checkpoint, which a resume continues as if nothing had happened.
    cfg = tiny_config(workers=2, total_steps=2400)
    trpo_ou.train(cfg, str(tmp_path / "whole"), quiet=True, overlap=False)
    update, calls = trpo_ou.trpo_update, []

    def killing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            pid = children_of(os.getpid())[-1]  # the last forked: the critic's
            os.kill(pid, signal.SIGKILL)
        return update(*args, **kwargs)
    monkeypatch.setattr(trpo_ou, "trpo_update", killing)
    with pytest.raises(trpo_ou.UserError, match=r"^the critic's process \(process \d+\) was "
                       "killed by signal 9; checkpoint.pt holds its last whole iteration"):
        trpo_ou.train(cfg, str(tmp_path / "cut"), quiet=True, overlap=True)
    monkeypatch.setattr(trpo_ou, "trpo_update", update)
    # (its last fit may have been sent already: then the next send meets the death)
    assert trpo_ou.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")[0]["counters"][0] in (2, 3)
    trpo_ou.train(None, str(tmp_path / "cut"), resume=True, quiet=True)
    assert read_rows(tmp_path / "cut" / "progress.csv") == \
        read_rows(tmp_path / "whole" / "progress.csv")


def test_after_a_worker_error_this_process_goes_on_from_the_last_row(monkeypatch):
    cfg = hopper_config(workers=2, policy_noise_rho=0.5)
    alone = trainer_rows(trpo_ou.Trainer(cfg))
    collect, calls = trpo_ou.Sampler.collect, []

    def second_fails(self, *args):  # in each worker, a fork: its own count
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("unstable")
        return collect(self, *args)
    monkeypatch.setattr(trpo_ou.Sampler, "collect", second_fails)
    trainer, rows = trpo_ou.Trainer(cfg), []
    with pytest.raises(trpo_ou.WorkerDied, match="failed: RuntimeError: unstable"), \
            trpo_ou.collecting(trainer, overlap=False):
        for row in trainer.run():
            rows.append({k: v for k, v in row.items() if k not in TIMING})
    monkeypatch.setattr(trpo_ou.Sampler, "collect", collect)
    assert len(rows) == 1 and rows + trainer_rows(trainer) == alone


def test_a_stop_while_the_workers_collect_keeps_the_last_whole_iteration(tmp_path,
                                                                        monkeypatch):
    # SIGTERM during the TRPO step, while the critic's process fits and the workers already
    # step the next batch: the checkpoint is the state after the last row, and the resumed
    # run (workers again) gives every row of the run that was never stopped.
    cfg = tiny_config(workers=2, ou_explore=True, ou_start=True, total_steps=2400)
    trpo_ou.train(cfg, str(tmp_path / "whole"), quiet=True, overlap=False)
    update, calls = trpo_ou.trpo_update, []

    def signalled(*args, **kwargs):  # in this process, while the critic's process fits
        calls.append(1)
        if len(calls) == 4:
            os.kill(os.getpid(), signal.SIGTERM)
        return update(*args, **kwargs)
    monkeypatch.setattr(trpo_ou, "trpo_update", signalled)
    with pytest.raises(SystemExit) as stopped:
        trpo_ou.train(cfg, str(tmp_path / "cut"), quiet=True, overlap=True)
    monkeypatch.setattr(trpo_ou, "trpo_update", update)
    assert stopped.value.code == 128 + signal.SIGTERM
    ckpt = trpo_ou.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")[0]
    assert ckpt["counters"][0] == 3 and len(ckpt["sampler"]["workers"]) == 2
    trpo_ou.train(None, str(tmp_path / "cut"), resume=True, quiet=True, overlap=True)
    assert read_rows(tmp_path / "cut" / "progress.csv") == \
        read_rows(tmp_path / "whole" / "progress.csv")


def children_of(pid):
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(p) for p in f.read().split()]


def alive(pid):  # a zombie (dead, not yet reaped) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def started_with_workers(*runs):
    """A trpo_ou.py run in each folder of ``runs`` (folder, workers collecting processes),
    all started at once and returned once each has a checkpoint."""
    procs = [subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                               "Pendulum-v1", "--workers", str(workers), "--overlap",
                               "--total-steps", "1e7", "--logdir", str(run), "--quiet",
                               *TINY_FLAGS.split()], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=HERE)
             for run, workers in runs]
    deadline = time.time() + 60
    while time.time() < deadline and not all((run / "checkpoint.pt").exists() for run, _ in runs):
        time.sleep(0.05)
    for proc, (run, workers) in zip(procs, runs):
        assert (run / "checkpoint.pt").exists(), proc.stderr and proc.kill()
        assert len(children_of(proc.pid)) == workers + 1  # and the critic's process
    return procs


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="reads /proc (Linux)")
def test_a_killed_worker_stops_the_run_in_one_line_and_its_checkpoint_resumes(tmp_path):
    proc, = started_with_workers((tmp_path / "run", 2))
    os.kill(children_of(proc.pid)[1], signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and len(err.strip().splitlines()) == 1, err
    assert re.search(r"collection worker 2 of 2 \(process \d+\) was killed by signal 9; "
                     r"checkpoint.pt holds its last whole iteration; continue with: .*--resume",
                     err), err
    done = trpo_ou.load_checkpoint(tmp_path / "run" / "checkpoint.pt")[0]["counters"][1]
    out = run_main("--resume", tmp_path / "run", "--total-steps", done + 200, "--quiet")
    assert out.returncode == 0, out.stderr
    assert int(read_rows(tmp_path / "run" / "progress.csv")[-1]["env_steps"]) >= done + 200


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="reads /proc (Linux)")
def test_no_worker_outlives_its_run_even_after_kill_9(tmp_path):
    proc, stopped = started_with_workers((tmp_path / "run", 2), (tmp_path / "again", 1))
    workers = children_of(proc.pid)
    proc.kill()  # SIGKILL: no handler runs in the parent
    proc.communicate(timeout=60)
    deadline = time.time() + 10
    while time.time() < deadline and any(map(alive, workers)):
        time.sleep(0.05)
    assert not any(map(alive, workers))
    # and a stop signal ends them with the run
    proc, workers = stopped, children_of(stopped.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM and "stopped by signal 15" in err
    assert not any(map(alive, workers))
