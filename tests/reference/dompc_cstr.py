"""mpclab's `tree` against do-mpc's own multi-stage MPC, on do-mpc's CSTR.

The companion of dompc_reactor.py for assets/plants/cstr.toml, do-mpc's
examples/CSTR: states (C_a, C_b, T_R, T_K), controls (F, Q_dot), do-mpc's
ODE with alpha = beta = 1; one step = 5 classical RK4 substeps of dt/5,
dt = 0.005 (u constant over the step), plus the additive noise w; stage cost
1/2 [(x - xr)' Q (x - xr) + (u - ur)' R (u - ur)], terminal cost
1/2 (x - xr)' P (x - xr), Q = P = diag(0, 2, 0, 0), R = diag(2e-5, 5e-10),
horizon N = 20, F in [5, 100], Q_dot in [-8500, 0], and the soft constraint
T_R <= 140 of weight 100. mpclab's cost has no penalty on control changes:
the example's rterm is replaced by R on u - ur (the plant file says why), so
do-mpc gets mpclab's cost here, not the example's.

With `--tree-weights equal --tree-beyond hold`, mpclab's `tree` branches the
root (R = 1) into the product of -sqrt(3) sigma_i, 0, +sqrt(3) sigma_i over
the 4 noise axes (81 children), weighs every scenario equally (each node of
stage k >= 1 1/81) and lets each branch hold its noise beyond R. That is
do-mpc's problem for the discrete model x+ = RK4(x, u) + w with four
uncertain parameters w_i of those three values each (`set_uncertainty_values`
makes the product), `n_robust = 1`, `n_horizon = 20`.

The soft constraint. mpclab adds p_n 100 max(0, T_R(z_n) - 140) at every
node n after the root, leaves included (p_n the node's weight). do-mpc's
`set_nl_cons('T_R', T_R, ub=140, soft_constraint=True,
penalty_term_cons=100)` (do_mpc 5.1, MPC._prepare_nlp and
Optimizer._setup_nl_cons) instead has one slack eps_{k,s} >= 0 per stage
k = 0..N-1 and scenario s, T_R(x_{k,s}) - eps_{k,s} <= 140, and adds
100 eps_{k,s} to the objective once per *branch* of node (k, s), without the
scenario weight 1/n_scenarios[k+1] its lterm gets. So the example's form
penalises the root (a constant) 81 times, each node of stages 1..N-1 with
weight 100 (not 100/81), and no leaf. To pose mpclab's problem with do-mpc's
own slacks this script gates them by two time-varying parameters: c_k
(T_R - 140) <= eps at the node's state, c_0 = 0 and c_k = 1/(n_scenarios[k]
n_branches[k]) for k >= 1; and d_k (T_R(x+) - 140) <= eps' on the state
after the step (x+ = RK4(x, u) + w, a function of the node's x, u, p),
d_k = 0 except d_{N-1} = 1/n_scenarios[N] (every node of stage N-1 has one
child, so its slack is its leaf's). At the optimum eps = max(0, c_k (T_R -
140)): the objective is mpclab's term for term. The gated next-state
constraint repeats the step's expression at every branch; `ca.cse` between
do-mpc's `prepare_nlp` and `create_nlp` (its documented route for editing
the NLP) merges it with the dynamics' copy: the same functions, a graph of
1.5 million instructions instead of 3.8, which about halves the time
IPOPT's derivatives take to build and to evaluate.

Checks, at the file's default noise (0.5 % of main.py's x0) at main.py's x0
and at a state nearer the constraint, and at the file's 0.1 % level (the
same NLP, other parameter values) at two states; in do-mpc's optimal plan
T_R sits on 140 at some nodes at all four:

1. the same objective: do-mpc's NLP objective, evaluated at mpclab's node
   controls (`control --json`'s `solution`), the states they imply under
   do-mpc's own dynamics constraints (their residual is checked too) and
   the slacks at their minimum, equals the script's own evaluation of
   mpclab's objective from those states (numpy, no casadi) to 1e-10, and
   mpclab's `value` to 1e-10 max(|value|, 1) plus an allowance: mpclab ends its
   multiplier loop when each node is within TOL_H = 1e-7 of the constraint
   (constrained.rs), and its value is the loop's envelope, which differs
   from the exact penalty by at most 100 p_n |h_n| at a node with
   |h_n| <= TOL_H; the allowance is their sum (shown as "allow"). mpclab's
   nodes are mapped onto do-mpc's scenarios by the noise values of each
   branch, not by position;
2. the same minimum: IPOPT started at mpclab's solution stops there (each
   first control within 1e-6 of its range; the objective within 1e-9
   max(|value|, 1) plus check 1's allowance of mpclab's value, and no higher
   than the exact objective at mpclab's controls);
3. for information, what do-mpc reaches from its own default start (zero
   controls, every state at x0, as main.py): its first control, its
   objective against mpclab's, how many nodes sit on T_R = 140 (within
   1e-6) in its plan, its time per `make_step` (the median of a noise
   level's solves), and the ratio to mpclab's own median step time at that
   level, from `mpclab bench --plant cstr --controllers tree ...` (the
   report's controllers[0].step_time_s.median; one closed-loop step per
   run, the tree being slow at the default level).

Every objective reported for an IPOPT end point is, like check 1's, the
exact objective of its node controls (`DoMpcCstr.at`), not IPOPT's own
value: that one carries the slacks' barrier offset (kept in the JSON).

The objective of check 1 is evaluated before IPOPT runs: do-mpc overwrites
`opt_x_num` in place (`opt_x_num.master = r['x']`), so a reference to it
taken before `make_step` holds IPOPT's end point afterwards. do-mpc's
decision variables are scaled as in examples/CSTR/template_mpc.py (T_R, T_K
by 100, F by 100, Q_dot by 2000): that changes IPOPT's iterates, not the
problem; every value put into or read from `opt_x_num` is converted.

Writes a JSON summary (--out) and prints a table; exits non-zero if 1 or 2
fails anywhere. Needs do-mpc and casadi (tests/reference/requirements.txt)."""

