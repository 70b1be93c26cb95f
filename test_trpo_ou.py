"""Tests for trpo_ou.py and ou_noise.py: math against independent references, the OU
strategy's pieces, determinism, resume, bad input and the real command line.

Run:  python -m pytest -q test_trpo_ou.py
"""

import csv
import json
import math
import os
import pickle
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
from ou_noise import OUNoise

HERE = os.path.dirname(os.path.abspath(__file__))
TIMING = {"fps", "time_s"}  # wall-clock columns, the only ones allowed to differ between runs
torch.set_num_threads(1)


def tiny_config(**kw):
    base = {"env": "Pendulum-v1", "total_steps": 2000, "batch_steps": 400, "hidden": "16,16",
            "vf_epochs": 2, "eval_every": 1000, "eval_episodes": 1, "checkpoint_every": 2}
    return trpo_ou.Config(**{**base, **kw})


def read_rows(path, drop=TIMING):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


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
    terminated, chain_ends = np.zeros(n), np.zeros(n)
    terminated[7] = chain_ends[7] = 1  # a death
    chain_ends[18] = 1  # a time limit: bootstrap next_values[18]
    chain_ends[n - 1] = 1  # end of the batch: bootstrap too
    adv, ret = trpo_ou.compute_gae(rewards, values, next_values, terminated, chain_ends, gamma, lam)
    # Reference: A_t = sum_l (gamma lam)^l delta_{t+l} up to the end of t's episode segment.
    expected = np.zeros(n)
    for t in range(n):
        end = next(e for e in range(t, n) if chain_ends[e])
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
    x, kl, k, ok = trpo_ou.line_search(lambda x: (x[0].item(), (x ** 2).sum().item()), x0, step,
                                       max_kl=0.3, backtrack_coef=0.8, max_backtracks=10)
    assert ok and kl <= 0.3 and k == 3 and torch.allclose(x, 0.8 ** 3 * step)


@pytest.mark.parametrize("evaluate", [
    lambda x: (-x[0].item(), 0.0),  # every step makes the surrogate worse
    lambda x: (float("nan") if x.abs().sum() > 0 else 0.0, 0.0),  # non-finite surrogate
    lambda x: (x[0].item(), float("inf") if x.abs().sum() > 0 else 0.0),  # non-finite KL
    lambda x: (x[0].item(), 1.0 if x.abs().sum() > 0 else 0.0),  # KL always above max_kl
])
def test_line_search_rejects_and_returns_x0(evaluate):
    x0 = torch.tensor([0.5, -0.5])
    x, kl, k, ok = trpo_ou.line_search(lambda x: evaluate(x - x0), x0, torch.tensor([1.0, 0.0]),
                                       max_kl=0.1, max_backtracks=5)
    assert not ok and kl == 0.0 and k == 5 and torch.equal(x, x0)


def _policy_batch(seed=0, n=64):
    torch.manual_seed(seed)
    policy = trpo_ou.GaussianPolicy(4, 2, [16])
    obs = torch.randn(n, 4)
    with torch.no_grad():
        mean, log_std = policy(obs)
        actions = mean + log_std.exp() * torch.randn(n, 2)
    return policy, obs, actions


def test_trpo_update_respects_trust_region_and_improves_surrogate():
    policy, obs, actions = _policy_batch()
    adv = torch.randn(obs.shape[0])
    cfg = trpo_ou.Config(max_kl=0.01)
    with torch.no_grad():
        old_mean, old_log_std = (t.clone() for t in policy(obs))
    stats = trpo_ou.trpo_update(policy, obs, actions, adv, cfg)
    with torch.no_grad():
        mean, log_std = policy(obs)
        kl = trpo_ou.gaussian_kl(old_mean, old_log_std, mean, log_std).mean().item()
        ratio = torch.exp(trpo_ou.gaussian_log_prob(actions, mean, log_std)
                          - trpo_ou.gaussian_log_prob(actions, old_mean, old_log_std))
    assert stats["nonfinite"] == 0 and 0 < kl <= cfg.max_kl
    assert math.isclose(stats["kl"], kl, rel_tol=1e-4)
    assert (ratio * adv).mean().item() > adv.mean().item()
    assert not torch.equal(log_std, old_log_std)  # log_std is inside the trust region


