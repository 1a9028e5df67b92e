"""mpclab's `tree` against do-mpc's own multi-stage MPC.

With `--tree-weights equal --tree-beyond hold`, mpclab's `tree` is meant to
solve the very problem do-mpc builds for a discrete-time model
`x+ = f0(x) + u + w` with the uncertain parameter `w` taking the three values
`-sqrt(3) sigma, 0, +sqrt(3) sigma` (`set_uncertainty_values`), robust horizon
R (`n_robust`), horizon N, stage cost `1/2 (x - c)^2 + a/2 u^2` and terminal
cost `1/2 (x - c)^2`: every scenario weighted equally, each branch holding its
noise value after the robust horizon, one control per tree node. This script
checks that claim against do-mpc itself (do-mpc builds the NLP, IPOPT solves
it), at the thesis' x0 grids of sine/0.2 and shifted-sine/3, R = 1 and 2:

1. the same objective: do-mpc's NLP objective, evaluated at mpclab's node
   controls (`control --json`'s `solution`) and the states they imply, equals
   mpclab's `value` to 1e-10 (relative);
2. the same minimum: IPOPT started at mpclab's solution stops there (the
   first control within 1e-6, the objective within 1e-9 relative), so
   mpclab's point is a local minimum of do-mpc's own problem;
3. for information, what do-mpc reaches from its own default start (zero
   controls, every state at x0): its first control, its objective against
   mpclab's, and its time per `make_step` (median over the grid).

Writes a JSON summary (--out) and prints a table; exits non-zero if 1 or 2
fails anywhere. Needs do-mpc and casadi (tests/reference/requirements.txt)."""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings

import casadi as ca
import numpy as np

# do-mpc announces its optional features (ONNX, OPC UA, PyTorch) and that no
# rterm is set (none is meant: the cost has no penalty on control changes).
warnings.filterwarnings("ignore", category=UserWarning, module="do_mpc")
import do_mpc  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))

CASES = (("sine", "0.2"), ("shifted-sine", "3"))
ROBUST = (1, 2)


def f0_casadi(plant, x):
    if plant == "sine":
        return ca.sin(3.0 * math.pi / 4.0 * x)
    if plant == "shifted-sine":
        return math.sqrt(2.0) * ca.sin(x + math.pi / 4.0) + 0.5 * x - 1.0
    raise ValueError(plant)


def grid(plant):
    """The thesis' x0 grid of the plant, as the stored reference has it."""
    with open(os.path.join(HERE, "data", "modern-tree-r1.json")) as f:
        doc = json.load(f)
    for case in doc["cases"]:
        if case["plant"] == plant:
            return case["x"]
    raise ValueError(plant)