import argparse
import concurrent.futures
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

# assets/plants/cstr.toml, written out here on purpose (not read from
# mpclab): mpclab's own account of its problem is checked against it.
PAR = dict(K0_ab=1.287e12, K0_bc=1.287e12, K0_ad=9.043e9, E_A_ab=9758.3, E_A_bc=9758.3,
           E_A_ad=8560.0, H_R_ab=4.2, H_R_bc=-11.0, H_R_ad=-41.85, Rou=0.9342, Cp=3.01,
           Cp_k=2.0, A_R=0.215, V_R=10.01, m_k=5.0, T_in=130.0, K_w=4032.0, C_A0=5.1,
           alpha=1.0, beta=1.0)
STATES = ("C_a", "C_b", "T_R", "T_K")
CONTROLS = ("F", "Q_dot")
DT = 0.005
SUBSTEPS = 5
Q = np.diag([0.0, 2.0, 0.0, 0.0])
R_U = np.diag([2e-5, 5e-10])
P = np.diag([0.0, 2.0, 0.0, 0.0])
X_REF = np.array([0.7053482, 0.6, 134.14, 131.58782])
U_REF = np.array([8.886923, -2212.4315])
HORIZON = 20
# The file's first noise level (its default) and its second.
SIGMA = (0.004, 0.0025, 0.67, 0.65)
SIGMA_LOW = (0.0008, 0.0005, 0.134, 0.13)
U_LO = np.array([5.0, -8500.0])
U_HI = np.array([100.0, 0.0])
T_MAX = 140.0
PENALTY = 100.0
ROBUST = 1
XI = (-math.sqrt(3.0), 0.0, math.sqrt(3.0))
# mpclab's tolerance on h at the end of its multiplier loop (constrained.rs TOL_H).
TOL_H = 1e-7
MAIN_X0 = (0.8, 0.5, 134.14, 130.0)
# Per noise level, the states: main.py's x0 and states nearer the constraint
# (the last one's root above it). At each, do-mpc's plan has T_R on 140 at
# some nodes (the table's "on 140"), so the soft constraint is in play.
CASES = [(SIGMA, [MAIN_X0, (0.8, 0.5, 139.5, 135.0)]),
         (SIGMA_LOW, [(0.8, 0.5, 139.5, 135.0), (0.7, 0.6, 140.5, 135.0)])]
# examples/CSTR/template_mpc.py's scaling of do-mpc's decision variables.
X_SCALE = np.array([1.0, 1.0, 100.0, 100.0])
U_SCALE = np.array([100.0, 2000.0])
BENCH_STEPS = 1


