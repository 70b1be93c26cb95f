"""Ornstein-Uhlenbeck (OU) noise, numpy only, copyable on its own.

The OU process (paper, equation 6) is the stochastic differential equation

    dx = theta (mu - x) dt + sigma dW,        theta > 0, sigma >= 0,

with W a Wiener process. It mean-reverts to mu, its stationary law is
N(mu, sigma^2 / (2 theta)), and its lag-k autocorrelation on a grid of step dt is
exp(-theta dt k): successive samples are strongly correlated, which is why the paper
uses it to push a robot consistently in one direction (its Figures 2 and 3).

Update rules (``OUNoise(method=...)``):

* ``"exact"`` (default), the exact one-step transition of the SDE
  (Gillespie 1996, the paper's reference 11):

      x <- mu + (x - mu) e^{-theta dt} + sigma sqrt((1 - e^{-2 theta dt}) / (2 theta)) n

* ``"euler"``, Euler-Maruyama, what most RL libraries use:

      x <- x + theta (mu - x) dt + sigma sqrt(dt) n

  with n ~ N(0, I). For theta dt << 1 the two agree to first order in dt.

The paper's iterative form, equations (4) and (7), is printed as
``x_{t+1} = theta (mu - x_t) dt + sigma dt^2 n``. Read literally it is not an OU process:
x_t is missing on the right-hand side (so there is no memory: successive samples are
nearly independent, the very property the paper argues against), and the noise scales
with dt^2 instead of sqrt(dt) (with dt = 1e-2 and sigma = 0.2 its std is 2e-5, no
exploration at all). Both defects contradict the paper's own SDE (6) and its claims about
correlation, so we read (4) and (7) as a typo for the Euler-Maruyama step above and
implement the exact transition of (6).

Usage::

    noise = OUNoise(6, theta=0.15, sigma=0.2, dt=1e-2, rng=0)
    noise.reset()          # back to x0 (zeros by default), e.g. at each episode start
    x = noise.sample()     # advance one step, returns an array of shape (6,)

``WhiteNoise`` has the same interface and draws i.i.d. N(0, std^2): with std set to the OU's
stationary std it is a control for the OU's correlation, provided the OU starts in its
stationary law too (x0="stationary"). From x0 = 0 the OU is also smaller: its RMS over a
1000-step episode at theta 0.15, dt 0.01 is about 0.83 of the stationary std, and its std
is at most 0.51 of it in the first 100 steps. ``ZeroNoise`` has the interface too and adds nothing:
its ``sample`` is the scalar 0.0 (a part switched off).

``ColoredNoise`` has it too: Gaussian noise whose power spectral density goes as 1/f^beta
(beta = 0 white, 1 pink, 2 red), with unit marginal variance, drawn a sequence at a time by
the FFT method of Timmer and Koenig (1995), "On generating power law noise", A&A 300,
707-710. ``powerlaw_noise`` draws such sequences directly.
"""

import math

import numpy as np


