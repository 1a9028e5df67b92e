#!/usr/bin/env python3
"""Independent Python reference for mpclab's vector plants (n = 2 states,
m = 1 control): the noise-free N-step optimum (`init`) and the exact N-step
stochastic optimum in closed loop (`opt`).

Written from the problem statement (the maths), NOT from the Rust sources,
and by other methods than mpclab uses, so that it checks the Rust code:

* init: mpclab continues from the LQ problem of the map linearised at
  (xr, ur) with Newton; here the LQ plan is solved as ONE dense
  least-squares problem (numpy lstsq; no Riccati recursion) and is only the
  start of scipy.optimize.minimize(method="trust-exact") on U, with the exact
  gradient by the adjoint recursion through RK4's exact Jacobians (chain rule
  through the four stages, rk4_with_jacobians) and the Hessian by the
  complex step (h = 1e-20) on that adjoint gradient; then Newton steps while
  they lower max|gradient| (reached: <= 1.4e-13 everywhere, required 1e-9).
  The multi-start check uses a second minimiser (batched Newton with an
  eigenvalue-modified Hessian and Armijo backtracking) from: the LQ plan,
  u = ur, u = 0, two perturbations of the LQ plan, INIT_RANDOM random plans
  and, on sine-chain, the plan of a noise-free DP (cubic spline, opt's coarse
  grid), and lists every distinct minimum (max|dU| >= 1e-6) it finds.
* opt: backward DP on a rectangular 2-D grid. J_k and E_k = E[J_k(. + w)]
  are QUINTIC interpolating splines (RectBivariateSpline, kx = ky = 5, s = 0;
  mpclab: not-a-knot cubic), extended outside the box by their second-order
  Taylor polynomial at the nearest box point. The expectation is numerical
  quadrature, NOT a closed form: composite Gauss-Legendre (6 points per
  cell) on a lattice of cells at most one std wide whose ends contain every
  grid point (so every spline knot and the box ends), truncated at 8 std,
  done as two one-dimensional passes (exact for a tensor-product spline, see
  expectation_on_grid). The minimisation over u: a dense scan, then the
  Illinois root of V'(u) (exact derivatives of the spline and of RK4) on the
  scan bracket of each of the two best local minima, the better one taken.
  (Tensor Gauss-Hermite quadrature was tried first and rejected: on
  sine-chain, where the noise is not small against the features of J_k, 32
  against 64 nodes per axis still moved u(x0) by 1e-3.)

Problems (exactly as specified; none tuned). x_{k+1} = Phi(x_k, u_k) + w_k,
w_k ~ N(0, diag(std^2)) independent over k, added after the discretised map;
g = 1/2[(x-xr)'Q(x-xr) + (u-ur)'R(u-ur)], gN = 1/2 (x-xr)'P(x-xr); controls
unbounded.
* reactor: dcA/dt = -50 cA - 100 cA^2 + (1 - cA) u, dcB/dt = 50 cA - 100 cB
  - cB u, Phi = one RK4 step, dt = 0.001; Q = P = diag(100, 100), R = 0.1,
  xr = (0.215, 0.09), ur = 19.6, N = 20, T = 40, std = (0.002, 0.002).
* pendulum: theta'' = -(g/l) sin theta - b theta' + u/(m l^2), g = 9.81,
  l = m = 1, b = 0.2, Phi = one RK4 step, dt = 0.05; xr = (pi, 0), ur = 0,
  Q = P = diag(10, 1), R = 0.1, N = 20, T = 40, std = (0.005, 0.02).
* sine-chain: x1+ = sin(3 pi x1/4) + 0.5 x2, x2+ = sin(3 pi x2/4) + u;
  Q = P = I, R = 2, xr = 0, ur = 0, N = 5, T = 10, std = (0.1, 0.2).
x0 grids: the outer loop over the first state, as listed in the files.

Readings taken:
* RK4 holds u constant over the step; theta is not wrapped (the cost in
  (theta - pi)^2 is not periodic; no state leaves (0, 2 pi) anyway).
* opt's closed-loop policy is time-invariant: u(x) = argmin_u g(x, u) +
  E[J_1(Phi(x, u) + w)] at the measured state x, J_1 the (N-1)-step
  cost-to-go; J0(x0) is that minimum. Run cost C = sum_{k<T} g + gN(x_T).
* Monte-Carlo noise: numpy.random.default_rng(seed).standard_normal(
  (len(x0), RUNS, T, n)) * std, one fixed seed per plant (in the file), stored
  as noise[x0][run][k][i] so that the Rust side replays it bit for bit.
* init: `U` is trust-exact's minimum from the LQ plan; `U_best` the best
  minimum found from any start; "same minimum" is max|dU| < 1e-6.
* Box and u range (OPT_CFG) hold every closed-loop state, successor and
  minimiser: the files count states outside the box, successors outside it,
  minimisers on the u range's ends and failed brackets, in the build (all
  grid states of stages 1..N-1) and in the closed loops. Only in the build
  do border states of reactor and pendulum have successors outside the box
  (the extension is used there); in the closed loops every count is 0.

Accuracy measured (max over the x0 and the 30 runs; "halving": stored grid
against half the points per axis; "finer": stored grid against a finer
one, measured once, not in generate):
* reactor (41 x 41): halving J0 6.3e-9, u0 1.4e-9, mean C 1.5e-10, run C
  7.8e-10; finer (121 x 121) J0 3e-10, u0 1e-10, mean C 6e-11.
* pendulum (61 x 61): halving J0 2.3e-6, u0 1.4e-7, mean C 2.4e-8, run C
  1.2e-7; finer (121 x 121) J0 4e-8, u0 4e-9, mean C 5e-10.
* sine-chain (161 x 161): halving J0 5.5e-5, u0 3.6e-5, mean C 7.9e-4, run C
  2.5e-2; finer (321 x 321) J0 3.2e-6, u0 3.1e-6, mean C 6e-5, run C 2.1e-3
  (the policy is steep in places: u moves by 0.6 over 0.1 in x1, so single
  runs are sensitive; `cost_change_on_grid_halving` gives it per run).
* enlarging the box 1.5 times (at the coarse spacing) changes J0 by 3.5e-9
  (reactor), 9e-7 (pendulum), 5e-13 (sine-chain); refining the quadrature
  (10 points, 4 cells per std, 9 std; on the coarse grids) changes J0 and u0
  by at most 6e-13.
* symmetry (pendulum (theta, omega, u) -> (2 pi - theta, -omega, -u),
  sine-chain x -> -x, u -> -u): J0 and u0 symmetric to 2e-12.
* independent checks (run once): J0 - init's objective equals the
  small-noise expansion 1/2 sum_k tr(W d2V_k) (V_k the deterministic
  cost-to-go, Hessians by differences of init solutions) to 2e-7 (reactor)
  and 3e-6 (pendulum); on sine-chain a 20000-run Monte-Carlo of the N-step
  optimal time-varying policy reproduces J0 within one standard error
  (3.690 vs 3.689 +- 0.003 at (-1, -0.5)).

Findings (the problems as defined):
* reactor: the control has almost no authority (one step moves cA by
  7.4e-4 per unit of u, R = 0.1): U* stays within 19.07..19.60 at every x0,
  opt's u within 19.07..20.11 over the whole box, and u = ur throughout costs
  only 0.2-0.4 % more than U*. The costs are the natural decay's.
* pendulum: one minimum at every x0 (all starts agree); the torques are
  large, |u0| up to 24.75 (init and opt) against m g l = 9.81, 42.4 in opt's
  build at the box corners.
* sine-chain: 4 to 8 local minima of init at every x0 (0 included: U = 0 with
  J = 0 is the best there); trust-exact from the LQ plan does NOT reach the
  best at (-1, -0.5), (1, 0.5) (3.3389 against 2.8463) and (-0.5, 0.5),
  (0.5, -0.5) (2.6541 against 2.4684); the noise-free DP start reaches the
  best everywhere. opt's V(u) has two local minima at some states (relative
  gap down to 0.9 % in the build, 1.3 % in the closed loops), and at
  (-1, -0.5) the stochastic optimum u0 = 0.742 lies on the branch of init's
  LQ-start minimum (u0 = 0.786), not of its global one (u0 = -0.208).

Reproducibility: the same numpy/scipy give the same bits (one thread, fixed
summation orders, no parallelism; two runs are byte-identical). Against a
last-bit change of every sin, cos and exp (measured by scaling them by
1 +- 2^-52) every number moves by at most 1.2e-12 relative, EXCEPT inside
init's `multistart_path_sensitive` blocks: which start ends in which local
minimum of sine-chain changes (Newton paths from random starts cross basin
boundaries), so the start lists, their lengths and
`newton_from_lq_same_minimum` there must be compared loosely (or not at
all). `grad_inf_norm` values are rounding noise (< 1e-13) and pass
compare.py only through its absolute floor, which is enough.

Usage: vector_ref.py generate [--out tests/reference/data] [--plants a,b]
writes vector-init-<plant>.json and vector-opt-<plant>.json per plant.
Only numpy and scipy.
"""