def dxdt(x, u, exp=ca.exp):
    """template_model.py's ODE (alpha, beta at 1); `exp` lets numpy use it."""
    C_a, C_b, T_R, T_K = x[0], x[1], x[2], x[3]
    F, Q_dot = u[0], u[1]
    p = PAR
    K_1 = p["beta"] * p["K0_ab"] * exp(-p["E_A_ab"] / (T_R + 273.15))
    K_2 = p["K0_bc"] * exp(-p["E_A_bc"] / (T_R + 273.15))
    K_3 = p["K0_ad"] * exp(-p["alpha"] * p["E_A_ad"] / (T_R + 273.15))
    return [F * (p["C_A0"] - C_a) - K_1 * C_a - K_3 * C_a ** 2,
            -F * C_b + K_1 * C_a - K_2 * C_b,
            ((K_1 * C_a * p["H_R_ab"] + K_2 * C_b * p["H_R_bc"] + K_3 * C_a ** 2 * p["H_R_ad"])
             / (-p["Rou"] * p["Cp"])) + F * (p["T_in"] - T_R)
            + ((p["K_w"] * p["A_R"]) * (-(T_R - T_K))) / (p["Rou"] * p["Cp"] * p["V_R"]),
            (Q_dot + p["K_w"] * p["A_R"] * (T_R - T_K)) / (p["m_k"] * p["Cp_k"])]


def rk4(x, u, vec=ca.vertcat, exp=ca.exp):
    """One step: SUBSTEPS classical RK4 steps of DT / SUBSTEPS, u constant."""
    h = DT / SUBSTEPS
    f = lambda x_: vec(*dxdt(x_, u, exp))  # noqa: E731
    for _ in range(SUBSTEPS):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def rk4_np(x, u):
    """The same step in numpy: an evaluation of mpclab's objective that
    shares no code with do-mpc's."""
    return rk4(x, u, vec=lambda *v: np.array(v), exp=np.exp)


def mpclab_tree(binary, x, sigma):
    cmd = [binary, "control", "--plant", "cstr",
           "--controller", "tree", "--tree-robust-horizon", str(ROBUST),
           "--tree-weights", "equal", "--tree-beyond", "hold",
           "--x=" + ",".join(repr(float(v)) for v in x), "--json"]
    if sigma != SIGMA:
        # the default level is left to mpclab's plant file (and checked)
        cmd.append("--sigma=" + ",".join(repr(v) for v in sigma))
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def mpclab_bench(binary, sigma):
    """mpclab's median step time of the same controller (its bench report)."""
    fd, path = tempfile.mkstemp(prefix="mpclab-bench-", suffix=".json")
    os.close(fd)
    cmd = [binary, "bench", "--plant", "cstr", "--controllers", "tree",
           "--tree-weights", "equal", "--tree-beyond", "hold",
           "--tree-robust-horizon", str(ROBUST), "--runs", "2", "--steps", str(BENCH_STEPS),
           "--quiet", "--out", path]
    if sigma != SIGMA:
        cmd.append("--sigma=" + ",".join(repr(v) for v in sigma))
    try:
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t
        with open(path) as f:
            doc = json.load(f)
    finally:
        os.unlink(path)
    c = doc["controllers"][0]
    assert c["name"] == "tree", c["name"]
    return c["step_time_s"]["median"], c["fallbacks"], wall


def problem_mismatch(ours, sigma):
    """Where mpclab's account of its problem differs from the CSTR above."""
    cost, bad = ours["cost"], []
    for name, want in (("Q", Q), ("R", R_U), ("P", P), ("x_ref", X_REF), ("u_ref", U_REF)):
        if not np.allclose(np.array(cost[name], dtype=float), want, rtol=0, atol=1e-15):
            bad.append(f"{name} {cost[name]}")
    if ours["horizon"] != HORIZON:
        bad.append(f"horizon {ours['horizon']}")
    if not np.allclose(ours["sigma"], sigma, rtol=0, atol=1e-15):
        bad.append(f"sigma {ours['sigma']}")
    if not np.array_equal(np.array(ours["bounds"], dtype=float), np.c_[U_LO, U_HI]):
        bad.append(f"bounds {ours['bounds']}")
    if ours["states"] != list(STATES) or ours["controls"] != list(CONTROLS):
        bad.append(f"names {ours['states']} {ours['controls']}")
    nodes = 1 + 3 ** len(STATES) * (HORIZON - 1)
    if len(ours["solution"]) != nodes:
        bad.append(f"{len(ours['solution'])} control nodes (want {nodes}: 81 children, product rule)")
    return bad


def stage_cost(x, u):
    e, d = x - X_REF, u - U_REF
    return 0.5 * (e @ Q @ e + d @ R_U @ d)


