"""Independent reference for today's methods `tree` (multi-stage MPC on a
scenario tree) and `moments` (moment propagation by the unscented
transform): the same optimisation problems as mpclab's, written densely and
solved by a general-purpose minimiser.

Unlike mpclab (Newton on the tree with a Riccati recursion over its nodes,
exact second derivatives), the reference writes `tree` as do-mpc does, one
state trajectory per scenario (every path through the tree, with its
probability), the controls shared by the scenarios that pass through the same
node, and `moments` as a plain forward propagation. The gradient is taken by
the complex step (exact to rounding, no derivative of f0 coded), the
minimiser is scipy's BFGS from the reference's own init solution
(mpc_ref.init_solve, copied to every node), polished by Newton's method on
a central-difference Hessian of that gradient until the gradient's largest
entry is below 1e-11. Only numpy and scipy."""

import itertools
import math

import numpy as np
from scipy import optimize

STEP = 1e-30          # complex step
TOL = 1e-11           # stationarity: max |gradient|
BRANCH_W = (-math.sqrt(3.0), 0.0, math.sqrt(3.0))
BRANCH_P = (1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0)


def scenarios(prob, R):
    """Every scenario of the tree with robust horizon R: its probability, the
    index of the control it uses at each stage, and its noise at each stage
    (the three-point values within R, zero after)."""
    N = prob.N
    R = min(R, N)
    node_index = {}
    for k in range(N):
        for prefix in itertools.product(range(3), repeat=min(k, R)):
            node_index[(k, prefix)] = len(node_index)
    probs, idx, noise = [], [], []
    for branches in itertools.product(range(3), repeat=R):
        p = 1.0
        for b in branches:
            p *= BRANCH_P[b]
        probs.append(p)
        idx.append([node_index[(k, branches[:min(k, R)])] for k in range(N)])
        noise.append([prob.sigma * BRANCH_W[branches[k]] if k < R else 0.0 for k in range(N)])
    return np.array(probs), np.array(idx), np.array(noise), len(node_index)


def tree_objective(prob, x0, V, tree):
    """The probability-weighted N-step cost over the scenarios; V has shape
    (..., nodes) (a batch of control vectors, real or complex)."""
    probs, idx, noise, _ = tree
    x = np.full(V.shape[:-1] + (len(probs),), x0, dtype=V.dtype)
    J = 0.0
    for k in range(prob.N):
        u = V[..., idx[:, k]]
        J = J + probs * prob.g(x, u)
        x = prob.plant.f0(x) + u + noise[:, k]
    J = J + probs * prob.gN(x)
    return J.sum(axis=-1)


def moments_objective(prob, x0, V):
    """The cost of the propagated moments; V has shape (..., N)."""
    m = np.full(V.shape[:-1], x0, dtype=V.dtype)
    v = np.zeros(V.shape[:-1], dtype=V.dtype)
    J = 0.0
    for k in range(prob.N):
        u = V[..., k]
        J = J + 0.5 * ((m - prob.c) ** 2 + v + prob.a * u ** 2)
        s = np.sqrt(3.0 * v)
        f = [prob.plant.f0(m), prob.plant.f0(m + s), prob.plant.f0(m - s)]
        w = (2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0)
        mean = sum(wi * fi for wi, fi in zip(w, f))
        var = sum(wi * (fi - mean) ** 2 for wi, fi in zip(w, f))
        m = mean + u
        v = var + prob.sigma ** 2
    return J + 0.5 * ((m - prob.c) ** 2 + v)


def complex_step_gradient(obj, V):
    n = len(V)
    batch = V[None, :] + 1j * STEP * np.eye(n)
    return np.imag(obj(batch)) / STEP


def fd_hessian(g, V):
    n = len(V)
    h = 1e-5
    H = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        H[:, j] = (g(V + e) - g(V - e)) / (2.0 * h)
    return 0.5 * (H + H.T)


def minimise(obj, V0, method="BFGS"):
    """scipy's `method` (BFGS by default), then Newton on a central-difference
    Hessian of the exact gradient."""
    f = lambda V: float(np.real(obj(V.astype(complex))))
    g = lambda V: complex_step_gradient(obj, V)
    kw = {"hess": lambda V: fd_hessian(g, V)} if method == "trust-exact" else {}
    res = optimize.minimize(f, V0, jac=g, method=method, **kw)
    V = res.x
    for _ in range(20):
        grad = g(V)
        if np.max(np.abs(grad)) < TOL:
            break
        V = V - np.linalg.solve(fd_hessian(g, V), grad)
    grad = g(V)
    return V, f(V), float(np.max(np.abs(grad)))


# Where the problem has several local minima near init's solution, which one
# a minimiser reaches depends on its path: the reference also records the
# minima two other standard methods reach from the same start.
ALTERNATIVES = ("trust-exact", "CG")


def control(prob, method, x0, init_solve):
    """One state: the first control, the whole solution, objective and
    residual by BFGS, and the minima the alternative methods reach (only the
    stationary ones)."""
    U, _ = init_solve(prob, x0)
    if method == "moments":
        obj = lambda V: moments_objective(prob, x0, V)
        V0 = np.array(U, dtype=float)
    else:
        tree = scenarios(prob, int(method.split("-r")[1]))
        probs, idx, noise, nodes = tree
        obj = lambda V: tree_objective(prob, x0, V, tree)
        V0 = np.empty(nodes)
        for k in range(prob.N):
            V0[idx[:, k]] = U[k]
    V, J, res = minimise(obj, V0)
    alternatives = []
    for m in ALTERNATIVES:
        Va, Ja, ra = minimise(obj, V0, m)
        if ra < 1e-9:
            alternatives.append({"method": m, "u": float(Va[0]), "objective": Ja})
    return {"x": x0, "u": float(V[0]), "controls": [float(v) for v in V],
            "objective": J, "residual": res, "init_u": float(U[0]),
            "alternatives": alternatives}