import os

# one thread, for a modest CPU use and bit-for-bit repeatable BLAS/LAPACK calls
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import math
import time

import numpy as np
import scipy
from scipy import optimize
from scipy.interpolate import RectBivariateSpline

# ---------------------------------------------------------------------------
# Plants
# ---------------------------------------------------------------------------


def rk4_with_jacobians(f, fx, fu, x, u, h):
    """One classical RK4 step of dx/dt = f(x, u) with u held, and its exact
    Jacobians A = dPhi/dx, B = dPhi/du by the chain rule through the four
    stages. Batched: x (..., n), u (..., m); A (..., n, n), B (..., n, m).
    Holomorphic in (x, u) (no conj, no abs), so that it can be complex-stepped."""
    n = x.shape[-1]
    eye = np.eye(n)
    k1 = f(x, u)
    d1x, d1u = fx(x, u), fu(x, u)
    x2 = x + 0.5 * h * k1
    k2 = f(x2, u)
    F2, G2 = fx(x2, u), fu(x2, u)
    d2x = F2 @ (eye + 0.5 * h * d1x)
    d2u = F2 @ (0.5 * h * d1u) + G2
    x3 = x + 0.5 * h * k2
    k3 = f(x3, u)
    F3, G3 = fx(x3, u), fu(x3, u)
    d3x = F3 @ (eye + 0.5 * h * d2x)
    d3u = F3 @ (0.5 * h * d2u) + G3
    x4 = x + h * k3
    k4 = f(x4, u)
    F4, G4 = fx(x4, u), fu(x4, u)
    d4x = F4 @ (eye + h * d3x)
    d4u = F4 @ (h * d3u) + G4
    xn = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    A = eye + (h / 6.0) * (d1x + 2.0 * d2x + 2.0 * d3x + d4x)
    B = (h / 6.0) * (d1u + 2.0 * d2u + 2.0 * d3u + d4u)
    return xn, A, B


def rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _stack2(a, b):
    return np.stack([a, b], axis=-1)


def _mat2(a11, a12, a21, a22, like):
    z = np.zeros(like.shape + (2, 2), dtype=np.result_type(like, a11, a21, a22, a12))
    z[..., 0, 0], z[..., 0, 1], z[..., 1, 0], z[..., 1, 1] = a11, a12, a21, a22
    return z


class Plant:
    """x_{k+1} = Phi(x_k, u_k) + w_k; g, gN quadratic. `phi(x, u)` and
    `phi_jac(x, u)` -> (Phi, A, B) are batched over leading axes."""

    def __init__(self, name, n, m, Q, R, P, xr, ur, N, T, x0_grid, std, seed):
        self.name, self.n, self.m = name, n, m
        self.Q, self.R, self.P = (np.asarray(M, dtype=float) for M in (Q, R, P))
        self.xr = np.asarray(xr, dtype=float)
        self.ur = np.asarray(ur, dtype=float)
        self.N, self.T = N, T
        self.x0s = [list(map(float, x)) for x in x0_grid]
        self.std = np.asarray(std, dtype=float)
        self.seed = seed

    def g(self, x, u):
        e, v = x - self.xr, u - self.ur
        return 0.5 * (np.einsum("...i,ij,...j->...", e, self.Q, e)
                      + np.einsum("...i,ij,...j->...", v, self.R, v))

    def gN(self, x):
        e = x - self.xr
        return 0.5 * np.einsum("...i,ij,...j->...", e, self.P, e)


class Reactor(Plant):
    """GRAMPC-S's stochastic example (a continuously stirred reactor, van de Vusse type)."""
    DT = 0.001

    def __init__(self):
        grid = [(a, b) for a in (0.3, 0.5, 0.7) for b in (0.01, 0.05, 0.1)]
        super().__init__("reactor", 2, 1, np.diag([100.0, 100.0]), [[0.1]],
                         np.diag([100.0, 100.0]), [0.215, 0.09], [19.6], 20, 40,
                         grid, [0.002, 0.002], 20260101)
        self.settings = {"ode": "dcA/dt = -50 cA - 100 cA^2 + (1 - cA) u, "
                                "dcB/dt = 50 cA - 100 cB - cB u",
                         "discretisation": "one classical RK4 step", "dt": self.DT}

    @staticmethod
    def f(x, u):
        a, b, v = x[..., 0], x[..., 1], u[..., 0]
        return _stack2(-50.0 * a - 100.0 * a * a + (1.0 - a) * v, 50.0 * a - 100.0 * b - b * v)

    @staticmethod
    def fx(x, u):
        a, v = x[..., 0], u[..., 0]
        return _mat2(-50.0 - 200.0 * a - v, 0.0 * a, 50.0 + 0.0 * a, -100.0 - v, a)

    @staticmethod
    def fu(x, u):
        a, b = x[..., 0], x[..., 1]
        return _stack2(1.0 - a, -b)[..., None]

    def phi(self, x, u):
        return rk4(self.f, x, u, self.DT)

    def phi_jac(self, x, u):
        return rk4_with_jacobians(self.f, self.fx, self.fu, x, u, self.DT)


class Pendulum(Plant):
    """theta'' = -(g/l) sin theta - b theta' + u/(m l^2); theta = pi is upright."""
    DT, G, L, MASS, DAMP = 0.05, 9.81, 1.0, 1.0, 0.2

    def __init__(self):
        pi = math.pi
        grid = [(t, w) for t in (pi - 1.0, pi - 0.5, pi + 0.5, pi + 1.0) for w in (-1.0, 0.0, 1.0)]
        super().__init__("pendulum", 2, 1, np.diag([10.0, 1.0]), [[0.1]], np.diag([10.0, 1.0]),
                         [pi, 0.0], [0.0], 20, 40, grid, [0.005, 0.02], 20260102)
        self.settings = {"ode": "theta'' = -(g/l) sin(theta) - b theta' + u/(m l^2)",
                         "g": self.G, "l": self.L, "m": self.MASS, "b": self.DAMP,
                         "discretisation": "one classical RK4 step", "dt": self.DT}

    def f(self, x, u):
        th, om, v = x[..., 0], x[..., 1], u[..., 0]
        return _stack2(om, -(self.G / self.L) * np.sin(th) - self.DAMP * om
                       + v / (self.MASS * self.L ** 2))

    def fx(self, x, u):
        th = x[..., 0]
        return _mat2(0.0 * th, 1.0 + 0.0 * th, -(self.G / self.L) * np.cos(th),
                     -self.DAMP + 0.0 * th, th)

    def fu(self, x, u):
        th = x[..., 0]
        return _stack2(0.0 * th, 1.0 / (self.MASS * self.L ** 2) + 0.0 * th)[..., None]

    def phi(self, x, u):
        return rk4(self.f, x, u, self.DT)

    def phi_jac(self, x, u):
        return rk4_with_jacobians(self.f, self.fx, self.fu, x, u, self.DT)