def mpclab_tree(binary, plant, sigma, r, x):
    out = subprocess.run(
        [binary, "control", "--plant", plant, "--sigma", sigma,
         "--controller", "tree", "--tree-robust-horizon", str(r),
         "--tree-weights", "equal", "--tree-beyond", "hold",
         f"--x={x}", "--json"],
        check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


class DoMpcTree:
    """do-mpc's multi-stage MPC for one plant, noise level and robust horizon."""

    def __init__(self, plant, sigma, r, a, c, n):
        model = do_mpc.model.Model("discrete")
        x = model.set_variable("_x", "x")
        u = model.set_variable("_u", "u")
        w = model.set_variable("_p", "w")
        model.set_rhs("x", f0_casadi(plant, x) + u + w)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = n
        mpc.settings.n_robust = r
        mpc.settings.t_step = 1.0
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts.update({"ipopt.tol": 1e-12, "ipopt.max_iter": 500})
        mpc.settings.supress_ipopt_output()
        mpc.set_objective(lterm=0.5 * (x - c) ** 2 + 0.5 * a * u ** 2,
                          mterm=0.5 * (x - c) ** 2)
        s3 = math.sqrt(3.0) * sigma
        self.w = np.array([-s3, 0.0, s3])
        mpc.set_uncertainty_values(w=self.w)
        mpc.setup()
        self.mpc, self.n, self.r = mpc, n, r
        self.plant = plant
        self.objective = ca.Function("J", [mpc._opt_x, mpc._opt_p], [mpc._nlp_obj])
        self.branches, _, self.child, _, self.offset = mpc._setup_scenario_tree()
        self.f0 = ca.Function("f0", [x], [f0_casadi(plant, x)])

    def kids(self, k, s):
        """do-mpc's children of scenario s at stage k (its arrays are padded
        with -1 to three)."""
        return [int(c) for c in self.child[k][s][: self.branches[k]]]

    def node_map(self):
        """do-mpc's scenario index of each of mpclab's tree nodes: per stage,
        mpclab's node j (children of node j at 3 j + b within R, j beyond)
        and do-mpc's scenario s, walked from the root."""
        stages = [[0]]
        for k in range(self.n):
            nxt = []
            for j, s in enumerate(stages[k]):
                kids = self.kids(k, s)
                if k < self.r:
                    assert len(kids) == 3
                    nxt.extend(kids)       # mpclab's 3 j + b, b = w's order
                else:
                    assert len(kids) == 1
                    nxt.append(kids[0])
            stages.append(nxt)
        return stages

    def set_guess(self, x0, node_u):
        """do-mpc's variables at mpclab's node controls and the states they
        imply (do-mpc's w of each branch: its parameter scenario)."""
        mpc = self.mpc
        stages = self.node_map()
        guess = mpc._opt_x(0)
        xs = {(0, 0): x0}
        i = 0
        for k in range(self.n):
            for j, s in enumerate(stages[k]):
                uk = node_u[i]
                i += 1
                guess["_u", k, s] = uk
                guess["_x", k, s, -1] = xs[(k, s)]
                kids = self.kids(k, s)
                for b, ch in enumerate(kids):
                    w = self.w[b + self.offset[k][s]]
                    xs[(k + 1, ch)] = float(self.f0(xs[(k, s)])) + uk + w
        for j, s in enumerate(stages[self.n]):
            guess["_x", self.n, s, -1] = xs[(self.n, s)]
        assert i == len(node_u), (i, len(node_u))
        mpc.opt_x_num = guess
        mpc.flags["set_initial_guess"] = True

    def solve(self, x0, node_u=None):
        """IPOPT from mpclab's point (node_u) or do-mpc's default start; the
        first control, the objective at the start and at the end, the time."""
        mpc = self.mpc
        mpc.reset_history()
        mpc._u0 = mpc.model._u(0)
        if node_u is None:
            mpc.x0 = np.array([[x0]])
            mpc.u0 = np.array([[0.0]])
            mpc.set_initial_guess()
        else:
            self.set_guess(x0, node_u)
        # A copy: make_step writes IPOPT's result into opt_x_num in place.
        start = mpc._opt_x(mpc.opt_x_num.cat)
        t = time.perf_counter()
        u = mpc.make_step(np.array([[x0]]))
        dt = time.perf_counter() - t
        j0 = float(self.objective(start, mpc.opt_p_num))
        j = float(self.objective(mpc.opt_x_num, mpc.opt_p_num))
        return float(u[0, 0]), j0, j, dt, mpc.solver_stats["return_status"]


def run(binary):
    rows, failures = [], []
    for plant, sigma in CASES:
        for r in ROBUST:
            xs = grid(plant)
            answers = [mpclab_tree(binary, plant, sigma, r, x) for x in xs]
            first = answers[0]
            solver = DoMpcTree(plant, float(sigma), r, first["a"], first["c"], first["horizon"])
            for x, ours in zip(xs, answers):
                x0 = float(x)
                u_w, j_ours_dompc, j_w, _, st_w = solver.solve(x0, ours["solution"])
                u_d, _, j_d, dt, st_d = solver.solve(x0)
                row = {
                    "plant": plant, "sigma": sigma, "robust_horizon": r, "x": x,
                    "mpclab_u": ours["u"], "mpclab_objective": ours["value"],
                    "mpclab_fallbacks": ours["fallbacks"],
                    "dompc_objective_at_mpclab": j_ours_dompc,
                    "ipopt_from_mpclab_u": u_w, "ipopt_from_mpclab_objective": j_w,
                    "ipopt_from_mpclab_status": st_w,
                    "dompc_default_u": u_d, "dompc_default_objective": j_d,
                    "dompc_default_status": st_d, "dompc_default_seconds": dt,
                }
                rows.append(row)
                ctx = f"{plant}/{sigma} R={r} x={x}"
                jo = ours["value"]
                if not abs(j_ours_dompc - jo) <= 1e-10 * max(abs(jo), 1.0):
                    failures.append(f"{ctx}: do-mpc's objective at mpclab's controls "
                                    f"{j_ours_dompc!r}, mpclab's value {jo!r}")
                if not (abs(u_w - ours["u"]) <= 1e-6
                        and abs(j_w - jo) <= 1e-9 * max(abs(jo), 1.0)):
                    failures.append(f"{ctx}: IPOPT from mpclab's solution went to u {u_w!r} "
                                    f"(J {j_w!r}, {st_w}); mpclab u {ours['u']!r} (J {jo!r})")
    return rows, failures


def report(rows):
    print(f"{'case':<22} {'x':>5} {'mpclab u':>13} {'do-mpc u':>13} "
          f"{'J mpclab':>10} {'J do-mpc':>10} {'same':>5}")
    for row in rows:
        case = f"{row['plant']}/{row['sigma']} R={row['robust_horizon']}"
        same = abs(row["dompc_default_u"] - row["mpclab_u"]) <= 1e-6
        print(f"{case:<22} {row['x']:>5} {row['mpclab_u']:>13.9f} {row['dompc_default_u']:>13.9f} "
              f"{row['mpclab_objective']:>10.6f} {row['dompc_default_objective']:>10.6f} "
              f"{'yes' if same else 'no':>5}")
    groups = {}
    for row in rows:
        groups.setdefault((row["plant"], row["sigma"], row["robust_horizon"]), []).append(row)
    print()
    for (plant, sigma, r), g in groups.items():
        same = sum(abs(x["dompc_default_u"] - x["mpclab_u"]) <= 1e-6 for x in g)
        lower = sum(x["mpclab_objective"] < x["dompc_default_objective"] - 1e-9 for x in g)
        higher = sum(x["mpclab_objective"] > x["dompc_default_objective"] + 1e-9 for x in g)
        med = statistics.median(x["dompc_default_seconds"] for x in g)
        print(f"{plant}/{sigma} R={r}: do-mpc from its default start reaches mpclab's control "
              f"at {same} of {len(g)} points (mpclab lower at {lower}, higher at {higher}); "
              f"do-mpc make_step median {med * 1e3:.2f} ms")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mpclab", default=os.path.join(HERE, "..", "..", "target", "release", "mpclab"),
                    help="the mpclab binary (default: target/release/mpclab)")
    ap.add_argument("--out", help="write the rows as JSON here")
    args = ap.parse_args()
    if not os.access(args.mpclab, os.X_OK):
        sys.exit(f"no mpclab binary at {args.mpclab} (cargo build --release first, or --mpclab)")
    rows, failures = run(args.mpclab)
    report(rows)
    if args.out:
        doc = {"generated_by": "tests/reference/dompc_check.py",
               "versions": {"do_mpc": do_mpc.__version__, "casadi": ca.__version__},
               "rows": rows, "failures": failures}
        d = os.path.dirname(os.path.abspath(args.out))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".dompc-")
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1)
        os.replace(tmp, args.out)
    if failures:
        print(f"\n{len(failures)} of {len(rows)} points fail:", file=sys.stderr)
        for f in failures:
            print("  " + f, file=sys.stderr)
        sys.exit(1)
    print(f"\nall {len(rows)} points: do-mpc's objective at mpclab's controls is mpclab's value, "
          f"and IPOPT started there stays (a local minimum of do-mpc's problem)")


if __name__ == "__main__":
    main()
