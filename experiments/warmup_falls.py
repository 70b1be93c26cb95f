"""How often the strategy's warm-up (part 1) ends the episode before it starts, by length T.

From each reset, T steps of OU actions from a zero action (the default OU settings), with no
re-reset: a warm-up "falls" when the env terminates during it. The README's choice T = 10
rests on this table.

    python experiments/warmup_falls.py          # writes results/warmup_falls.md
"""

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = ROOT
import trpo_ou


def main(resets=200, lengths=(10, 20, 30, 50)):
    lines = [(f"Warm-ups that fell, of {resets} per cell (OU theta 0.15, sigma 0.2 of the "
             "half-range, dt 0.01, from a zero action). Written by experiments/warmup_falls.py."),
             "", "| env | " + " | ".join(f"T = {t}" for t in lengths) + " |",
             "|---|" + "---:|" * len(lengths)]
    for env_id in ("Walker2d-v5", "Humanoid-v5"):
        cells = []
        for steps in lengths:
            env = trpo_ou.make_env(env_id, {"steps": steps, "retries": 0, "rng": 0})
            warmup = trpo_ou.find_wrapper(env, trpo_ou.OUStartStates)
            env.reset(seed=0)
            for _ in range(resets - 1):
                env.reset()
            cells.append(f"{warmup.falls} ({warmup.falls / resets:.0%})")
        lines.append(f"| {env_id} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    try:
        trpo_ou.atomic_write(os.path.join(ROOT, "results", "warmup_falls.md"),
                             lambda f: f.write("\n".join(lines) + "\n"))  # never a half file
    except OSError as e:
        sys.exit(f"warmup_falls.py: error: {e.strerror or e}: {e.filename}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.error = lambda message: sys.exit(  # one line
        f"warmup_falls.py: error: {message} (see --help)")
    p.parse_args()  # no options
    main()