class SineChain(Plant):
    """x1+ = sin(3 pi x1 / 4) + x2 / 2, x2+ = sin(3 pi x2 / 4) + u (a discrete map)."""
    K = 3.0 * math.pi / 4.0

    def __init__(self):
        grid = [(a, b) for a in (-1.0, -0.5, 0.0, 0.5, 1.0) for b in (-0.5, 0.0, 0.5)]
        super().__init__("sine-chain", 2, 1, np.eye(2), [[2.0]], np.eye(2), [0.0, 0.0], [0.0],
                         5, 10, grid, [0.1, 0.2], 20260103)
        self.settings = {"map": "x1+ = sin(3 pi x1 / 4) + 0.5 x2, x2+ = sin(3 pi x2 / 4) + u"}

    def phi(self, x, u):
        x1, x2, v = x[..., 0], x[..., 1], u[..., 0]
        return _stack2(np.sin(self.K * x1) + 0.5 * x2, np.sin(self.K * x2) + v)

    def phi_jac(self, x, u):
        x1, x2 = x[..., 0], x[..., 1]
        A = _mat2(self.K * np.cos(self.K * x1), 0.5 + 0.0 * x1, 0.0 * x1,
                  self.K * np.cos(self.K * x2), x1)
        B = _stack2(0.0 * x1, 1.0 + 0.0 * x1)[..., None]
        return self.phi(x, u), A, B


PLANTS = {"reactor": Reactor, "pendulum": Pendulum, "sine-chain": SineChain}


# ---------------------------------------------------------------------------
# A. init: the noise-free N-step optimum
# ---------------------------------------------------------------------------

CS_STEP = 1e-20      # complex step for the Hessian of the adjoint gradient
INIT_GTOL = 1e-9     # required: max |gradient| at the reported minimum
SAME_U = 1e-6        # two starts reach "the same minimum": max |U - U'| below this


def cost_and_gradient(plant, x0, U):
    """Noise-free N-step cost and its gradient by the adjoint recursion
    lambda_N = P e_N, grad_k = R v_k + B_k' lambda_{k+1}, lambda_k = Q e_k + A_k' lambda_{k+1}.
    Batched over the leading axes of U (..., N, m); complex U allowed."""
    N = plant.N
    x = np.broadcast_to(np.asarray(x0), U.shape[:-2] + (plant.n,)).astype(U.dtype)
    xs, As, Bs = [x], [], []
    J = 0.0
    for k in range(N):
        u = U[..., k, :]
        J = J + plant.g(x, u)
        x, A, B = plant.phi_jac(x, u)
        xs.append(x)
        As.append(A)
        Bs.append(B)
    J = J + plant.gN(x)
    lam = np.einsum("ij,...j->...i", plant.P, xs[N] - plant.xr)
    grad = np.empty_like(U)
    for k in range(N - 1, -1, -1):
        grad[..., k, :] = (np.einsum("ij,...j->...i", plant.R, U[..., k, :] - plant.ur)
                           + np.einsum("...ji,...j->...i", Bs[k], lam))
        lam = (np.einsum("ij,...j->...i", plant.Q, xs[k] - plant.xr)
               + np.einsum("...ji,...j->...i", As[k], lam))
    return J, grad, np.stack(xs, axis=-2)


def lq_plan(plant, x0):
    """The LQ problem of the map linearised at (xr, ur),
    f_lin(x, u) = Phi(xr, ur) + A (x - xr) + B (u - ur), written as ONE dense
    least-squares problem in V = U - ur: the deviations e_k = x_k - xr are
    affine in V (e = S0 + S V), and the cost is 1/2 ||W (S0 + S V)||^2 +
    1/2 ||R^{1/2} V||^2 with W = blockdiag(Q^{1/2}, ..., P^{1/2}) (Cholesky)."""
    n, m, N = plant.n, plant.m, plant.N
    c, A, B = plant.phi_jac(plant.xr, plant.ur)
    c = c - plant.xr
    S0 = np.zeros((N + 1, n))
    S = np.zeros((N + 1, n, N, m))
    S0[0] = np.asarray(x0) - plant.xr
    for k in range(N):
        S0[k + 1] = A @ S0[k] + c
        S[k + 1] = np.einsum("ij,jlm->ilm", A, S[k])
        S[k + 1, :, k, :] += B
    Lq = np.linalg.cholesky(plant.Q).T
    Lp = np.linalg.cholesky(plant.P).T
    Lr = np.linalg.cholesky(plant.R).T
    rows, rhs = [], []
    for k in range(N + 1):
        L = Lp if k == N else Lq
        rows.append(L @ S[k].reshape(n, N * m))
        rhs.append(-L @ S0[k])
    for k in range(N):
        blk = np.zeros((m, N * m))
        blk[:, k * m:(k + 1) * m] = Lr
        rows.append(blk)
        rhs.append(np.zeros(m))
    V = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return V.reshape(N, m) + plant.ur


def batch_hessian(plant, x0s, Z):
    """Hessians of P problems at once by the complex step on the adjoint gradient."""
    P, d = Z.shape[0], Z[0].size
    C = np.repeat(Z.astype(complex)[:, None], d, axis=1)          # (P, d, N, m)
    C.reshape(P, d, d)[:, np.arange(d), np.arange(d)] += 1j * CS_STEP
    X0 = np.repeat(x0s[:, None, :], d, axis=1).reshape(P * d, -1).astype(complex)
    _, G = _grad_from(plant, X0, C.reshape((P * d,) + Z.shape[1:]))
    H = G.reshape(P, d, d).imag / CS_STEP
    return 0.5 * (H + np.swapaxes(H, 1, 2))


def _grad_from(plant, X0, U):
    J, G, _ = cost_and_gradient(plant, X0, U)
    return J, G