class OUNoise:
    """A vector of independent OU processes, advanced one step of ``dt`` per ``sample()``.

    Args:
        size: int or shape tuple of the noise array.
        theta: mean-reversion rate (> 0).
        sigma: diffusion scale (>= 0); stationary std is sigma / sqrt(2 theta).
        mu: long-term mean (scalar or array broadcastable to ``size``).
        dt: time step (> 0).
        x0: state after ``reset()``: zeros by default, so the noise starts at nothing and
            grows toward its stationary std (at theta 0.15, sigma 0.2, dt 0.01 its std
            is 0.020 after 1 step, 0.063 after 10, 0.365 stationary). This is the
            process's own start, not the paper's a_0 = 0, the action the noise is added
            to. ``"zero"`` means the same as None (the words of trpo_ou.py's --ou-x0);
            ``"stationary"`` draws x0 anew at each reset from N(mu, sigma^2 / (2 theta)),
            so the noise has its full size from the first step. Else an array
            broadcastable to ``size``.
        rng: a ``numpy.random.Generator`` or an int seed (None: fresh entropy).
        method: ``"exact"`` (default) or ``"euler"``; see the module docstring.
    """

    def __init__(self, size, theta=0.15, sigma=0.2, mu=0.0, dt=1e-2, x0=None, rng=None,
                 method="exact"):
        if not theta > 0:
            raise ValueError(f"OU theta must be > 0, got {theta}")
        if not sigma >= 0:
            raise ValueError(f"OU sigma must be >= 0, got {sigma}")
        if not dt > 0:
            raise ValueError(f"OU dt must be > 0, got {dt}")
        if method not in ("exact", "euler"):
            raise ValueError(f"OU method must be 'exact' or 'euler', got {method!r}")
        self.shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        self.theta, self.sigma, self.dt, self.method = theta, sigma, dt, method
        self.mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), self.shape).copy()
        if isinstance(x0, str) and x0 not in ("zero", "stationary"):
            raise ValueError(f"OU x0 must be 'zero', 'stationary' or an array, got {x0!r}")
        self.stationary = isinstance(x0, str) and x0 == "stationary"
        self.x0 = (np.zeros(self.shape) if x0 is None or isinstance(x0, str)
                   else np.broadcast_to(np.asarray(x0, dtype=np.float64), self.shape).copy())
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if method == "exact":
            self._decay = math.exp(-theta * dt)
            self._noise_std = sigma * math.sqrt(-math.expm1(-2 * theta * dt) / (2 * theta))
        else:
            self._decay = 1.0 - theta * dt
            self._noise_std = sigma * math.sqrt(dt)
        self.reset()

    @property
    def stationary_std(self):
        """Std of the stationary law of the SDE, sigma / sqrt(2 theta)."""
        return self.sigma / math.sqrt(2 * self.theta)

    def reset(self):
        """Put the state back to x0 (or draw it from the stationary law)."""
        if self.stationary:
            self.x = self.mu + self.stationary_std * self.rng.standard_normal(self.shape)
        else:
            self.x = self.x0.copy()

    def sample(self):
        """Advance one step of dt and return (a copy of) the new state, shape ``size``."""
        # Both rules are x <- mu + decay (x - mu) + noise_std n (Euler: decay = 1 - theta dt).
        n = self.rng.standard_normal(self.shape)
        self.x = self.mu + self._decay * (self.x - self.mu) + self._noise_std * n
        return self.x.copy()

    def state_dict(self):
        """The state and the RNG's, to continue the same sample path after a restart."""
        return {"x": self.x.copy(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, s):
        self.x, self.rng.bit_generator.state = s["x"].copy(), s["rng"]

    def __repr__(self):
        return (f"OUNoise(size={self.shape}, theta={self.theta}, sigma={self.sigma}, "
                f"dt={self.dt}, method={self.method!r})")


class WhiteNoise:
    """I.i.d. N(0, std^2) noise with OUNoise's interface (``reset`` does nothing)."""

    def __init__(self, size, std, rng=None):
        if not (math.isfinite(std) and std >= 0):
            raise ValueError(f"white noise std must be finite and >= 0, got {std}")
        self.shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        self.std = std
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def reset(self):
        pass

    def sample(self):
        return self.std * self.rng.standard_normal(self.shape)

    def state_dict(self):
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, s):
        self.rng.bit_generator.state = s["rng"]


class ZeroNoise:
    """No noise, with OUNoise's interface: ``sample`` returns the scalar 0.0, which adds
    nothing to an array of any shape."""

    def reset(self):
        pass

    def sample(self):
        return 0.0

    def state_dict(self):
        return None

    def load_state_dict(self, s):
        pass


