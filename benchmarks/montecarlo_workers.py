"""Monte Carlo of the house project on 1 and 2 dask workers: the same estimates, and the time of each.

    pip install -e ".[dask]" && python benchmarks/montecarlo_workers.py [--trials 1000] [--seed 0]

Each trial solves the whole house project (closerange adjust, no approximate
values) on new image noise drawn from default_rng((seed, k)). Prints, for 1
and 2 workers of a local dask cluster, the wall time (and the cluster's
start-up within it), their ratio (goal on 2 cores: <= 0.6), whether the
estimates are bit-identical, and the empirical/predicted ratios of the
check-point standard deviations (acceptance: each within 0.9-1.1, mean
within 0.97-1.03).
"""
import argparse

import numpy as np

from closerange.simulate.house import house
from closerange.apps.montecarlo import montecarlo


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    h = house()
    project = h.project(noise_mm=0.1)
    runs = {w: montecarlo(project, args.trials, seed=args.seed, workers=w, truth=h) for w in (1, 2)}
    for w, r in runs.items():
        print(f"{w} worker(s): {r.time_s:7.2f} s (start-up {r.startup_s:.2f} s), "
              f"converged {int(r.converged.sum())}/{r.trials}")
    print(f"time 2 workers / 1 worker: {runs[2].time_s / runs[1].time_s:.3f} (goal <= 0.6); without start-up "
          f"{(runs[2].time_s - runs[2].startup_s) / (runs[1].time_s - runs[1].startup_s):.3f}")
    same = all(np.array_equal(getattr(runs[1], a), getattr(runs[2], a), equal_nan=True)
               for a in ("centers", "angles", "points"))
    print(f"estimates bit-identical: {same}")
    s = runs[2].statistics()["ratio_summary"]["check_points"]
    print(f"check-point std, empirical / predicted: min {s['min']:.3f}, max {s['max']:.3f}, mean {s['mean']:.3f}")


if __name__ == "__main__":
    main()