def newton_batch(plant, x0s, Z0, max_iter=200):
    """Minimise P noise-free N-step problems at once (x0s (P, n), starts
    Z0 (P, N, m)) by Newton's method with an eigenvalue-modified Hessian
    (|lambda|, floored at 1e-10 max|lambda|: a descent direction at saddles and
    maxima too) and a backtracking Armijo line search (c1 = 1e-4, halving).
    Where the predicted decrease is below 1e-12 (1 + |J|) (J flat to rounding,
    the Armijo test is noise) the full step is taken if it lowers
    max|gradient|, and the problem stops when it does not, or at
    max|gradient| <= 1e-14. Returns U, J, max|g|, iterations and the smallest
    Hessian eigenvalue at the end."""
    P, shape = Z0.shape[0], Z0.shape[1:]
    d = int(np.prod(shape))
    Z = Z0.astype(float).copy()
    J, G = _grad_from(plant, x0s, Z)
    gmax = np.max(np.abs(G.reshape(P, d)), axis=1)
    active = gmax > 1e-14
    iters = np.zeros(P, dtype=int)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        H = batch_hessian(plant, x0s[idx], Z[idx])
        w, Vv = np.linalg.eigh(H)
        wmax = np.max(np.abs(w), axis=1, keepdims=True)
        wm = np.maximum(np.abs(w), 1e-10 * wmax)
        g = G[idx].reshape(idx.size, d)
        p = -np.einsum("pij,pj,pkj,pk->pi", Vv, 1.0 / wm, Vv, g)
        slope = np.einsum("pi,pi->p", g, p)
        # J flat to rounding: the Armijo test is noise, take the full step if
        # it lowers max|gradient|, else stop
        polish = np.abs(slope) < 1e-12 * (1.0 + np.abs(J[idx]))
        alpha = np.ones(idx.size)
        accepted = np.zeros(idx.size, dtype=bool)
        newZ = Z[idx].copy()
        for _ls in range(60):
            todo = np.flatnonzero(~accepted)
            if todo.size == 0:
                break
            trial = Z[idx[todo]] + alpha[todo, None, None] * p[todo].reshape((-1,) + shape)
            with np.errstate(all="ignore"):
                Jt, Gt = _grad_from(plant, x0s[idx[todo]], trial)
            gt = np.max(np.abs(Gt.reshape(todo.size, d)), axis=1)
            ok_armijo = np.isfinite(Jt) & (Jt <= J[idx[todo]] + 1e-4 * alpha[todo] * slope[todo])
            ok_polish = polish[todo] & np.isfinite(gt) & (gt < gmax[idx[todo]])
            ok = ok_armijo | ok_polish
            for j, t in enumerate(todo):
                if ok[j]:
                    accepted[t] = True
                    newZ[t] = trial[j]
                    J[idx[t]], G[idx[t]], gmax[idx[t]] = Jt[j], Gt[j], gt[j]
            alpha[todo[~ok]] *= 0.5
            if np.any(polish[todo[~ok]]):   # polish: only the full step is tried
                for t in todo[~ok]:
                    if polish[t]:
                        accepted[t] = True       # stop this one, keep its iterate
                        active[idx[t]] = False
        for t in np.flatnonzero(~accepted):   # no acceptable step in 60 halvings
            active[idx[t]] = False
        Z[idx] = newZ
        iters[idx] += 1
        active &= gmax > 1e-14
    H = batch_hessian(plant, x0s, Z)
    return Z, J, gmax, iters, np.linalg.eigvalsh(H)[:, 0]


def trust_exact(plant, x0, U_start):
    """scipy's trust-exact (exact adjoint gradient, complex-step Hessian) from
    U_start, then newton_batch's polish (full Newton steps while they lower
    max|gradient|), so that the last bits do not depend on where trust-exact stopped."""
    shape = U_start.shape
    x0 = np.asarray(x0, dtype=float)

    def fun(z):
        J, G, _ = cost_and_gradient(plant, x0, z.reshape(shape))
        return float(J), G.ravel()

    def hess(z):
        return batch_hessian(plant, x0[None], z.reshape((1,) + shape))[0]

    res = optimize.minimize(fun, U_start.ravel().astype(float), jac=True, hess=hess,
                            method="trust-exact", options={"gtol": 1e-11, "maxiter": 500})
    Z, J, gmax, iters, emin = newton_batch(plant, x0[None], res.x.reshape((1,) + shape))
    return Z[0], float(J[0]), float(gmax[0]), int(res.nit), int(iters[0]), float(emin[0])


def init_reference(plant, log, extra=()):
    """Per x0: the minimum that scipy's trust-exact reaches from the LQ plan
    (the reported U), and the minima that newton_batch reaches from the LQ
    plan, u = ur, u = 0, two perturbations of the LQ plan and INIT_RANDOM[plant]
    random plans (all problems of the plant in one batch)."""
    rng = np.random.default_rng(plant.seed + 7)
    u_scale = INIT_PERTURB[plant.name]
    names = ["lq", "u=ur", "u=0", "lq+perturbation1", "lq+perturbation2"]
    names += [f"random{j + 1}" for j in range(INIT_RANDOM[plant.name])]
    n_own = len(names)
    names += [name for name, _ in extra]
    S = len(names)
    X0, Z0, plans = [], [], []
    for x0 in plant.x0s:
        U_lq = lq_plan(plant, x0)
        plans.append(U_lq)
        starts = [U_lq, np.broadcast_to(plant.ur, U_lq.shape).copy(), np.zeros_like(U_lq),
                  U_lq + u_scale * rng.standard_normal(U_lq.shape),
                  U_lq + u_scale * rng.standard_normal(U_lq.shape)]
        starts += [plant.ur + u_scale * rng.standard_normal(U_lq.shape) for _ in names[5:n_own]]
        starts += [plans_x0[len(plans) - 1] for _, plans_x0 in extra]
        for U0 in starts:
            X0.append(x0)
            Z0.append(U0)
    X0, Z0 = np.array(X0, dtype=float), np.array(Z0)
    Z, J, gmax, iters, emin = newton_batch(plant, X0, Z0)
    out = []
    for i, x0 in enumerate(plant.x0s):
        U_te, J_te, g_te, nit_te, pol_te, e_te = trust_exact(plant, x0, plans[i])
        # every result: (start, U, J, max|g|, smallest Hessian eigenvalue)
        runs = [("lq (trust-exact)", U_te, J_te, g_te, e_te)]
        runs += [(names[j], Z[i * S + j], float(J[i * S + j]), float(gmax[i * S + j]),
                  float(emin[i * S + j])) for j in range(S)]
        minima = []   # the distinct minima found, in the order first reached
        for run in runs:
            for mnm in minima:
                if np.max(np.abs(mnm["U"] - run[1])) < SAME_U:
                    mnm["starts"].append(run[0])
                    break
            else:
                minima.append({"U": run[1], "objective": run[2], "grad_inf_norm": run[3],
                               "min_hessian_eigenvalue": run[4], "starts": [run[0]]})
        minima.sort(key=lambda mm: mm["objective"])
        best = minima[0]
        lq_best = bool(np.max(np.abs(U_te - best["U"])) < SAME_U or J_te <= best["objective"])
        _, _, xs = cost_and_gradient(plant, np.array(x0), U_te)
        J_lq, _, _ = cost_and_gradient(plant, np.array(x0), plans[i])
        not_conv = [r[0] for r in runs if not r[3] <= INIT_GTOL]
        entry = {
            "x0": x0,
            "U": U_te.tolist(),
            "objective": J_te,
            "grad_inf_norm": g_te,
            "min_hessian_eigenvalue": e_te,
            "x": xs.tolist(),
            "U_lq": plans[i].tolist(),
            "objective_at_U_lq": float(J_lq),
            "lq_start_reaches_best": lq_best,
            "best_objective": best["objective"],
            "U_best": best["U"].tolist(),
            "all_starts_same_minimum": len(minima) == 1,
            # which start ends in which minimum: Newton paths from the starts of
            # a multi-modal problem change basin under last-bit changes of
            # sin/cos/exp (seen on sine-chain), so compare this block loosely
            "multistart_path_sensitive": {
                "distinct_minima": len(minima),
                "minima": [dict(mm, U=mm["U"].tolist()) for mm in minima],
                "newton_from_lq_same_minimum": bool(np.max(np.abs(runs[1][1] - U_te)) < SAME_U),
                "starts_not_converged": not_conv,
            },
        }
        out.append(entry)
        log(f"  init {plant.name} x0={x0}: J*={J_te:.10g} u0*={U_te[0][0]:.10g} "
            f"|g|={g_te:.1e} ({nit_te} trust-exact iterations, {pol_te} polish) "
            f"minima={len(minima)} lq_best={lq_best}"
            + ("" if lq_best else f" best={best['objective']:.10g} from {best['starts'][0]}")
            + (f" NOT CONVERGED {not_conv}" if not_conv else ""))
    return out


