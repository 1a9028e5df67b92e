#!/usr/bin/env python3
"""The reference optimum with bounds on the control, independent of mpclab.

Usage: bounded_ref.py generate --out DIR

`opt` of mpc_ref.py (its grid, its trapezoidal expectation, its scan) with
the control held in [lo, hi] at every stage: J_k(x) = min over u in [lo, hi]
of g(x, u) + Q_{k+1}(f0(x) + u). The minimum over the successors
s = f0(x) + u in [f0(x) + lo, f0(x) + hi]: a scan of the grid points inside,
refined by the parabola through the best one and its neighbours when all
three are inside, and the two ends themselves, where Q is interpolated
linearly between grid points (O(h^2), as the rest of the discretisation).
mpclab's opt minimises its cubic spline of Q exactly over the same interval.

Writes DIR/bounded-opt.json: per case (plant, sigma, bounds) and measured
state the control and J_0.
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mpc_ref  # noqa: E402

CASES = [
    {"plant": "sine", "sigma": 0.2, "lo": -0.5, "hi": 0.5,
     "x": [-1.0, -0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0]},
    {"plant": "sine", "sigma": 0.3, "lo": -0.3, "hi": 0.2,
     "x": [-1.0, -0.6, -0.2, 0.2, 0.6, 1.0]},
    {"plant": "shifted-sine", "sigma": 3.0, "lo": -2.0, "hi": 2.0,
     "x": [-10.0, -6.0, -2.0, 2.0, 6.0, 10.0]},
]


class BoundedOpt(mpc_ref.OptController):
    """mpc_ref's opt with the control in [lo, hi] at every stage."""

    def __init__(self, prob, lo, hi):
        self.prob = prob
        prob.bounds = (lo, hi)
        self.s, self.q1, self.clamped_build = self._build(prob)

    @staticmethod
    def _minimise(prob, s, q, e):
        lo, hi = prob.bounds
        e = np.atleast_1d(np.asarray(e, dtype=float))
        h = s[1] - s[0]
        out_s = np.empty(e.size)
        out_v = np.empty(e.size)
        border = np.zeros(e.size, dtype=bool)
        qat = lambda t: np.interp(t, s, q)  # noqa: E731
        for j, ej in enumerate(e):
            sa, sb = ej + lo, ej + hi
            V = 0.5 * prob.a * (s - ej) ** 2 + q
            inside = (s >= sa) & (s <= sb)
            best_s, best_v = np.nan, np.inf
            if inside.any():
                Vm = np.where(inside, V, np.inf)
                i = int(np.argmin(Vm))
                best_s, best_v = s[i], V[i]
                if 0 < i < s.size - 1 and inside[i - 1] and inside[i + 1]:
                    vm, v0, vp = V[i - 1], V[i], V[i + 1]
                    den = vm - 2.0 * v0 + vp
                    if den > 0:
                        t = 0.5 * (vm - vp) / den
                        best_s, best_v = s[i] + t * h, v0 - 0.25 * (vm - vp) * t
            for end in (sa, sb):
                if s[0] <= end <= s[-1]:
                    v = 0.5 * prob.a * (end - ej) ** 2 + float(qat(end))
                    if v < best_v:
                        best_s, best_v = end, v
            if not np.isfinite(best_v):
                raise SystemExit(f"bounded opt: no successor in [{sa}, {sb}] on the grid")
            out_s[j], out_v[j] = best_s, best_v
            border[j] = best_s <= s[0] or best_s >= s[-1]
        return out_s, out_v, border


def generate(out_dir):
    results = []
    for case in CASES:
        prob = mpc_ref.Problem(case["plant"], case["sigma"])
        opt = BoundedOpt(prob, case["lo"], case["hi"])
        rows = []
        for x in case["x"]:
            u, value, border, clamped = opt.control(x)
            u = min(max(u, case["lo"]), case["hi"])
            rows.append({"x": x, "u": u, "value": value, "clamped": bool(border)})
        results.append(dict(case, results=rows, clamped_in_build=int(opt.clamped_build)))
    os.makedirs(out_dir, exist_ok=True)
    doc = {
        "generated_by": "tests/reference/bounded_ref.py generate",
        "versions": {"numpy": np.__version__},
        "cases": results,
    }
    with open(os.path.join(out_dir, "bounded-opt.json"), "w") as f:
        json.dump(doc, f, indent=1, allow_nan=False)
        f.write("\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--out", required=True)
    args = ap.parse_args()
    generate(args.out)


if __name__ == "__main__":
    main()
