"""Three controllers on a plant of your own, on the same noise: the
distribution of their closed-loop costs, and the benchmark's summary.

    pip install ./python matplotlib
    python examples/compare_controllers.py [--runs 300] [--out costs.png]

The plant is bistable, x+ = 2 tanh(2x) + u + w: the target x = 0 sits on an
unstable equilibrium between two stable wells, so every controller fights the
open loop at every step. Without matplotlib the numbers are printed and the
figure is skipped.
"""

import argparse

import numpy as np

import mpclab


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300, help="closed-loop runs per controller")
    ap.add_argument("--sigma", type=float, default=0.3, help="noise standard deviation")
    ap.add_argument("--x0", type=float, default=1.5, help="initial state")
    ap.add_argument("--out", default="compare_controllers.png", help="where to save the figure")
    args = ap.parse_args()

    plant = mpclab.Plant.from_expr("2*tanh(2*x)", sigma=[args.sigma], x0=[args.x0], name="bistable-demo")
    kinds = ["init", "spline", "opt"]
    controllers = {k: mpclab.controller(k, plant, sigma=args.sigma, a=2.0, horizon=5) for k in kinds}

    # Common random numbers: run m has the same noise for every controller.
    costs = {k: np.empty(args.runs) for k in kinds}
    for m in range(args.runs):
        w = mpclab.noise(plant, sigma=args.sigma, seed=1, x0_index=0, run=m)
        for k, ctl in controllers.items():
            costs[k][m] = mpclab.closed_loop(ctl, args.x0, w).cost

    print(f"{plant.name}: {plant.formula}, sigma {args.sigma}, x0 {args.x0}, {args.runs} runs")
    for k in kinds:
        c = costs[k]
        gap = c - costs["opt"]
        print(
            f"  {k:7s} mean cost {c.mean():8.4f} +- {c.std(ddof=1) / np.sqrt(len(c)):.4f}"
            f"   paired gap to opt {gap.mean():+.4f} +- {gap.std(ddof=1) / np.sqrt(len(c)):.4f}"
        )

    # The same comparison by the benchmark itself (its own protocol: the
    # first control of a run is computed once per initial state).
    report = mpclab.bench(plant, kinds, args.sigma, runs=args.runs, seed=1, threads=2, a=2.0, horizon=5)
    for name, mean in zip(report["controllers"], report["mean_cost"][:, 0]):
        assert np.isclose(mean, costs[name].mean(), rtol=1e-12), (name, mean)
    print("  mpclab.bench gives the same means")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no figure (pip install matplotlib)")
        return

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    bins = np.linspace(0, np.quantile(np.concatenate(list(costs.values())), 0.99), 40)
    for k in kinds:
        ax1.hist(costs[k], bins=bins, histtype="step", linewidth=1.5, label=k)
    ax1.set_xlabel("closed-loop cost")
    ax1.set_ylabel("runs")
    ax1.set_title(f"{plant.formula}, sigma {args.sigma}, x0 {args.x0}")
    ax1.legend()
    ax2.boxplot([costs[k] - costs["opt"] for k in kinds[:-1]])
    ax2.set_xticks(range(1, len(kinds)), kinds[:-1])
    ax2.axhline(0.0, color="grey", linewidth=0.8)
    ax2.set_ylabel("cost - cost of opt (same noise)")
    ax2.set_title("paired differences")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"figure saved to {args.out}")


if __name__ == "__main__":
    main()