#: scale of the perturbations of the LQ plan and of the random starts
INIT_PERTURB = {"reactor": 20.0, "pendulum": 5.0, "sine-chain": 0.5}
#: number of random starts ur + INIT_PERTURB N(0, I)
INIT_RANDOM = {"reactor": 3, "pendulum": 5, "sine-chain": 100}


# ---------------------------------------------------------------------------
# B. opt: the N-step stochastic optimum by backward DP on a 2-D grid
# ---------------------------------------------------------------------------


class GridFunction:
    """A function on the box [x0, x1] x [y0, y1], given by its values on a
    rectangular grid: inside, the interpolating RectBivariateSpline (s = 0,
    degree SPLINE_K in each variable); outside, the second-order Taylor
    polynomial of that spline at the nearest box point p = clip(s),
    J(p) + J'(p) d + 1/2 d' J''(p) d with d = s - p (C^1 across the border; a
    quadratic J is extended exactly). `value_grad` returns the exact gradient
    of that extension (where p moves along a face, its third derivative enters)."""

    def __init__(self, xs, ys, V, k):
        self.xs, self.ys = xs, ys
        self.k = k
        self.S = RectBivariateSpline(xs, ys, V, kx=k, ky=k, s=0)
        self.lo = np.array([xs[0], ys[0]])
        self.hi = np.array([xs[-1], ys[-1]])

    def _ev(self, p, dx=0, dy=0):
        if max(dx, dy) > self.k:      # (degree k: higher derivatives vanish)
            return np.zeros(p.shape[0])
        return self.S.ev(p[:, 0], p[:, 1], dx=dx, dy=dy)

    def value(self, s):
        shp = s.shape[:-1]
        s = s.reshape(-1, 2)
        p = np.clip(s, self.lo, self.hi)
        v = self._ev(p)
        out = np.flatnonzero(np.any(p != s, axis=1))
        if out.size:
            q, d = p[out], s[out] - p[out]
            v[out] += (self._ev(q, 1, 0) * d[:, 0] + self._ev(q, 0, 1) * d[:, 1]
                       + 0.5 * self._ev(q, 2, 0) * d[:, 0] ** 2
                       + self._ev(q, 1, 1) * d[:, 0] * d[:, 1]
                       + 0.5 * self._ev(q, 0, 2) * d[:, 1] ** 2)
        return v.reshape(shp)

    def value_grad(self, s):
        """(value, d/ds1, d/ds2)."""
        shp = s.shape[:-1]
        s = s.reshape(-1, 2)
        p = np.clip(s, self.lo, self.hi)
        v = self._ev(p)
        gx, gy = self._ev(p, 1, 0), self._ev(p, 0, 1)
        out = np.flatnonzero(np.any(p != s, axis=1))
        if out.size:
            q, d = p[out], s[out] - p[out]
            dx, dy = d[:, 0], d[:, 1]
            Jx, Jy = gx[out], gy[out]
            Jxx, Jxy, Jyy = self._ev(q, 2, 0), self._ev(q, 1, 1), self._ev(q, 0, 2)
            v[out] += Jx * dx + Jy * dy + 0.5 * Jxx * dx ** 2 + Jxy * dx * dy + 0.5 * Jyy * dy ** 2
            outx, outy = dx != 0.0, dy != 0.0
            # along a face the foot point moves with the tangential coordinate
            Jxyy = np.where(outy & ~outx, self._ev(q, 1, 2), 0.0)
            Jxxy = np.where(outx & ~outy, self._ev(q, 2, 1), 0.0)
            gx[out] = np.where(outx, Jx + Jxx * dx + Jxy * dy, Jx + Jxy * dy + 0.5 * Jxyy * dy ** 2)
            gy[out] = np.where(outy, Jy + Jyy * dy + Jxy * dx, Jy + Jxy * dx + 0.5 * Jxxy * dx ** 2)
        return v.reshape(shp), gx.reshape(shp), gy.reshape(shp)


#: quadrature of the expectation: Gauss-Legendre points per lattice cell,
#: cells per noise standard deviation at least, truncation in standard deviations
QUAD_POINTS = 6
QUAD_CELLS_PER_STD = 1.0
QUAD_TRUNC = 8.0


def _lattice_rule(h, std, points, cells_per_std, trunc):
    """The composite Gauss-Legendre rule for E[f(s + w)], w ~ N(0, std^2), on
    the lattice of cells of width delta = h / r (r = ceil(cells_per_std h / std),
    so that a cell is at most std / cells_per_std wide and the grid points and
    hence every spline knot and the box ends are cell ends): cells m = -M..M-1
    with M delta >= trunc std, `points` Gauss-Legendre points per cell,
    weights delta w_q phi((m + t_q) delta), normalised to sum 1.
    Returns r, M, delta, t (points,), W (2M, points)."""
    r = max(1, int(math.ceil(cells_per_std * h / std - 1e-9)))
    delta = h / r
    M = int(math.ceil(trunc * std / delta - 1e-9))
    t, gw = np.polynomial.legendre.leggauss(points)
    t, gw = 0.5 * (t + 1.0), 0.5 * gw
    m = np.arange(-M, M)
    z = (m[:, None] + t[None, :]) * delta / std
    W = delta * gw[None, :] * np.exp(-0.5 * z * z) / (std * math.sqrt(2.0 * math.pi))
    return r, M, delta, t, W / W.sum()


def _lattice_pass(values_at, grid, h, std, quad):
    """One axis of the expectation: out[i, ...] = sum_{m,q} W[m,q]
    f(grid[i] + (m + t_q) delta, ...), f evaluated once on the whole fine
    lattice (values_at(positions (L, points)) -> (L, points, ...))."""
    points, cells_per_std, trunc = quad
    r, M, delta, t, W = _lattice_rule(h, std, points, cells_per_std, trunc)
    n = grid.size
    l = np.arange(-M, (n - 1) * r + M)
    F = values_at(grid[0] + (l[:, None] + t[None, :]) * delta)
    out = np.zeros((n,) + F.shape[2:])
    idx = np.arange(n) * r + M       # lattice index of grid[i]
    for mi in range(2 * M):           # fixed summation order
        for q in range(points):
            out += W[mi, q] * F[idx + mi - M, q]
    return out


def expectation_on_grid(J, xs, ys, std, quad):
    """E[J(s + w)] at every grid node s = (xs[i], ys[j]), w ~ N(0, diag(std^2)),
    in two one-dimensional passes (the noise is independent per axis):
    G(xs[i], ys[j]) = E[J(xs[i] + w1, ys[j])], then E(xs[i], ys[j]) =
    E[G(xs[i], ys[j] + w2)] with G's node values interpolated as J is (exact
    for a tensor-product interpolating spline: G(xs[i], .) is a spline in y with
    J's y-knots, which the interpolation of its node values reproduces). Each
    pass by the composite Gauss-Legendre rule of _lattice_rule: the
    integrand is a polynomial on every cell (the spline's pieces, the Taylor
    extension outside the box) times a Gaussian that is smooth on the cell."""
    h = (xs[1] - xs[0], ys[1] - ys[0])

    def along_x(P):                   # (L, q) -> (L, q, ny)
        pts = np.stack(np.broadcast_arrays(P[:, :, None], ys[None, None, :]), axis=-1)
        return J.value(pts)

    G = _lattice_pass(along_x, xs, h[0], std[0], quad)            # (nx, ny)
    Gf = GridFunction(xs, ys, G, J.k)

    def along_y(P):                   # (L, q) -> (L, q, nx)
        pts = np.stack(np.broadcast_arrays(xs[None, None, :], P[:, :, None]), axis=-1)
        return Gf.value(pts)

    return _lattice_pass(along_y, ys, h[1], std[1], quad).T        # (nx, ny)


