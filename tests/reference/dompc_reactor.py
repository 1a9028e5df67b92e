"""mpclab's `tree` against do-mpc's own multi-stage MPC, on the 2-state reactor.

The companion of dompc_check.py (the scalar thesis plants) for the reactor of
assets/plants/reactor.toml: states (cA, cB), control u,

    dcA/dt = -50 cA - 100 cA^2 + (1 - cA) u,    dcB/dt = 50 cA - 100 cB - cB u,

one step = one classical RK4 step of dt = 0.001 (u constant over it) plus the
additive noise w = (w1, w2); stage cost 1/2 [(x - xr)' Q (x - xr) + R (u - ur)^2],
terminal cost 1/2 (x - xr)' P (x - xr), Q = P = diag(100, 100), R = 0.1,
xr = (0.215, 0.09), ur = 19.6, horizon N = 20, noise std (0.002, 0.002).

With `--tree-weights equal --tree-beyond hold`, mpclab's `tree` branches every
node of the first R stages into the product of the three values
-sqrt(3) sigma_i, 0, +sqrt(3) sigma_i per noise axis (9 children), weighs
every scenario equally and lets each branch hold its last noise beyond R. That
is the problem do-mpc builds for the discrete model x+ = RK4(x, u) + w with two
uncertain parameters w1, w2 of those three values each (`set_uncertainty_values`
makes the product), `n_robust = R`, `n_horizon = N`. This script checks the
claim against do-mpc itself, at the reactor's x0 grid (cA in {0.3, 0.5, 0.7} x
cB in {0.01, 0.05, 0.1}) and R = 1 and 2:

1. the same objective: do-mpc's NLP objective, evaluated at mpclab's node
   controls (`control --json`'s `solution`) and the states they imply under
   do-mpc's own dynamics constraints (their residual is checked too), equals
   mpclab's `value` to 1e-10 (relative). mpclab's nodes are mapped onto
   do-mpc's scenarios by the noise values of each branch, not by position;
2. the same minimum: IPOPT started at mpclab's solution stops there (the
   first control within 1e-6, the objective within 1e-9 relative);
3. for information, what do-mpc reaches from its own default start (zero
   controls, every state at x0): its first control, its objective against
   mpclab's, its time per `make_step` (median over the grid), and the ratio
   to mpclab's own median step time for the same problem, from
   `mpclab bench --plant reactor --controllers tree ... --runs 2` (the
   report's controllers[0].step_time_s.median).

The objective of check 1 is evaluated before IPOPT runs (dompc_check.py takes
a copy for the same reason): do-mpc overwrites `opt_x_num` in place
(`opt_x_num.master = r['x']`), so a reference to it taken before `make_step`
holds IPOPT's end point afterwards.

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

# The reactor of assets/plants/reactor.toml, written out here on purpose (not
# read from mpclab): mpclab's own account of its cost is checked against it.
K1, K2, K3 = 50.0, 100.0, 100.0
DT = 0.001
Q = np.diag([100.0, 100.0])
R_U = 0.1
P = np.diag([100.0, 100.0])
X_REF = np.array([0.215, 0.09])
U_REF = 19.6
HORIZON = 20
SIGMA = (0.002, 0.002)
GRID = [(ca_, cb) for ca_ in (0.3, 0.5, 0.7) for cb in (0.01, 0.05, 0.1)]
ROBUST = (1, 2)
XI = (-math.sqrt(3.0), 0.0, math.sqrt(3.0))


def dxdt(x, u):
    cA, cB = x[0], x[1]
    return ca.vertcat(-K1 * cA - K3 * cA ** 2 + (1.0 - cA) * u,
                      K1 * cA - K2 * cB - cB * u)


def rk4(x, u):
    """One classical RK4 step of DT, u constant over it."""
    k1 = dxdt(x, u)
    k2 = dxdt(x + 0.5 * DT * k1, u)
    k3 = dxdt(x + 0.5 * DT * k2, u)
    k4 = dxdt(x + DT * k3, u)
    return x + DT / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


# The reactor file's chance constraint P[cB <= 0.14] >= 0.95 is not part of
# the problem compared here (tree would hold it at every node): a penalty
# weight of 0 makes it a soft constraint of weight 0, which no controller
# sees.
NO_CONSTRAINT = ("--penalty", "0")


def mpclab_tree(binary, r, x):
    out = subprocess.run(
        [binary, "control", "--plant", "reactor",
         "--controller", "tree", "--tree-robust-horizon", str(r),
         "--tree-weights", "equal", "--tree-beyond", "hold", *NO_CONSTRAINT,
         f"--x={x[0]},{x[1]}", "--json"],
        check=True, capture_output=True, text=True)
    doc = json.loads(out.stdout)
    # the reactor has one control: `control --json` gives u as a vector of one
    assert len(doc["u"]) == 1, doc["u"]
    doc["u"] = doc["u"][0]
    return doc


def mpclab_bench(binary, r):
    """mpclab's median step time of the same controller (its bench report)."""
    fd, path = tempfile.mkstemp(prefix="mpclab-bench-", suffix=".json")
    os.close(fd)
    try:
        t = time.perf_counter()
        subprocess.run(
            [binary, "bench", "--plant", "reactor", "--controllers", "tree",
             "--tree-weights", "equal", "--tree-beyond", "hold", *NO_CONSTRAINT,
             "--tree-robust-horizon", str(r), "--runs", "2", "--quiet", "--out", path],
            check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t
        with open(path) as f:
            doc = json.load(f)
    finally:
        os.unlink(path)
    c = doc["controllers"][0]
    assert c["name"] == "tree", c["name"]
    return c["step_time_s"]["median"], wall


def cost_mismatch(ours):
    """Where mpclab's account of its problem differs from the reactor above."""
    cost, bad = ours["cost"], []
    for name, want in (("Q", Q), ("R", [[R_U]]), ("P", P), ("x_ref", X_REF), ("u_ref", [U_REF])):
        if not np.allclose(np.array(cost[name], dtype=float), want, rtol=0, atol=1e-15):
            bad.append(f"{name} {cost[name]}")
    if ours["horizon"] != HORIZON:
        bad.append(f"horizon {ours['horizon']}")
    if not np.allclose(ours["sigma"], SIGMA, rtol=0, atol=1e-15):
        bad.append(f"sigma {ours['sigma']}")
    return bad


class DoMpcReactor:
    """do-mpc's multi-stage MPC of the reactor for one robust horizon."""

    def __init__(self, r):
        model = do_mpc.model.Model("discrete")
        cA = model.set_variable("_x", "cA")
        cB = model.set_variable("_x", "cB")
        u = model.set_variable("_u", "u")
        w1 = model.set_variable("_p", "w1")
        w2 = model.set_variable("_p", "w2")
        x = ca.vertcat(cA, cB)
        nxt = rk4(x, u) + ca.vertcat(w1, w2)
        model.set_rhs("cA", nxt[0])
        model.set_rhs("cB", nxt[1])
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = HORIZON
        mpc.settings.n_robust = r
        mpc.settings.t_step = DT
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts.update({"ipopt.tol": 1e-12, "ipopt.max_iter": 500})
        mpc.settings.supress_ipopt_output()
        # The cost in the model's own symbols (after setup, do-mpc has replaced
        # the ones set_variable returned).
        xm = ca.vertcat(model.x["cA"], model.x["cB"])
        um = model.u["u"]
        e = xm - X_REF
        mpc.set_objective(
            lterm=0.5 * (ca.mtimes([e.T, Q, e]) + R_U * (um - U_REF) ** 2),
            mterm=0.5 * ca.mtimes([e.T, P, e]))
        self.values = [np.array([xi * SIGMA[0] for xi in XI]),
                       np.array([xi * SIGMA[1] for xi in XI])]
        mpc.set_uncertainty_values(w1=self.values[0], w2=self.values[1])
        mpc.setup()
        self.mpc, self.r = mpc, r
        self.objective = ca.Function("J", [mpc._opt_x, mpc._opt_p], [mpc._nlp_obj])
        self.constraints = ca.Function("g", [mpc._opt_x, mpc._opt_p],
                                       [ca.vertcat(*mpc._nlp_cons) if isinstance(mpc._nlp_cons, list)
                                        else mpc._nlp_cons])
        self.branches, _, self.child, _, self.offset = mpc._setup_scenario_tree()
        # do-mpc's parameter scenarios: the (w1, w2) of each index.
        p = mpc.p_fun(0.0)
        self.p_values = [np.array([float(p["_p", i, "w1"]), float(p["_p", i, "w2"])])
                         for i in range(mpc.n_combinations)]
        # The same step in fresh symbols (do-mpc's are slices of its structs),
        # to compute the states mpclab's controls imply; the residual of
        # do-mpc's own dynamics constraints at them is checked.
        xs_, us_, ws_ = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("w", 2)
        self.step = ca.Function("step", [xs_, us_, ws_], [rk4(xs_, us_) + ws_])
        self.stages, self.node_noise = self.node_map()

    def node_map(self):
        """do-mpc's scenario of each of mpclab's tree nodes, per stage, and the
        noise do-mpc applies on the way into it. Within the robust horizon
        mpclab's child b of node j is node 9 j + b with noise
        (XI[b // 3] sigma_1, XI[b % 3] sigma_2); it is matched to the do-mpc
        branch whose parameter scenario has those values. Beyond it mpclab's
        node j has the one child j, holding its noise; do-mpc's parameter
        scenario of that branch must be the same noise."""
        stages, noise = [[0]], [[None]]
        for k in range(HORIZON):
            nxt, nxt_noise = [], []
            for j, s in enumerate(stages[k]):
                nb = self.branches[k]
                kids = [int(c) for c in self.child[k][s][:nb]]
                ws = [self.p_values[b + self.offset[k][s]] for b in range(nb)]
                if k < self.r:
                    assert nb == 9, (k, nb)
                    for b in range(9):
                        want = np.array([XI[b // 3] * SIGMA[0], XI[b % 3] * SIGMA[1]])
                        hits = [i for i, w in enumerate(ws)
                                if np.allclose(w, want, rtol=1e-15, atol=0)]
                        assert len(hits) == 1, (k, s, b, want, ws)
                        nxt.append(kids[hits[0]])
                        nxt_noise.append(ws[hits[0]])
                else:
                    assert nb == 1, (k, nb)
                    held = noise[k][j]
                    assert held is not None and np.array_equal(ws[0], held), \
                        (k, s, ws[0], held)
                    nxt.append(kids[0])
                    nxt_noise.append(ws[0])
            stages.append(nxt)
            noise.append(nxt_noise)
        return stages, noise

    def opt_p(self, x0):
        p = self.mpc._opt_p(0)
        p["_x0"] = x0
        p["_p"] = self.mpc.p_fun(0.0)["_p"]
        p["_u_prev"] = 0.0
        return p

    def guess(self, x0, node_u):
        """do-mpc's variables at mpclab's node controls and the states they
        imply under do-mpc's dynamics (its parameter scenario per branch)."""
        g = self.mpc._opt_x(0)
        xs = {(0, 0): np.array(x0, dtype=float)}
        i = 0
        for k in range(HORIZON):
            for s in self.stages[k]:
                uk = node_u[i]
                i += 1
                assert len(uk) == 1, uk
                g["_u", k, s] = uk[0]
                g["_x", k, s, -1] = xs[(k, s)]
                for b in range(self.branches[k]):
                    w = self.p_values[b + self.offset[k][s]]
                    ch = int(self.child[k][s][b])
                    xs[(k + 1, ch)] = np.array(self.step(xs[(k, s)], uk[0], w)).ravel()
        for s in self.stages[HORIZON]:
            g["_x", HORIZON, s, -1] = xs[(HORIZON, s)]
        assert i == len(node_u), (i, len(node_u))
        return g

    def at_mpclab(self, x0, node_u):
        """do-mpc's objective and its constraints' largest residual at
        mpclab's point (evaluated here, before any solve)."""
        g, p = self.guess(x0, node_u), self.opt_p(x0)
        j = float(self.objective(g, p))
        res = float(np.max(np.abs(np.array(self.constraints(g, p)))))
        return j, res

    def solve(self, x0, node_u=None):
        """IPOPT from mpclab's point (node_u) or do-mpc's default start; the
        first control, the objective at the end, the time, the status."""
        mpc = self.mpc
        mpc.reset_history()
        mpc._u0 = mpc.model._u(0)
        x0c = np.array(x0, dtype=float).reshape(2, 1)
        if node_u is None:
            mpc.x0 = x0c
            mpc.u0 = np.array([[0.0]])
            mpc.set_initial_guess()
        else:
            mpc.opt_x_num = self.guess(x0, node_u)
            mpc.flags["set_initial_guess"] = True
        t = time.perf_counter()
        u = mpc.make_step(x0c)
        dt = time.perf_counter() - t
        j = float(self.objective(mpc.opt_x_num, mpc.opt_p_num))
        return float(u[0, 0]), j, dt, mpc.solver_stats["return_status"]


def run(binary):
    rows, failures, groups = [], [], []
    for r in ROBUST:
        answers = [mpclab_tree(binary, r, x) for x in GRID]
        t = time.perf_counter()
        solver = DoMpcReactor(r)
        setup = time.perf_counter() - t
        times = []
        for x, ours in zip(GRID, answers):
            ctx = f"reactor R={r} x={x[0]},{x[1]}"
            bad = cost_mismatch(ours)
            if bad:
                failures.append(f"{ctx}: mpclab's problem is not the reactor's: {', '.join(bad)}")
            j_at, res = solver.at_mpclab(x, ours["solution"])
            u_w, j_w, _, st_w = solver.solve(x, ours["solution"])
            u_d, j_d, dt, st_d = solver.solve(x)
            times.append(dt)
            row = {
                "plant": "reactor", "robust_horizon": r, "x": list(x),
                "mpclab_u": ours["u"], "mpclab_objective": ours["value"],
                "mpclab_fallbacks": ours["fallbacks"], "mpclab_nodes": len(ours["solution"]),
                "dompc_objective_at_mpclab": j_at, "dompc_residual_at_mpclab": res,
                "ipopt_from_mpclab_u": u_w, "ipopt_from_mpclab_objective": j_w,
                "ipopt_from_mpclab_status": st_w,
                "dompc_default_u": u_d, "dompc_default_objective": j_d,
                "dompc_default_status": st_d, "dompc_default_seconds": dt,
            }
            rows.append(row)
            jo = ours["value"]
            if not (abs(j_at - jo) <= 1e-10 * max(abs(jo), 1.0) and res <= 1e-12):
                failures.append(f"{ctx}: do-mpc's objective at mpclab's controls {j_at!r} "
                                f"(constraint residual {res:.1e}), mpclab's value {jo!r}")
            if not (abs(u_w - ours["u"]) <= 1e-6 and abs(j_w - jo) <= 1e-9 * max(abs(jo), 1.0)):
                failures.append(f"{ctx}: IPOPT from mpclab's solution went to u {u_w!r} "
                                f"(J {j_w!r}, {st_w}); mpclab u {ours['u']!r} (J {jo!r})")
        step, wall = mpclab_bench(binary, r)
        med = statistics.median(times)
        groups.append({"robust_horizon": r, "dompc_setup_seconds": setup,
                       "dompc_make_step_median_s": med,
                       "mpclab_step_time_median_s": step, "mpclab_bench_wall_s": wall,
                       "ratio_dompc_over_mpclab": med / step})
    return rows, groups, failures


def report(rows, groups):
    print(f"{'case':<9} {'x':>10} {'mpclab u':>13} {'do-mpc u':>13} {'J mpclab':>12} "
          f"{'J do-mpc':>12} {'dJ at mpclab':>12} {'same':>5}")
    for row in rows:
        same = abs(row["dompc_default_u"] - row["mpclab_u"]) <= 1e-6
        rel = (row["dompc_objective_at_mpclab"] - row["mpclab_objective"]) / max(abs(row["mpclab_objective"]), 1.0)
        x = f"{row['x'][0]},{row['x'][1]}"
        print(f"R={row['robust_horizon']:<7} {x:>10} {row['mpclab_u']:>13.9f} {row['dompc_default_u']:>13.9f} "
              f"{row['mpclab_objective']:>12.8f} {row['dompc_default_objective']:>12.8f} "
              f"{rel:>12.1e} {'yes' if same else 'no':>5}")
    print()
    for g in groups:
        r = g["robust_horizon"]
        sub = [x for x in rows if x["robust_horizon"] == r]
        same = sum(abs(x["dompc_default_u"] - x["mpclab_u"]) <= 1e-6 for x in sub)
        lower = sum(x["mpclab_objective"] < x["dompc_default_objective"] - 1e-9 for x in sub)
        higher = sum(x["mpclab_objective"] > x["dompc_default_objective"] + 1e-9 for x in sub)
        print(f"reactor R={r}: do-mpc from its default start reaches mpclab's control at {same} of "
              f"{len(sub)} points (mpclab lower at {lower}, higher at {higher}); do-mpc setup "
              f"{g['dompc_setup_seconds']:.2f} s, make_step median {g['dompc_make_step_median_s'] * 1e3:.2f} ms; "
              f"mpclab step median {g['mpclab_step_time_median_s'] * 1e3:.3f} ms "
              f"(bench {g['mpclab_bench_wall_s']:.1f} s); do-mpc/mpclab {g['ratio_dompc_over_mpclab']:.1f}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mpclab", default=os.path.join(HERE, "..", "..", "target", "release", "mpclab"),
                    help="the mpclab binary (default: target/release/mpclab)")
    ap.add_argument("--out", help="write the rows as JSON here")
    args = ap.parse_args()
    if not os.access(args.mpclab, os.X_OK):
        sys.exit(f"no mpclab binary at {args.mpclab} (cargo build --release first, or --mpclab)")
    t = time.perf_counter()
    rows, groups, failures = run(args.mpclab)
    report(rows, groups)
    print(f"\nrun time {time.perf_counter() - t:.1f} s")
    if args.out:
        doc = {"generated_by": "tests/reference/dompc_reactor.py",
               "versions": {"do_mpc": do_mpc.__version__, "casadi": ca.__version__},
               "rows": rows, "timing": groups, "failures": failures}
        d = os.path.dirname(os.path.abspath(args.out))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".dompc-")
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1)
        os.replace(tmp, args.out)
    if failures:
        print(f"\n{len(failures)} failures over {len(rows)} points:", file=sys.stderr)
        for f in failures:
            print("  " + f, file=sys.stderr)
        sys.exit(1)
    print(f"all {len(rows)} points: do-mpc's objective at mpclab's controls is mpclab's value, "
          f"and IPOPT started there stays (a local minimum of do-mpc's problem)")


if __name__ == "__main__":
    main()