def terminal_cost(x):
    e = x - X_REF
    return 0.5 * e @ P @ e


class DoMpcCstr:
    """do-mpc's multi-stage MPC of the CSTR, with mpclab's cost and soft constraint."""

    def __init__(self):
        model = do_mpc.model.Model("discrete")
        xs = [model.set_variable("_x", n) for n in STATES]
        us = [model.set_variable("_u", n) for n in CONTROLS]
        ws = [model.set_variable("_p", "w_" + n) for n in STATES]
        model.set_variable("_tvp", "c_now")
        model.set_variable("_tvp", "c_next")
        nxt = rk4(ca.vertcat(*xs), ca.vertcat(*us)) + ca.vertcat(*ws)
        for i, n in enumerate(STATES):
            model.set_rhs(n, nxt[i])
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = HORIZON
        mpc.settings.n_robust = ROBUST
        mpc.settings.t_step = DT
        mpc.settings.store_full_solution = False
        # bound_relax_factor 0: by default IPOPT relaxes every bound by 1e-8,
        # and the slacks of the objective's 3240 terms 100 eps (two per
        # stage, node and branch) then end at -1e-8: -3.2e-3 on an objective
        # of 1e-2.
        mpc.settings.nlpsol_opts.update({"ipopt.tol": 1e-12, "ipopt.max_iter": 1000,
                                        "ipopt.bound_relax_factor": 0.0})
        mpc.settings.supress_ipopt_output()
        for i, n in enumerate(STATES):
            mpc.scaling["_x", n] = X_SCALE[i]
        for i, n in enumerate(CONTROLS):
            mpc.scaling["_u", n] = U_SCALE[i]
            mpc.bounds["lower", "_u", n] = U_LO[i]
            mpc.bounds["upper", "_u", n] = U_HI[i]
        # The cost and constraints in the model's own symbols (after setup,
        # do-mpc has replaced the ones set_variable returned).
        xm = ca.vertcat(*[model.x[n] for n in STATES])
        um = ca.vertcat(*[model.u[n] for n in CONTROLS])
        wm = ca.vertcat(*[model.p["w_" + n] for n in STATES])
        e, d = xm - X_REF, um - U_REF
        mpc.set_objective(
            lterm=0.5 * (ca.mtimes([e.T, Q, e]) + ca.mtimes([d.T, R_U, d])),
            mterm=0.5 * ca.mtimes([e.T, P, e]))
        x_next = rk4(xm, um) + wm
        mpc.set_nl_cons("T_R", model.tvp["c_now"] * (xm[2] - T_MAX), ub=0.0,
                        soft_constraint=True, penalty_term_cons=PENALTY)
        mpc.set_nl_cons("T_R_next", model.tvp["c_next"] * (x_next[2] - T_MAX), ub=0.0,
                        soft_constraint=True, penalty_term_cons=PENALTY)
        self.mpc = mpc
        self.set_sigma(SIGMA)
        # The gates of the soft constraints: they need the tree's shape,
        # which do-mpc computes from the settings alone.
        self.branches, self.scenarios, self.child, _, self.offset = mpc._setup_scenario_tree()
        c_now = [0.0] + [1.0 / (self.scenarios[k] * self.branches[k]) for k in range(1, HORIZON)]
        assert self.branches[HORIZON - 1] == 1, "d_{N-1} needs one child per node at N-1"
        c_next = [0.0] * (HORIZON - 1) + [1.0 / self.scenarios[HORIZON]]
        tvp = mpc.get_tvp_template()
        for k in range(HORIZON):
            tvp["_tvp", k, "c_now"] = c_now[k]
            tvp["_tvp", k, "c_next"] = c_next[k]
        self.c_now, self.c_next, self.tvp = c_now, c_next, tvp
        mpc.set_tvp_fun(lambda t: tvp)
        mpc.prepare_nlp()
        mpc.nlp_cons = [ca.cse(ca.vertcat(*mpc.nlp_cons))]
        mpc.create_nlp()
        self.objective = ca.Function("J", [mpc._opt_x, mpc._opt_p], [mpc._nlp_obj])
        self.constraints = ca.Function("g", [mpc._opt_x, mpc._opt_p], [mpc._nlp_cons])
        self.g_lb = np.ravel(np.array(mpc._nlp_cons_lb, dtype=float))
        self.g_ub = np.ravel(np.array(mpc._nlp_cons_ub, dtype=float))
        # The same step in fresh symbols (do-mpc's are slices of its
        # structs), for the states mpclab's controls imply in do-mpc's terms.
        x_, u_, w_ = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("w", 4)
        self.step = ca.Function("step", [x_, u_, w_], [rk4(x_, u_) + w_])
        self.map_nodes()

    def set_sigma(self, sigma):
        """The noise values of the scenarios: parameters of the NLP, so a
        new level needs no new problem."""
        self.sigma = tuple(sigma)
        values = {"w_" + n: np.array([xi * s for xi in XI]) for n, s in zip(STATES, sigma)}
        self.mpc.set_uncertainty_values(**values)
        if hasattr(self, "stages"):
            self.map_nodes()

    def map_nodes(self):
        # do-mpc's parameter scenarios: the w of each index.
        p = self.mpc.p_fun(0.0)
        self.p_values = [np.array([float(p["_p", i, "w_" + n]) for n in STATES])
                         for i in range(self.mpc.n_combinations)]
        self.stages, self.node_noise = self.node_map()

    def node_map(self):
        """do-mpc's scenario of each of mpclab's tree nodes, per stage, and the
        noise do-mpc applies on the way into it. Within the robust horizon
        mpclab's child b of node j is node 81 j + b with noise xi_i sigma_i,
        xi_i = XI[digit i of b in base 3] (the first axis the most
        significant); it is matched to the do-mpc branch whose parameter
        scenario has those values. Beyond it mpclab's node j has the one
        child j, holding its noise; do-mpc's parameter scenario of that
        branch must be the same noise."""
        nw = len(STATES)
        stages, noise = [[0]], [[None]]
        for k in range(HORIZON):
            nxt, nxt_noise = [], []
            for j, s in enumerate(stages[k]):
                nb = self.branches[k]
                kids = [int(c) for c in self.child[k][s][:nb]]
                ws = [self.p_values[b + self.offset[k][s]] for b in range(nb)]
                if k < ROBUST:
                    assert nb == 3 ** nw, (k, nb)
                    for b in range(nb):
                        digits = [(b // 3 ** (nw - 1 - i)) % 3 for i in range(nw)]
                        want = np.array([XI[d] * self.sigma[i] for i, d in enumerate(digits)])
                        hits = [i for i, w in enumerate(ws)
                                if np.allclose(w, want, rtol=1e-15, atol=0)]
                        assert len(hits) == 1, (k, s, b, want)
                        nxt.append(kids[hits[0]])
                        nxt_noise.append(ws[hits[0]])
                else:
                    assert nb == 1, (k, nb)
                    held = noise[k][j]
                    assert held is not None and np.array_equal(ws[0], held), (k, s, ws[0], held)
                    nxt.append(kids[0])
                    nxt_noise.append(ws[0])
            stages.append(nxt)
            noise.append(nxt_noise)
        return stages, noise

    def opt_p(self, x0):
        p = self.mpc._opt_p(0)
        p["_x0"] = x0
        p["_p"] = self.mpc.p_fun(0.0)["_p"]
        p["_tvp"] = self.tvp["_tvp"]
        p["_u_prev"] = 0.0
        return p

    def mpclab_objective(self, x0, node_u):
        """mpclab's objective from its node controls, in numpy: sum over
        nodes of p_n [g (gN at a leaf) + 100 max(0, T_R - 140)], the root
        unpenalised; and h = T_R - 140 at every node after the root with its
        weight. mpclab's node i is the i-th of `stages` in stage order, its
        children the next stage's entries nb j .. nb j + nb - 1."""
        xs = [np.array(x0, dtype=float)]
        j, hs, i = 0.0, [], 0
        for k in range(HORIZON + 1):
            p_k = 1.0 / len(self.stages[k])
            nxt = []
            for jj, x in enumerate(xs):
                if k > 0:
                    hs.append((x[2] - T_MAX, p_k))
                pen = PENALTY * max(0.0, x[2] - T_MAX) if k > 0 else 0.0
                if k == HORIZON:
                    j += p_k * (terminal_cost(x) + pen)
                    continue
                u = np.array(node_u[i], dtype=float)
                i += 1
                j += p_k * (stage_cost(x, u) + pen)
                xn = rk4_np(x, u)
                nb = self.branches[k]
                for c in range(nb):
                    nxt.append(xn + self.node_noise[k + 1][nb * jj + c])
            xs = nxt
        assert i == len(node_u), (i, len(node_u))
        return j, hs

    def guess(self, x0, node_u):
        """do-mpc's (scaled) variables at mpclab's node controls, the states
        they imply under do-mpc's dynamics (its parameter scenario per branch,
        via casadi's step), and every slack at its minimum."""
        g = self.mpc._opt_x(0)
        xs = {(0, 0): np.array(x0, dtype=float)}
        i = 0
        for k in range(HORIZON):
            for s in self.stages[k]:
                uk = np.array(node_u[i], dtype=float)
                i += 1
                g["_u", k, s] = uk / U_SCALE
                g["_x", k, s, -1] = xs[(k, s)] / X_SCALE
                g["_eps", k, s, "T_R"] = max(0.0, self.c_now[k] * (xs[(k, s)][2] - T_MAX))
                for b in range(self.branches[k]):
                    w = self.p_values[b + self.offset[k][s]]
                    ch = int(self.child[k][s][b])
                    xs[(k + 1, ch)] = np.array(self.step(xs[(k, s)], uk, w)).ravel()
                if self.c_next[k] != 0.0:
                    ch = int(self.child[k][s][0])
                    g["_eps", k, s, "T_R_next"] = max(
                        0.0, self.c_next[k] * (xs[(k + 1, ch)][2] - T_MAX))
        for s in self.stages[HORIZON]:
            g["_x", HORIZON, s, -1] = xs[(HORIZON, s)] / X_SCALE
        assert i == len(node_u), (i, len(node_u))
        return g

    def residual(self, g, p):
        """The largest violation of do-mpc's constraints at g (equalities:
        the dynamics and the initial state; inequalities: the slacks')."""
        v = np.ravel(np.array(self.constraints(g, p)))
        return float(np.max(np.maximum(np.maximum(v - self.g_ub, self.g_lb - v), 0.0)))

    def at(self, x0, node_u):
        """do-mpc's objective and its constraints' largest residual at node
        controls (mpclab's, or an IPOPT end point's), the states they imply
        and the slacks at their minimum: the exact objective of those
        controls. IPOPT's own value at its end point is not: its slacks end
        a barrier's distance inside their bound, each weighed by 100 (and
        with IPOPT's default bound_relax_factor 1e-8 they end outside it,
        which made do-mpc's objective 3.2e-3 low here, below zero at one
        state)."""
        g, p = self.guess(x0, node_u), self.opt_p(x0)
        return float(self.objective(g, p)), self.residual(g, p)

    def plan_on_bound(self):
        """In do-mpc's last solution: the largest T_R over the nodes after
        the root and how many are within 1e-6 of 140."""
        t = [float(self.mpc.opt_x_num["_x", k, s, -1, "T_R"]) * X_SCALE[2]
             for k in range(1, HORIZON + 1) for s in self.stages[k]]
        return max(t), int(sum(abs(v - T_MAX) <= 1e-6 for v in t))

    def node_controls(self):
        """do-mpc's last solution as node controls in mpclab's order."""
        g = self.mpc.opt_x_num
        return [list(np.ravel(np.array(g["_u", k, s])) * U_SCALE)
                for k in range(HORIZON) for s in self.stages[k]]

    def solve(self, x0, node_u=None):
        """IPOPT from mpclab's point (node_u) or do-mpc's default start: the
        first control, IPOPT's objective at its end, the end's node
        controls, the time, the status."""
        mpc = self.mpc
        mpc.reset_history()
        mpc._u0 = mpc.model._u(0)
        x0c = np.array(x0, dtype=float).reshape(-1, 1)
        if node_u is None:
            mpc.x0 = x0c
            mpc.u0 = np.zeros((len(CONTROLS), 1))
            mpc.set_initial_guess()
        else:
            mpc.opt_x_num = self.guess(x0, node_u)
            mpc.flags["set_initial_guess"] = True
        t = time.perf_counter()
        u = mpc.make_step(x0c)
        dt = time.perf_counter() - t
        j = float(self.objective(mpc.opt_x_num, mpc.opt_p_num))
        return ([float(v) for v in np.ravel(u)], j, self.node_controls(), dt,
                mpc.solver_stats["return_status"])


def run(binary):
    rows, failures = [], []
    # mpclab's answers (one core, seconds each where it falls back) while
    # do-mpc builds its NLP on the other (do-mpc's setup time is for the
    # record only; no time compared below overlaps).
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        answers = [[pool.submit(mpclab_tree, binary, x, sigma) for x in xs]
                   for sigma, xs in CASES]
        t = time.perf_counter()
        solver = DoMpcCstr()
        setup = time.perf_counter() - t
        answers = [[a.result() for a in row] for row in answers]
    timing = []
    for (sigma, xs), docs in zip(CASES, answers):
        solver.set_sigma(sigma)
        times = []
        for x, ours in zip(xs, docs):
            ctx = f"cstr sigma={sigma[0]} x={','.join(str(v) for v in x)}"
            bad = problem_mismatch(ours, sigma)
            if bad:
                failures.append(f"{ctx}: mpclab's problem is not the CSTR's: {', '.join(bad)}")
                continue
            j_here, hs = solver.mpclab_objective(x, ours["solution"])
            allow = sum(p * PENALTY * abs(h) for h, p in hs if abs(h) <= TOL_H)
            j_at, res = solver.at(x, ours["solution"])
            u_w, jw_ipopt, nodes_w, _, st_w = solver.solve(x, ours["solution"])
            j_w = solver.at(x, nodes_w)[0]
            u_d, jd_ipopt, nodes_d, dt, st_d = solver.solve(x)
            t_max, on_bound = solver.plan_on_bound()
            j_d = solver.at(x, nodes_d)[0]
            times.append(dt)
            jo = ours["value"]
            row = {
                "plant": "cstr", "robust_horizon": ROBUST, "sigma": list(sigma), "x": list(x),
                "mpclab_u": ours["u"], "mpclab_objective": jo,
                "mpclab_fallbacks": ours["fallbacks"], "mpclab_nodes": len(ours["solution"]),
                "mpclab_objective_here": j_here, "mpclab_allowance": allow,
                "mpclab_max_T_R": max(h for h, _ in hs) + T_MAX,
                "mpclab_nodes_within_tol_h": int(sum(abs(h) <= TOL_H for h, _ in hs)),
                "dompc_objective_at_mpclab": j_at, "dompc_residual_at_mpclab": res,
                "ipopt_from_mpclab_u": u_w, "ipopt_from_mpclab_objective": j_w,
                "ipopt_from_mpclab_objective_ipopt": jw_ipopt,
                "ipopt_from_mpclab_status": st_w,
                "dompc_default_u": u_d, "dompc_default_objective": j_d,
                "dompc_default_objective_ipopt": jd_ipopt,
                "dompc_default_status": st_d, "dompc_default_seconds": dt,
                "dompc_default_max_T_R": t_max, "dompc_default_nodes_on_140": on_bound,
            }
            rows.append(row)
            if not abs(j_here - j_at) <= 1e-10 * max(abs(j_at), 1.0):
                failures.append(f"{ctx}: this script's own evaluation of mpclab's objective "
                                f"{j_here!r} is not do-mpc's {j_at!r} (not the same problem)")
            scale = max(abs(jo), 1.0) if jo is not None else 1.0
            if not (jo is not None and abs(j_at - jo) <= 1e-10 * scale + allow and res <= 1e-10):
                failures.append(f"{ctx}: do-mpc's objective at mpclab's controls {j_at!r} "
                                f"(constraint residual {res:.1e}), mpclab's value {jo!r} "
                                f"(allowance {allow:.1e}; {ours['fallbacks']} fallbacks)")
            du = np.abs(np.array(u_w) - np.array(ours["u"])) / (U_HI - U_LO)
            # IPOPT from mpclab's point ends no higher than that point's exact
            # objective, and within check 1's allowance of mpclab's value.
            if not (np.all(du <= 1e-6) and jo is not None
                    and abs(j_w - jo) <= 1e-9 * scale + allow
                    and j_w <= j_at + 1e-10 * scale):
                failures.append(f"{ctx}: IPOPT from mpclab's solution went to u {u_w!r} "
                                f"(J {j_w!r}, {st_w}); mpclab u {ours['u']!r} (J {jo!r})")
        step, fallbacks, wall = mpclab_bench(binary, sigma)
        med = statistics.median(times)
        timing.append({"robust_horizon": ROBUST, "sigma": list(sigma),
                       "dompc_setup_seconds": setup,
                       "dompc_make_step_seconds": times, "dompc_make_step_median_s": med,
                       "mpclab_step_time_median_s": step, "mpclab_bench_fallbacks": fallbacks,
                       "mpclab_bench_steps": BENCH_STEPS, "mpclab_bench_wall_s": wall,
                       "ratio_dompc_over_mpclab": med / step})
    return rows, timing, failures


def fmt_u(u):
    return f"({u[0]:.6f}, {u[1]:.4f})"


def rel(a, b):
    """(a - b) / |b|, NaN where b is missing."""
    return (a - b) / abs(b) if b else math.nan


def report(rows, timing):
    print(f"{'sigma':<6}{'x':<22}{'mpclab u':>24}{'do-mpc u':>24}{'J mpclab':>15}{'J do-mpc':>13}"
          f"{'rel':>9}{'at mpclab':>10}{'allow':>9}{'max T_R':>9}{'on 140':>7}{'fb':>3}")
    for row in rows:
        jo = row["mpclab_objective"]
        x = ",".join(f"{v:g}" for v in row["x"])
        level = "0.5 %" if row["sigma"] == list(SIGMA) else "0.1 %"
        print(f"{level:<6}{x:<22}{fmt_u(row['mpclab_u']):>24}{fmt_u(row['dompc_default_u']):>24}"
              f"{jo if jo is not None else math.nan:>15.10g}{row['dompc_default_objective']:>13.10f}"
              f"{rel(row['dompc_default_objective'], jo):>9.1e}"
              f"{rel(row['dompc_objective_at_mpclab'], jo):>10.1e}"
              f"{row['mpclab_allowance'] / abs(jo) if jo else math.nan:>9.1e}"
              f"{row['mpclab_max_T_R']:>9.3f}{row['dompc_default_nodes_on_140']:>7}"
              f"{row['mpclab_fallbacks']:>3}")
    print("u = (F, Q_dot), the first controls; J do-mpc: the objective of do-mpc's plan from its "
          "default start; rel: (J do-mpc - J mpclab) / J mpclab; at mpclab: (do-mpc's objective at "
          "mpclab's controls - J mpclab) / J mpclab; allow: check 1's TOL_H allowance / J mpclab; "
          "max T_R over mpclab's nodes; on 140: nodes of do-mpc's plan within 1e-6 of 140; fb: "
          "mpclab's fallbacks")
    print()
    print(f"{'sigma':<6}{'x':<22}{'IPOPT from mpclab: u':>26}{'du / range':>11}{'J':>15}{'rel':>9}  status")
    for row in rows:
        jo = row["mpclab_objective"]
        x = ",".join(f"{v:g}" for v in row["x"])
        level = "0.5 %" if row["sigma"] == list(SIGMA) else "0.1 %"
        du = np.max(np.abs(np.array(row["ipopt_from_mpclab_u"]) - np.array(row["mpclab_u"]))
                    / (U_HI - U_LO))
        print(f"{level:<6}{x:<22}{fmt_u(row['ipopt_from_mpclab_u']):>26}{du:>11.1e}"
              f"{row['ipopt_from_mpclab_objective']:>15.10f}"
              f"{rel(row['ipopt_from_mpclab_objective'], jo):>9.1e}  {row['ipopt_from_mpclab_status']}")
    print()
    print(f"do-mpc setup {timing[0]['dompc_setup_seconds']:.1f} s")
    for g in timing:
        level = "0.5 %" if g["sigma"] == list(SIGMA) else "0.1 %"
        print(f"{level}: do-mpc make_step median {g['dompc_make_step_median_s']:.2f} s (of "
              f"{len(g['dompc_make_step_seconds'])}); mpclab step median "
              f"{g['mpclab_step_time_median_s']:.3f} s (bench, {g['mpclab_bench_steps']} step x 2 "
              f"runs, {g['mpclab_bench_fallbacks']} fallbacks, {g['mpclab_bench_wall_s']:.1f} s); "
              f"do-mpc/mpclab {g['ratio_dompc_over_mpclab']:.2f}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mpclab", default=os.path.join(HERE, "..", "..", "target", "release", "mpclab"),
                    help="the mpclab binary (default: target/release/mpclab)")
    ap.add_argument("--out", help="write the rows as JSON here")
    args = ap.parse_args()
    if not os.access(args.mpclab, os.X_OK):
        sys.exit(f"no mpclab binary at {args.mpclab} (cargo build --release first, or --mpclab)")
    t = time.perf_counter()
    rows, timing, failures = run(args.mpclab)
    report(rows, timing)
    print(f"\nrun time {time.perf_counter() - t:.1f} s")
    if args.out:
        doc = {"generated_by": "tests/reference/dompc_cstr.py",
               "versions": {"do_mpc": do_mpc.__version__, "casadi": ca.__version__},
               "rows": rows, "timing": timing, "failures": failures}
        d = os.path.dirname(os.path.abspath(args.out))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".dompc-")
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=1, default=lambda v: v.item())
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