class StageMin:
    """min_u V(u) = g(x, u) + E(Phi(x, u)) for a batch of states x (K, 2),
    E a GridFunction: a dense scan of u on [u_lo, u_hi] (n_scan points); the
    two best local minima of the scan are each refined by the Illinois
    (modified regula falsi) root of V'(u) = R (u - ur) + grad E(Phi) . dPhi/du
    on the bracket of their scan neighbours, and the better one is taken."""

    def __init__(self, plant, u_lo, u_hi, n_scan):
        self.plant = plant
        self.u = np.linspace(u_lo, u_hi, n_scan)

    def V(self, E, X, u):
        p = self.plant
        U = u[..., None]
        return p.g(X, U) + E.value(p.phi(X, U))

    def dV(self, E, X, u):
        p = self.plant
        U = u[..., None]
        s, _, B = p.phi_jac(X, U)
        _, gx, gy = E.value_grad(s)
        return (p.R[0, 0] * (u - p.ur[0]) + gx * B[..., 0, 0] + gy * B[..., 1, 0])

    def illinois(self, E, X, a, b, fa, fb, iters=100):
        """Root of dV in [a, b] with fa < 0 < fb (vectors), to rounding."""
        a, b, fa, fb = a.copy(), b.copy(), fa.copy(), fb.copy()
        c = 0.5 * (a + b)
        side = np.zeros(a.size, dtype=int)
        act = np.ones(a.size, dtype=bool)
        for _ in range(iters):
            i = np.flatnonzero(act)
            if i.size == 0:
                break
            ci = (a[i] * fb[i] - b[i] * fa[i]) / (fb[i] - fa[i])
            ci = np.where(np.isfinite(ci) & (ci > a[i]) & (ci < b[i]), ci, 0.5 * (a[i] + b[i]))
            fc = self.dV(E, X[i], ci)
            done = (fc == 0.0) | (ci <= a[i]) | (ci >= b[i]) \
                | (b[i] - a[i] <= 4e-16 * np.maximum(np.abs(a[i]), np.abs(b[i])) + 1e-300)
            c[i] = ci
            neg = fc < 0.0
            # Illinois: halve the retained end's value when the same end moves twice
            ia, ib = i[neg], i[~neg]
            fb[ia] = np.where(side[ia] == -1, 0.5 * fb[ia], fb[ia])
            a[ia], fa[ia], side[ia] = ci[neg], fc[neg], -1
            fa[ib] = np.where(side[ib] == 1, 0.5 * fa[ib], fa[ib])
            b[ib], fb[ib], side[ib] = ci[~neg], fc[~neg], 1
            # stop when the bracket no longer shrinks
            w = b[i] - a[i]
            done |= w <= 2e-16 * np.maximum(np.abs(a[i]), np.abs(b[i])) + 1e-300
            act[i[done]] = False
        return c

    def __call__(self, E, X):
        """u* (K,), V* (K,), u_border (K,) bool, bracket_fail (K,) bool, gap (K,):
        the relative gap between the best and the second best refined local
        minimum (inf if the scan has one)."""
        K, us, n = X.shape[0], self.u, self.u.size
        Vs = self.V(E, np.repeat(X[:, None, :], n, axis=1), np.broadcast_to(us, (K, n)))
        # local minima of the scan (ends included), best two by scan value
        left = np.concatenate([np.full((K, 1), np.inf), Vs[:, :-1]], axis=1)
        right = np.concatenate([Vs[:, 1:], np.full((K, 1), np.inf)], axis=1)
        is_min = (Vs <= left) & (Vs < right)
        masked = np.where(is_min, Vs, np.inf)
        order = np.argsort(masked, axis=1, kind="stable")[:, :2]
        rows = np.arange(K)
        results = []
        for j in range(2):
            i = order[:, j]
            valid = np.isfinite(masked[rows, i])
            border = (i == 0) | (i == n - 1)
            u_opt = us[i].copy()
            V_opt = np.where(valid, Vs[rows, i], np.inf)
            fail = np.zeros(K, dtype=bool)
            inner = np.flatnonzero(valid & ~border)
            if inner.size:
                a, b = us[i[inner] - 1], us[i[inner] + 1]
                Xi = X[inner]
                fa, fb = self.dV(E, Xi, a), self.dV(E, Xi, b)
                ok = (fa < 0.0) & (fb > 0.0)
                fail[inner[~ok]] = True
                if np.any(ok):
                    k = inner[ok]
                    uk = self.illinois(E, Xi[ok], a[ok], b[ok], fa[ok], fb[ok])
                    u_opt[k] = uk
                    V_opt[k] = self.V(E, X[k], uk)
            results.append((u_opt, V_opt, border & valid, fail & valid))
        (u1, V1, b1, f1), (u2, V2, b2, f2) = results
        second_better = V2 < V1
        u = np.where(second_better, u2, u1)
        Vb = np.where(second_better, V2, V1)
        Vo = np.where(second_better, V1, V2)
        border = np.where(second_better, b2, b1)
        fail = np.where(second_better, f2, f1)
        gap = np.where(np.isfinite(Vo), (Vo - Vb) / np.maximum(1.0, np.abs(Vb)), np.inf)
        return u, Vb, border, fail, gap


class DP:
    """Backward DP J_N = gN, J_k(x) = min_u g(x, u) + E_{k+1}(Phi(x, u)),
    E_{k+1}(s) = E[J_{k+1}(s + w)], on the grid `cfg` (box, points per axis,
    spline degree, quadrature, u scan); J_k and E_k as GridFunctions. Keeps E_1,
    the only one the receding-horizon policy needs. With noise_free, E = J
    (w = 0) and every stage's J_k is kept, for `plan` (a start for init)."""

    def __init__(self, plant, cfg, noise_free=False):
        self.plant, self.cfg = plant, cfg
        (x_lo, x_hi), (y_lo, y_hi) = cfg["box"]
        nx, ny = cfg["points"]
        self.xs, self.ys = np.linspace(x_lo, x_hi, nx), np.linspace(y_lo, y_hi, ny)
        X, Y = np.meshgrid(self.xs, self.ys, indexing="ij")
        nodes = np.stack([X.ravel(), Y.ravel()], axis=1)
        self.stage_min = StageMin(plant, cfg["u_range"][0], cfg["u_range"][1], cfg["u_scan"])
        k = cfg["spline_k"]

        def expect(J):
            if noise_free:
                return J
            return GridFunction(self.xs, self.ys,
                                expectation_on_grid(J, self.xs, self.ys, plant.std, cfg["quad"]), k)

        J = GridFunction(self.xs, self.ys, plant.gN(nodes).reshape(nx, ny), k)
        self.stages = [J]
        self.build = {"states": 0, "u_border": 0, "successor_outside": 0, "bracket_fail": 0,
                      "u_min": math.inf, "u_max": -math.inf, "min_gap": math.inf}
        for _stage in range(plant.N - 1, 0, -1):
            E = expect(J)
            u, V, border, fail, gap = self.stage_min(E, nodes)
            s = plant.phi(nodes, u[:, None])
            b = self.build
            b["states"] += nodes.shape[0]
            b["u_border"] += int(border.sum())
            b["successor_outside"] += int(np.sum(np.any((s < E.lo) | (s > E.hi), axis=1)))
            b["bracket_fail"] += int(fail.sum())
            b["u_min"] = min(b["u_min"], float(u.min()))
            b["u_max"] = max(b["u_max"], float(u.max()))
            b["min_gap"] = min(b["min_gap"], float(gap.min()))
            J = GridFunction(self.xs, self.ys, V.reshape(nx, ny), k)
            if noise_free:
                self.stages.insert(0, J)
        self.E1 = expect(J)

    def plan(self, x0):
        """Noise-free only: the open-loop plan of the DP's time-varying policy
        u_k(x) = argmin g(x, u) + J_{k+1}(Phi(x, u)) from x0."""
        x = np.array([x0], dtype=float)
        U = []
        for k in range(self.plant.N):
            u = self.stage_min(self.stages[k], x)[0]
            U.append(u.copy())
            x = self.plant.phi(x, u[:, None])
        return np.array(U)

    def policy(self, X):
        """u(x), J_0(x), on the u border, bracket failures, gap, successor outside box."""
        u, V, border, fail, gap = self.stage_min(self.E1, X)
        s = self.plant.phi(X, u[:, None])
        outside = np.any((s < self.E1.lo) | (s > self.E1.hi), axis=1)
        return u, V, border, fail, gap, outside