@pytest.mark.parametrize("bad", ["nan", "zero"])
def test_trpo_update_leaves_parameters_when_no_step_is_accepted(bad):
    policy, obs, actions = _policy_batch(seed=3)
    adv = torch.randn(obs.shape[0])
    if bad == "nan":
        adv[5] = float("nan")
    else:
        adv.zero_()  # g = 0: no step improves the surrogate
    before = [p.detach().clone() for p in policy.parameters()]
    stats = trpo_ou.trpo_update(policy, obs, actions, adv, trpo_ou.Config())
    assert stats["kl"] == 0.0 and stats["nonfinite"] == (bad == "nan")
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


def test_exploration_noise_reaches_the_env_but_not_the_batch():
    cfg = tiny_config(ou_explore=True, ou_sigma=0.5, norm_obs=False)
    plain = trpo_ou.Sampler(tiny_config(norm_obs=False), np.random.SeedSequence(0))
    noisy = trpo_ou.Sampler(cfg, np.random.SeedSequence(0))
    policy = trpo_ou.GaussianPolicy(3, 1, [16])
    sent = []
    step = noisy.env.step
    noisy.env.step = lambda a: (sent.append(a.copy()), step(a))[1]
    batch_plain, _, _ = plain.collect(policy, lambda o: o, 50)
    batch_noisy, _, _ = noisy.collect(policy, lambda o: o, 50)
    # Same seed: the policy samples a_t of the first step agree; the env got a_t + x_t.
    np.testing.assert_allclose(batch_noisy["actions"][0], batch_plain["actions"][0])
    x1 = OUNoise(1, sigma=0.5, rng=np.random.default_rng(np.random.SeedSequence(0).spawn(4)[2]))
    expected = 2.0 * np.clip(batch_noisy["actions"][0] + x1.sample(), -1, 1)  # Pendulum: +-2
    np.testing.assert_allclose(sent[0], expected)


def test_exploration_noise_restarts_from_zero_each_episode():
    cfg = tiny_config(ou_explore=True, ou_sigma=0.5, norm_obs=False)
    sampler = trpo_ou.Sampler(cfg, np.random.SeedSequence(0))
    states = []
    sample = sampler.explore.sample
    sampler.explore.sample = lambda: (states.append(sampler.explore.x.copy()), sample())[1]
    sampler.collect(trpo_ou.GaussianPolicy(3, 1, [8]), lambda o: o, 450)  # Pendulum: 200 steps
    states = np.array(states)[:, 0]  # the state before each draw
    assert states[0] == 0 and states[200] == 0 and states[400] == 0
    assert np.all(states[1:200] != 0) and np.all(states[201:400] != 0)


def test_truncation_bootstraps_from_the_true_final_observation():
    sampler = trpo_ou.Sampler(tiny_config(norm_obs=False), np.random.SeedSequence(1))
    first_obs = []
    reset = sampler.env.reset

    def recording_reset(**kw):
        out = reset(**kw)
        first_obs.append(out[0])
        return out
    sampler.env.reset = recording_reset
    batch, _, lengths = sampler.collect(trpo_ou.GaussianPolicy(3, 1, [8]), lambda o: o, 450)
    assert batch["bootstrap_at"] == [199, 399, 449] and lengths == [200, 200]
    assert list(np.flatnonzero(batch["chain_ends"])) == [199, 399, 449]
    assert not batch["terminated"].any()  # Pendulum only truncates
    # s_200 (the reset observation) is stored as obs[200]; V must see the final s_200' instead.
    np.testing.assert_array_equal(batch["obs"][200], first_obs[0])
    assert not np.allclose(batch["final_obs"][0], batch["obs"][200])
    np.testing.assert_array_equal(batch["final_obs"][2], sampler.obs)


