"""Monte Carlo of Lu Jue's house: empirical errors against the chain's predicted precision.

    python benchmarks/house_montecarlo.py [--trials 1000] [--noise 0.1] [--seed 0]

Runs the analytical chain on ``trials`` noisy measurement sets (one batched
call), and prints, per axis for the check points and per parameter for the
exterior orientations, the empirical RMS error, the predicted standard
deviation (first-order propagation through the chain, from the noise-free
geometry) and their ratio. Acceptance: every ratio within 0.9-1.1.
"""
import argparse
import time

import numpy as np

from closerange.orient.resection import resection
from closerange.pipeline import ImagePoints, analytical_chain, chain_covariance
from closerange.rotation import to_angles
from closerange.simulate.house import house


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    h = house()
    control = {pid: h.points[h.point_ids.index(pid)] for pid in h.control_ids}
    t0 = time.perf_counter()
    xy = h.image_points(noise_mm=args.noise, seed=args.seed, trials=args.trials)
    chains = analytical_chain(ImagePoints(h.image_ids, h.point_ids, xy), h.camera, control, sigma=args.noise)
    t1 = time.perf_counter()
    exact = ImagePoints(h.image_ids, h.point_ids, h.image_points(noise_mm=0.0))
    cov_xyz, cov_eo = chain_covariance(exact, h.camera, control, sigma=args.noise)
    t2 = time.perf_counter()
    converged = np.all([r.converged for r in chains.resections], axis=0).mean()
    print(f"{args.trials} trials, noise {args.noise} mm: chain {1e3 * (t1 - t0) / args.trials:.2f} ms per trial "
          f"(batched), propagation {t2 - t1:.2f} s; resections converged in {100 * converged:.1f} % of trials")
    check = [h.point_ids.index(pid) for pid in h.check_ids]
    err = (chains.xyz - h.points)[:, check] * 1e3
    emp = np.sqrt(np.mean(err**2, axis=(0, 1)))
    pred = np.sqrt(np.mean(np.diagonal(cov_xyz, axis1=1, axis2=2)[check], axis=0)) * 1e3
    print("\ncheck points (mm)      X         Y         Z")
    print("  empirical RMS  " + "".join(f"{v:10.4f}" for v in emp))
    print("  predicted sd   " + "".join(f"{v:10.4f}" for v in pred))
    print("  ratio          " + "".join(f"{v:10.4f}" for v in emp / pred))
    arcsec = np.degrees(1) * 3600
    d_angles = np.angle(np.exp(1j * (to_angles(chains.R) - to_angles(h.R))))
    d_eo = np.concatenate([(chains.centers - h.centers) * 1e3, d_angles * arcsec], axis=-1)
    scale = np.r_[[1e3] * 3, [arcsec] * 3]
    sd = np.sqrt(np.diagonal(cov_eo, axis1=1, axis2=2)) * scale
    # the paper's Table 2 evaluation: each image resected on the known points, predicted by its own covariance
    known = resection(xy, h.points, h.camera, sigma=args.noise)
    d_known = np.concatenate([(known.center - h.centers) * 1e3,
                              np.angle(np.exp(1j * (to_angles(known.R) - to_angles(h.R)))) * arcsec], axis=-1)
    sd_known = np.sqrt(np.diagonal(known.eo_cov(a_priori=True)[0], axis1=-2, axis2=-1)) * scale
    worst = np.abs(emp / pred - 1).max()
    for title, d, s in (("exterior orientation of the chain", d_eo, sd),
                        ("resection on the known points (Table 2)", d_known, sd_known)):
        print(f"\n{title:40}Xs(mm)   Ys(mm)   Zs(mm)   phi(\") omega(\") kappa(\")")
        for i, image in enumerate(h.image_ids):
            e = np.sqrt(np.mean(d[:, i] ** 2, axis=0))
            print(f"  image {image} empirical{'':22}" + "".join(f"{v:9.3f}" for v in e))
            print(f"          predicted{'':22}" + "".join(f"{v:9.3f}" for v in s[i]))
            print(f"          ratio{'':26}" + "".join(f"{v:9.3f}" for v in e / s[i]))
            worst = max(worst, np.abs(e / s[i] - 1).max())
    print(f"\nlargest deviation of a ratio from 1: {worst:.3f} ({'within' if worst <= 0.1 else 'OUTSIDE'} 10 %); "
          f"sampling sd of one ratio about {1 / np.sqrt(2 * args.trials):.3f}")


if __name__ == "__main__":
    main()
