"""Okamoto's simulation over many seeds, with timings (issue 3).

    python benchmarks/freenet_montecarlo.py --seeds 400 --json freenet.json

Prints the study's summary (ours beside Table 2), then the time of the whole
study and of its parts: the closed-form start + particular solution, and one
iteration of the paper's free network, per seed in one batched call.
"""
import argparse
import json
import time

import numpy as np

from closerange.bundle import Control, Options, datum, general_bundle, projective_start
from closerange.simulate.freenet import CONTROL, freenet, study


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=100, help="iterations of the paper's free network")
    parser.add_argument("--json", default=None, help="write the statistics to this file")
    args = parser.parse_args()

    start = time.perf_counter()
    result = study(seeds=args.seeds, seed=args.seed, iterations=args.iterations)
    total = time.perf_counter() - start
    print(result.summary())
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(result.statistics(), handle, indent=1)

    net = freenet()
    obs = net.observations(net.image_points(True, 5.0, args.seed, args.seeds), 0.005)
    index = np.array(CONTROL["A"])
    control = Control(index, net.points[index])
    timings = {}
    t = time.perf_counter()
    L, X = projective_start(obs, index, net.points[index], 25)
    timings["closed-form start"] = time.perf_counter() - t
    t = time.perf_counter()
    particular = general_bundle(obs, control, start=(L, X))
    timings[f"particular solution ({int(np.max(particular.iterations))} iterations)"] = time.perf_counter() - t
    t = time.perf_counter()
    general_bundle(obs, Control(index, net.points[index], mode="reset"), start=(particular.cameras, particular.points),
                   datum=datum.projective(), options=Options(max_iterations=10))
    timings["paper's free network, 10 iterations"] = time.perf_counter() - t
    print(f"\nwhole study: {total:.1f} s for {args.seeds} seeds")
    for name, seconds in timings.items():
        print(f"  {name:<44}{seconds:8.3f} s batch, {1e3 * seconds / args.seeds:8.3f} ms per seed")


if __name__ == "__main__":
    main()