def test_observation_statistics_are_frozen_during_a_batch():
    trainer = trpo_ou.Trainer(tiny_config())
    seen = []
    norm, collect = trainer.obs_norm, trainer.sampler.collect

    def recording_collect(policy, obs_norm, n):
        seen.append(obs_norm.mean.copy())
        return collect(policy, obs_norm, n)
    trainer.sampler.collect = recording_collect
    trainer.iterate()
    trainer.iterate()
    np.testing.assert_array_equal(seen[0], np.zeros(3))  # first batch: initial statistics
    assert not np.allclose(seen[1], 0) and norm.count > 400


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


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Humanoid-v5"])
def test_interrupted_and_resumed_run_matches_an_uninterrupted_one(tmp_path, monkeypatch, env_id):
    cfg = tiny_config(env=env_id, ou_start=True, ou_explore=True, total_steps=3000)
    trpo_ou.train(cfg, str(tmp_path / "whole"), quiet=True)
    original = trpo_ou.Trainer.iterate

    def crash_after_five(self):  # like kill -9 after row 5 is written, checkpoint at 4
        if self.iteration == 5:
            raise KeyboardInterrupt
        return original(self)
    monkeypatch.setattr(trpo_ou.Trainer, "iterate", crash_after_five)
    with pytest.raises(KeyboardInterrupt):
        trpo_ou.train(cfg, str(tmp_path / "cut"), quiet=True)
    assert len(read_rows(tmp_path / "cut" / "progress.csv")) == 5
    monkeypatch.setattr(trpo_ou.Trainer, "iterate", original)
    trpo_ou.train(None, str(tmp_path / "cut"), resume=True, quiet=True)
    whole = read_rows(tmp_path / "whole" / "progress.csv")
    assert len(whole) > 5
    assert read_rows(tmp_path / "cut" / "progress.csv") == whole


def test_sigterm_saves_a_checkpoint_and_the_run_resumes(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                             "Pendulum-v1", "--total-steps", "1000000", "--batch-steps", "200",
                             "--checkpoint-every", "1000", "--logdir", str(run), "--quiet"],
                            stderr=subprocess.PIPE, text=True, cwd=HERE)
    deadline = time.time() + 60
    while time.time() < deadline and (not (run / "progress.csv").exists()
                                      or len(read_rows(run / "progress.csv")) < 2):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "--resume" in err and "Traceback" not in err
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ckpt["counters"][0] == len(read_rows(run / "progress.csv"))


def test_a_nan_batch_is_rejected_and_the_run_goes_on(monkeypatch):
    trainer = trpo_ou.Trainer(tiny_config())
    trainer.iterate()
    original = trpo_ou.compute_gae

    def poisoned(rewards, *args):
        rewards = rewards.copy()
        rewards[7] = float("nan")  # one NaN reward: NaN advantages and value targets
        return original(rewards, *args)
    monkeypatch.setattr(trpo_ou, "compute_gae", poisoned)
    before = [p.detach().clone() for p in [*trainer.policy.parameters(), *trainer.value.parameters()]]
    row = trainer.iterate()
    after = [*trainer.policy.parameters(), *trainer.value.parameters()]
    assert row["nonfinite"] == 2 and row["kl"] == 0.0  # the policy step and the critic fit
    assert all(torch.equal(b, a) for b, a in zip(before, after))
    monkeypatch.setattr(trpo_ou, "compute_gae", original)
    row = trainer.iterate()
    assert row["nonfinite"] == 0 and row["kl"] > 0
    assert all(torch.isfinite(p).all() for p in trainer.policy.parameters())


