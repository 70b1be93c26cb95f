"""The micro-measurements behind trpo_ou's speed choices, on Walker2d-v5 sizes.

    python benchmarks/micro.py          # a few seconds; medians of 5 repeats

1. acting: the policy mean for one 17-dim observation through torch vs the numpy copy
   (``GaussianPolicy.numpy_mean``);
2. clipping a 6-dim action: ``np.clip`` vs ``trpo_ou.clip`` (np.minimum / np.maximum);
3. the critic fit, 10 epochs on 2,048 samples: Adam vs fused Adam, minibatches 128 and 256.
"""

import argparse
import functools
import os
import statistics
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import trpo_ou


def median_time(fn, calls, repeats=5):
    """Median over repeats of the mean seconds per call."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def main():
    torch.set_num_threads(1)
    policy = trpo_ou.GaussianPolicy(17, 6, [64, 64])
    obs = np.random.default_rng(0).standard_normal(17)
    obs32 = obs.astype(np.float32)
    mean_fn = policy.numpy_mean()

    def torch_mean():
        with torch.no_grad():
            return policy(torch.as_tensor(obs32))[0].numpy()
    print(f"policy mean, one observation: torch {median_time(torch_mean, 3000) * 1e6:.1f} us, "
          f"numpy copy {median_time(lambda: mean_fn(obs), 3000) * 1e6:.1f} us")
    action, low, high = np.random.default_rng(1).standard_normal(6), -np.ones(6), np.ones(6)
    print(f"clip, 6-dim action: np.clip {median_time(lambda: np.clip(action, low, high), 20000) * 1e6:.2f} us, "
          f"np.minimum/np.maximum {median_time(lambda: trpo_ou.clip(action, low, high), 20000) * 1e6:.2f} us")
    x, y = torch.randn(2048, 17), torch.randn(2048)
    for fused in (False, True):
        for minibatch in (128, 256):
            value = trpo_ou.mlp([17, 64, 64, 1], out_gain=1.0)
            optimizer = torch.optim.Adam(value.parameters(), lr=1e-3, fused=fused)
            orders = [np.random.default_rng(0).permutation(2048) for _ in range(10)]
            fit = functools.partial(trpo_ou.fit_value, value, optimizer, x, y, orders, minibatch)
            seconds = median_time(fit, 1, repeats=5)
            print(f"critic fit, 10 epochs of {minibatch}, {'fused' if fused else 'plain'} Adam: "
                  f"{seconds * 1000:.1f} ms")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.error = lambda message: sys.exit(f"micro.py: error: {message} (see --help)")  # one line
    p.parse_args()  # no options
    main()