def powerlaw_noise(beta, shape, rng=None):
    """Gaussian noise with power spectral density S(f) ~ f^-beta along the last axis of
    ``shape`` (time; the other axes are independent), unit marginal variance.

    Timmer and Koenig's method: the Fourier coefficient at each frequency f_k = k / n of the
    rfft grid is a complex Gaussian whose real and imaginary parts have std
    f_k^(-beta/2) (the zero frequency takes the lowest nonzero one's scale, f_1 = 1 / n);
    the zero and, for even n, the Nyquist coefficient are real with the same variance
    (std x sqrt 2). The inverse FFT is a stationary Gaussian sequence (periodic over n), and
    it is divided by its exact std, so that every sample has variance 1. beta = 0 gives
    i.i.d. N(0, 1) samples; beta > 1 has most of its power in the slowest frequencies
    (within one sequence a red path wanders far from 0 and back).

    beta: float >= 0. shape: int or tuple, its last entry n >= 2. rng: a
    ``numpy.random.Generator`` or an int seed (None: fresh entropy)."""
    shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
    if not shape or shape[-1] < 2 or min(shape) < 1:
        raise ValueError(f"colored noise needs a shape whose last entry is >= 2, got {shape}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    scale, real, norm = spectrum(beta, shape[-1])
    parts = rng.standard_normal((2, *shape[:-1], len(scale))) * scale  # real, imaginary
    parts[1, ..., real] = 0.0
    return np.fft.irfft(parts[0] + 1j * parts[1], n=shape[-1], axis=-1) * norm


def spectrum(beta, n):
    """The std of each rfft coefficient's real and imaginary parts for 1/f^beta noise of n
    steps, the coefficients that are real, and the factor that gives irfft's output unit
    variance."""
    if not (math.isfinite(beta) and beta >= 0):
        raise ValueError(f"colored noise beta must be finite and >= 0, got {beta}")
    f = np.fft.rfftfreq(n)
    f[0] = f[1]  # the zero frequency at the lowest frequency's scale: a finite mean term
    scale = f ** (-beta / 2)
    real = [0] + ([n // 2] if n % 2 == 0 else [])  # coefficients that must be real
    scale[real] *= math.sqrt(2)  # a real coefficient carries the variance of both parts
    # irfft's every sample has variance (real ones' variances + 2 x each complex one's) / n^2
    var = (scale[real] ** 2).sum() + 2 * 2 * (np.delete(scale, real) ** 2).sum()
    return scale, real, n / math.sqrt(var)


class ColoredNoise:
    """Colored (1/f^beta) Gaussian noise with OUNoise's interface: one sequence of ``length``
    steps per dimension is drawn at the first ``sample`` after ``reset`` (or construction),
    and ``sample`` walks along it; past its end the next sequence is drawn (chunks, each
    correlated within itself only). Every sample is N(0, std^2).

    Args:
        size: int or shape tuple of one sample.
        beta: spectral exponent >= 0 (0 white, 0.5, 1 pink, 2 red).
        length: steps per sequence (>= 2): an episode's length, so that one episode is one
            sequence and its slowest component spans the episode.
        std: marginal std (> 0).
        rng: a ``numpy.random.Generator`` or an int seed (None: fresh entropy).
    """

    def __init__(self, size, beta, length=1000, std=1.0, rng=None):
        if not (math.isfinite(beta) and beta >= 0):
            raise ValueError(f"colored noise beta must be finite and >= 0, got {beta}")
        if not (isinstance(length, (int, np.integer)) and length >= 2):
            raise ValueError(f"colored noise length must be an integer >= 2, got {length!r}")
        if not (math.isfinite(std) and std > 0):
            raise ValueError(f"colored noise std must be finite and > 0, got {std}")
        self.shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        self.beta, self.length, self.std = beta, int(length), std
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        scale, self._real, norm = spectrum(beta, self.length)
        self._scale = scale.reshape(-1, *(1,) * len(self.shape))  # time first
        self._norm = std * norm
        self.reset()

    def reset(self):
        """Start a fresh sequence at the next sample."""
        self.sequence, self.position = None, 0

    def sample(self):
        """The next step of the sequence, shape ``size`` (a new sequence past its end)."""
        if self.sequence is None or self.position == self.length:
            # powerlaw_noise's method, with time first: a step's sample is one contiguous row
            parts = self.rng.standard_normal((2, len(self._scale), *self.shape)) * self._scale
            parts[1, self._real] = 0.0
            self.sequence = np.fft.irfft(parts[0] + 1j * parts[1], n=self.length,
                                         axis=0) * self._norm
            self.position = 0
        x = self.sequence[self.position]
        self.position += 1
        return x.copy()

    def state_dict(self):
        """The sequence, the position in it and the RNG's state: the same path after a
        restart."""
        return {"sequence": None if self.sequence is None else self.sequence.copy(),
                "position": self.position, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, s):
        self.sequence = None if s["sequence"] is None else np.array(s["sequence"], dtype=float)
        self.position, self.rng.bit_generator.state = int(s["position"]), s["rng"]

    def __repr__(self):
        return (f"ColoredNoise(size={self.shape}, beta={self.beta}, length={self.length}, "
                f"std={self.std})")