def test_kill_9_leaves_a_resumable_run(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env",
                             "Pendulum-v1", "--total-steps", "6000", "--batch-steps", "200",
                             "--checkpoint-every", "2", "--logdir", str(run), "--quiet"], cwd=HERE)
    deadline = time.time() + 60
    while time.time() < deadline and (not (run / "progress.csv").exists()
                                      or len(read_rows(run / "progress.csv")) < 5):
        time.sleep(0.05)
    proc.kill()
    proc.wait(timeout=30)
    assert run_cli("--resume", str(run)).returncode == 0
    rows = read_rows(run / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(1, 31))


def test_a_checkpoint_of_another_env_is_refused(tmp_path):
    trpo_ou.train(tiny_config(), str(tmp_path / "pendulum"), quiet=True)
    trpo_ou.train(tiny_config(env="Hopper-v5"), str(tmp_path / "hopper"), quiet=True)
    os.replace(tmp_path / "pendulum" / "checkpoint.pt", tmp_path / "hopper" / "checkpoint.pt")
    out = run_cli("--resume", str(tmp_path / "hopper"))
    assert out.returncode != 0 and "is for Pendulum-v1" in out.stderr and "Traceback" not in out.stderr


# --------------------------------------------------------------- bad input
@pytest.mark.parametrize(("args", "message"), [
    (["--env", "Walkr2d-v5"], "Walkr2d"),
    (["--env", "CartPole-v1"], "Box"),
    (["--total-steps", "0"], "--total-steps"),
    (["--batch-steps", "-5"], "--batch-steps"),
    (["--ou-sigma", "-0.1"], "--ou-sigma"),
    (["--ou-theta", "0"], "--ou-theta"),
    (["--ou-dt", "0"], "--ou-dt"),
    (["--warmup-steps", "-1"], "--warmup-steps"),
    (["--resume", "no/such/dir"], "no checkpoint"),
    (["--total-steps", "many"], "invalid int"),
    (["--no-such-flag"], "unrecognized"),
])
def test_bad_input_is_one_line_and_nonzero(args, message, tmp_path):
    out = run_cli(*args, "--logdir", str(tmp_path / "run"))
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and message in out.stderr


def test_overwrite_starts_afresh_and_a_torn_row_is_dropped_on_resume(tmp_path):
    run = str(tmp_path / "run")
    trpo_ou.train(tiny_config(seed=1), run, quiet=True)
    original = trpo_ou.Trainer.iterate

    def stop_at_once(self):
        raise KeyboardInterrupt
    trpo_ou.Trainer.iterate = stop_at_once
    try:
        with pytest.raises(KeyboardInterrupt):
            trpo_ou.train(tiny_config(seed=2), run, overwrite=True, quiet=True)
    finally:
        trpo_ou.Trainer.iterate = original
    assert not os.path.exists(os.path.join(run, "checkpoint.pt"))  # no stale run to resume
    out = run_cli("--resume", run)
    assert out.returncode != 0 and "no checkpoint" in out.stderr
    # A run killed mid-row: the torn last line is dropped and recomputed.
    whole = str(tmp_path / "whole")
    trpo_ou.train(tiny_config(checkpoint_every=1), whole, quiet=True)
    expected = read_rows(os.path.join(whole, "progress.csv"))
    ckpt = torch.load(os.path.join(whole, "checkpoint.pt"), weights_only=False)
    cut = str(tmp_path / "cut")
    trpo_ou.train(tiny_config(checkpoint_every=1, total_steps=1200), cut, quiet=True)
    with open(os.path.join(cut, "progress.csv"), "a") as f:
        f.write("4,1600,0,8,-1200.5,20")  # half a row, no newline
    ckpt = torch.load(os.path.join(cut, "checkpoint.pt"), weights_only=False)
    ckpt["config"]["total_steps"] = 2000  # continue the same run to the longer budget
    torch.save(ckpt, os.path.join(cut, "checkpoint.pt"))
    trpo_ou.train(None, cut, resume=True, quiet=True)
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
    row = trainer.iterate()
    assert row["warmup_steps"] == 10 and row["env_steps"] == 410  # no episode ends: one warm-up
    trpo_ou.set_env_state(trainer.sampler.env, trpo_ou.get_env_state(trainer.sampler.env))