def closed_loops(plant, dp, noise):
    """All runs at once: noise (n_x0, M, T, n); x_{k+1} = Phi(x_k, u(x_k)) + w_k.
    Returns costs (n_x0, M) and diagnostics."""
    n_x0, M, T, n = noise.shape
    X = np.repeat(np.array(plant.x0s, dtype=float)[:, None, :], M, axis=1).reshape(-1, n)
    C = np.zeros(X.shape[0])
    lo, hi = dp.E1.lo, dp.E1.hi
    diag = {"u_border": 0, "bracket_fail": 0, "successor_outside": 0, "state_outside": 0,
            "min_gap": math.inf, "state_min": X.min(axis=0), "state_max": X.max(axis=0),
            "u_min": math.inf, "u_max": -math.inf}
    W = noise.reshape(-1, T, n)
    for k in range(T):
        u, _, border, fail, gap, outside = dp.policy(X)
        diag["u_border"] += int(border.sum())
        diag["bracket_fail"] += int(fail.sum())
        diag["successor_outside"] += int(outside.sum())
        diag["min_gap"] = min(diag["min_gap"], float(gap.min()))
        diag["u_min"] = min(diag["u_min"], float(u.min()))
        diag["u_max"] = max(diag["u_max"], float(u.max()))
        C += plant.g(X, u[:, None])
        X = plant.phi(X, u[:, None]) + W[:, k, :]
        diag["state_outside"] += int(np.sum(np.any((X < lo) | (X > hi), axis=1)))
        diag["state_min"] = np.minimum(diag["state_min"], X.min(axis=0))
        diag["state_max"] = np.maximum(diag["state_max"], X.max(axis=0))
    C += plant.gN(X)
    # distance of the visited states to the box border, in noise standard deviations
    diag["border_distance_in_std"] = float(np.min(np.concatenate([
        (diag["state_min"] - lo) / plant.std, (hi - diag["state_max"]) / plant.std])))
    diag["state_min"] = diag["state_min"].tolist()
    diag["state_max"] = diag["state_max"].tolist()
    return C.reshape(n_x0, M), diag


# ---------------------------------------------------------------------------
# generate
# ---------------------------------------------------------------------------

PI = math.pi
#: opt's grids: the box, points per axis (`points` the stored results,
#: `coarse` the halved grid of the accuracy check, `enlarged` the coarse
#: spacing on the box enlarged 1.5 times about its centre), the spline degree
#: in each variable, the quadrature (QUAD_POINTS, QUAD_CELLS_PER_STD,
#: QUAD_TRUNC), the u scan.
OPT_CFG = {
    "reactor": dict(box=((0.12, 0.8), (-0.04, 0.22)), points=(41, 41), coarse=(21, 21),
                    enlarged=(31, 31), u_range=(-20.0, 60.0), u_scan=41),
    "pendulum": dict(box=((PI - 2.0, PI + 2.0), (-4.0, 4.0)), points=(61, 61), coarse=(31, 31),
                     enlarged=(46, 46), u_range=(-60.0, 60.0), u_scan=41),
    "sine-chain": dict(box=((-2.5, 2.5), (-2.5, 2.5)), points=(161, 161), coarse=(81, 81),
                       enlarged=(121, 121), u_range=(-2.5, 2.5), u_scan=101),
}
SPLINE_K = 5
ENLARGE = 1.5
RUNS = 30
#: plants whose init also starts from the plan of a noise-free DP (on the coarse grid)
INIT_DP_START = ("sine-chain",)
INIT_DP_K = 3


def opt_cfg(name, which="points"):
    c = OPT_CFG[name]
    box = c["box"]
    if which == "enlarged":
        box = tuple((0.5 * (a + b) - 0.5 * ENLARGE * (b - a),
                     0.5 * (a + b) + 0.5 * ENLARGE * (b - a)) for a, b in box)
    return dict(box=box, points=c[which], spline_k=SPLINE_K,
                quad=(QUAD_POINTS, QUAD_CELLS_PER_STD, QUAD_TRUNC),
                u_range=c["u_range"], u_scan=c["u_scan"])


def _finite(v):
    """inf (no second local minimum) -> None for JSON."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


def _write_json(path, doc):
    """Atomically, one list entry per line (as mpc_ref.py writes its files)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write("{\n")
        items = list(doc.items())
        for i, (k, v) in enumerate(items):
            sep = "," if i + 1 < len(items) else ""
            if isinstance(v, list) and v and isinstance(v[0], (list, dict)):
                f.write(f"  {json.dumps(k)}: [\n")
                for j, e in enumerate(v):
                    esep = "," if j + 1 < len(v) else ""
                    f.write(f"    {json.dumps(e, allow_nan=False)}{esep}\n")
                f.write(f"  ]{sep}\n")
            else:
                f.write(f"  {json.dumps(k)}: {json.dumps(v, allow_nan=False)}{sep}\n")
        f.write("}\n")
    os.replace(tmp, path)


def plant_doc(plant):
    return {"plant": plant.name, "settings": plant.settings, "n": plant.n, "m": plant.m,
            "Q": plant.Q.tolist(), "R": plant.R.tolist(), "P": plant.P.tolist(),
            "xr": plant.xr.tolist(), "ur": plant.ur.tolist(), "N": plant.N, "T": plant.T,
            "noise_std": plant.std.tolist()}


def symmetry_of(plant):
    """The map (x, u) -> (S x, -u) of the problem, if it has one (a check of the results)."""
    if plant.name == "pendulum":
        return lambda x: [2.0 * PI - x[0], -x[1]]
    if plant.name == "sine-chain":
        return lambda x: [-x[0], -x[1]]
    return None


def run_opt(plant, which, noise, log):
    t = time.time()
    cfg = opt_cfg(plant.name, which)
    dp = DP(plant, cfg)
    u0, J0, border0, fail0, gap0, out0 = dp.policy(np.array(plant.x0s, dtype=float))
    C, diag = closed_loops(plant, dp, noise)
    log(f"  opt {plant.name} {which} grid {cfg['points'][0]}x{cfg['points'][1]}: "
        f"{time.time() - t:.1f} s; build {dp.build}; closed loops: u border {diag['u_border']}, "
        f"successor outside {diag['successor_outside']}, state outside {diag['state_outside']}, "
        f"border distance {diag['border_distance_in_std']:.1f} std")
    x0diag = {"u_border": int(border0.sum()), "bracket_fail": int(fail0.sum()),
              "successor_outside": int(out0.sum()), "min_gap": float(gap0.min())}
    return {"cfg": cfg, "dp": dp, "u0": u0, "J0": J0, "C": C, "diag": diag, "x0diag": x0diag}