def test_missing_mujoco_says_how_to_install_it(tmp_path):
    (tmp_path / "mujoco.py").write_text("raise ImportError('no mujoco here')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}  # shadows the real package
    out = subprocess.run([sys.executable, os.path.join(HERE, "trpo_ou.py"), "--env", "Walker2d-v5",
                          "--logdir", str(tmp_path / "run")], capture_output=True, text=True,
                         env=env, cwd=HERE, timeout=120, check=False)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "pip install" in out.stderr


def test_damaged_checkpoint_and_existing_run_are_refused_without_damage(tmp_path):
    run = tmp_path / "run"
    assert run_cli("--env", "Pendulum-v1", "--total-steps", "400", "--batch-steps", "200",
                   "--logdir", str(run)).returncode == 0
    before = {p: (run / p).read_bytes() for p in ("progress.csv", "config.json")}
    again = run_cli("--env", "Pendulum-v1", "--logdir", str(run))
    assert again.returncode != 0 and "--overwrite" in again.stderr
    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")
    for args in (["--resume", str(run)], ["--eval", str(run)]):
        out = run_cli(*args)
        assert out.returncode != 0 and "damaged" in out.stderr and "Traceback" not in out.stderr
    assert before == {p: (run / p).read_bytes() for p in before}


# ------------------------------------------------------------ CLI and eval
def test_command_line_run_logs_every_column_and_evaluates(tmp_path):
    run = tmp_path / "run"
    out = run_cli("--env", "Pendulum-v1", "--ou", "--total-steps", "1000", "--batch-steps", "250",
                  "--eval-every", "500", "--eval-episodes", "2", "--logdir", str(run))
    assert out.returncode == 0, out.stderr
    assert "steps/s" in out.stdout
    rows = read_rows(run / "progress.csv", drop=set())
    assert set(trpo_ou.COLUMNS) <= set(rows[0]) and len(rows) == 4
    assert [r["eval_return"] != "" for r in rows] == [False, True, False, True]
    steps = [int(r["env_steps"]) for r in rows]
    assert steps[-1] >= 1000 and steps[-1] == 4 * 250 + int(rows[-1]["warmup_steps"])
    config = json.loads((run / "config.json").read_text())
    assert config["ou_start"] and config["ou_explore"] and "mujoco" in config["versions"]
    scored = run_cli("--eval", str(run), "--episodes", "2")
    assert scored.returncode == 0 and "return" in scored.stdout


def test_eval_of_a_checkpoint_uses_the_saved_normaliser(tmp_path):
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


def test_video_is_written(tmp_path):
    os.environ.setdefault("MUJOCO_GL", "egl")
    trpo_ou.train(tiny_config(env="InvertedPendulum-v5", total_steps=400, batch_steps=200),
                  str(tmp_path / "run"), quiet=True)
    path = str(tmp_path / "clip.gif")
    try:
        trpo_ou.watch(str(tmp_path / "run"), episodes=1, video=path)
    except trpo_ou.UserError as e:
        pytest.skip(f"rendering unavailable here: {e}")
    with open(path, "rb") as f:
        assert f.read(6) in (b"GIF89a", b"GIF87a")


# ---------------------------------------------------------------- learning
def test_learns_inverted_pendulum():
    cfg = trpo_ou.Config(env="InvertedPendulum-v5", total_steps=25_000, batch_steps=1000,
                         eval_every=0, eval_episodes=5)
    trainer = trpo_ou.Trainer(cfg)
    first = trainer.iterate()["train_return"]  # 1000 steps of InvertedPendulum: many episodes
    while trainer.env_steps < cfg.total_steps:
        row = trainer.iterate()
    assert first < 50 and row["eval_return"] >= 500