def change(a, b):
    """Accuracy figures of result b against the stored result a."""
    dJ = b["J0"] - a["J0"]
    du = b["u0"] - a["u0"]
    dm = b["C"].mean(axis=1) - a["C"].mean(axis=1)
    dC = b["C"] - a["C"]
    return {"points": list(b["cfg"]["points"]), "box": [list(v) for v in b["cfg"]["box"]],
            "max_abs_change_J0": float(np.max(np.abs(dJ))),
            "max_rel_change_J0": float(np.max(np.abs(dJ) / np.abs(a["J0"]).clip(1e-300))),
            "max_abs_change_u0": float(np.max(np.abs(du))),
            "max_abs_change_mean_cost": float(np.max(np.abs(dm))),
            "max_rel_change_mean_cost": float(np.max(np.abs(dm) / np.abs(a["C"].mean(axis=1)))),
            "max_abs_change_run_cost": float(np.max(np.abs(dC))),
            "change_J0": dJ.tolist(), "change_u0": du.tolist(), "change_mean_cost": dm.tolist()}


def opt_reference(plant, log):
    n_x0 = len(plant.x0s)
    rng = np.random.default_rng(plant.seed)
    noise = rng.standard_normal((n_x0, RUNS, plant.T, plant.n)) * plant.std
    main = run_opt(plant, "points", noise, log)
    coarse = run_opt(plant, "coarse", noise, log)
    enlarged = run_opt(plant, "enlarged", noise, log)
    C = main["C"]
    acc = {"grid_halving": change(main, coarse), "box_enlargement_at_coarse_spacing":
           dict(change(coarse, enlarged), note="the enlarged box against the coarse grid "
                "(same spacing): the effect of the box's truncation")}
    sym = symmetry_of(plant)
    if sym is not None:
        idx = {tuple(np.round(x, 12)): i for i, x in enumerate(plant.x0s)}
        pairs = [(i, idx[tuple(np.round(sym(x), 12))]) for i, x in enumerate(plant.x0s)]
        acc["symmetry"] = {
            "note": "J0(S x0) - J0(x0) and u0(S x0) + u0(x0) over the mirrored x0 pairs",
            "max_abs_J0_asymmetry": float(max(abs(main["J0"][i] - main["J0"][j])
                                              for i, j in pairs)),
            "max_abs_u0_asymmetry": float(max(abs(main["u0"][i] + main["u0"][j])
                                              for i, j in pairs))}
    cfg = main["cfg"]
    doc = {"generated_by": "tests/reference/vector_ref.py generate",
           "versions": {"numpy": np.__version__, "scipy": scipy.__version__}}
    doc.update(plant_doc(plant))
    doc.update({
        "controller": "opt",
        "grid": {"box": [list(v) for v in cfg["box"]], "points": list(cfg["points"]),
                 "spline_degree": cfg["spline_k"],
                 "quadrature": {"gauss_legendre_points_per_cell": cfg["quad"][0],
                                "cells_per_std_at_least": cfg["quad"][1],
                                "truncation_in_std": cfg["quad"][2]},
                 "u_range": list(cfg["u_range"]), "u_scan_points": cfg["u_scan"]},
        "accuracy": acc,
        "build": main["dp"].build,
        "at_x0": main["x0diag"],
        "closed_loop_checks": main["diag"],
        "seed": plant.seed,
        "runs_per_x0": RUNS,
        "noise_layout": "noise[x0][run][k][i] = w_k, component i, of that run: "
                        "numpy.random.default_rng(seed).standard_normal("
                        "(len(x0), runs_per_x0, T, n)) * noise_std",
        "x0": plant.x0s,
        "u0": main["u0"].tolist(),
        "J0": main["J0"].tolist(),
        "mean_cost": C.mean(axis=1).tolist(),
        "stderr_cost": (C.std(axis=1, ddof=1) / math.sqrt(RUNS)).tolist(),
        "cost": C.tolist(),
        "cost_change_on_grid_halving": (coarse["C"] - C).tolist(),
        "noise": noise.tolist(),
    })
    return _finite(doc)


def init_doc(plant, log):
    extra = []
    if plant.name in INIT_DP_START:
        t = time.time()
        dp0 = DP(plant, dict(opt_cfg(plant.name, "coarse"), spline_k=INIT_DP_K), noise_free=True)
        extra.append(("noise-free DP", [dp0.plan(x0) for x0 in plant.x0s]))
        log(f"  init {plant.name}: noise-free DP on the coarse grid for a start, "
            f"{time.time() - t:.1f} s")
    results = init_reference(plant, log, extra)
    doc = {"generated_by": "tests/reference/vector_ref.py generate",
           "versions": {"numpy": np.__version__, "scipy": scipy.__version__}}
    doc.update(plant_doc(plant))
    doc.update({
        "controller": "init",
        "method": "U: scipy trust-exact from U_lq (exact adjoint gradient, complex-step "
                  "Hessian), Newton-polished; minima: Newton with an eigenvalue-modified "
                  "Hessian and Armijo backtracking from every start",
        "starts": {"lq (trust-exact)": "U_lq, by scipy trust-exact",
                   "lq, u=ur, u=0": "by newton_batch",
                   "lq+perturbation1,2": f"U_lq + {INIT_PERTURB[plant.name]} N(0, I)",
                   "random1..": f"ur + {INIT_PERTURB[plant.name]} N(0, I), "
                                f"{INIT_RANDOM[plant.name]} of them",
                   "rng": f"numpy.random.default_rng({plant.seed + 7}), drawn in x0 order",
                   "noise-free DP": "the plan of a noise-free DP on opt's grid, "
                                    "J_k bilinear (a spline would ring at J_k's kinks)"
                   if plant.name in INIT_DP_START else "not used"},
        "same_minimum_tolerance": SAME_U,
        "results": results,
    })
    return _finite(doc)


def generate(out_dir, plants):
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.time()

    def log(msg):
        print(f"[{time.time() - t0:6.1f} s] {msg}", flush=True)

    for name in plants:
        plant = PLANTS[name]()
        doc = init_doc(plant, log)
        _write_json(os.path.join(out_dir, f"vector-init-{name}.json"), doc)
        doc = opt_reference(plant, log)
        _write_json(os.path.join(out_dir, f"vector-opt-{name}.json"), doc)
        a = doc["accuracy"]["grid_halving"]
        log(f"{name}: written; grid halving: J0 {a['max_abs_change_J0']:.2e}, "
            f"u0 {a['max_abs_change_u0']:.2e}, mean cost {a['max_abs_change_mean_cost']:.2e}")
    log("done")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="write the stored reference outputs")
    here = os.path.dirname(os.path.abspath(__file__))
    g.add_argument("--out", default=os.path.join(here, "data"))
    g.add_argument("--plants", default=",".join(PLANTS),
                   help="comma-separated subset of " + ", ".join(PLANTS))
    args = ap.parse_args(argv)
    plants = [p for p in args.plants.split(",") if p]
    for p in plants:
        if p not in PLANTS:
            raise SystemExit(f"unknown plant {p!r}; one of {', '.join(PLANTS)}")
    generate(args.out, plants)


if __name__ == "__main__":
    main()
