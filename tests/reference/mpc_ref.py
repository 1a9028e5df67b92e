#!/usr/bin/env python3
"""Independent Python reference implementation of the mpclab controllers.

Written from the thesis' algorithm descriptions
("An Online-Computation Approach to Optimal Finite-Horizon State-Feedback
Control of Nonlinear Stochastic Systems", 2006; Algorithms 2, 3, 4, 7, 8,
Appendix C, D, F), NOT from the Rust sources.  Where the thesis has a
numerically "slow but literal" way of doing something this file deliberately
does it that way, so that it is an independent check of the fast Rust code:

* init: Jacobian by forward finite differences, linear solve by QR
  (numpy.linalg.qr + scipy.linalg.solve_triangular), as Algorithm 7;
* spline: E_j by adaptive quadrature (scipy.integrate.quad, QAGP with the
  spline knots as break points), as the thesis' quad.m, instead of the closed
  form; the V-spline minimum by a dense scan + bracketed root of V' instead of
  the per-piece quadratic formula;
* dp11 / dp202 / static: plain discrete DP with Gaussian cell masses from
  scipy.stats.norm.cdf / sf;
* opt: value iteration on a fine grid with piecewise-linear J_k, the
  expectation by trapezoidal convolution and a grid scan + parabola for the
  minimum, instead of splines, the erf closed form and exact piecewise minima.

Usage (control and run: one JSON document on stdout):

  mpc_ref.py control (--plant P | --f0 EXPR) --sigma S --controller C
                     --x X1,X2,... [--a 2] [--c 0] [--horizon 5]
  mpc_ref.py run (--plant P | --f0 EXPR) --sigma S --controller C --x0 X
                 --noise w0,...,w_{T-1} [--a] [--c] [--horizon]
  mpc_ref.py generate [--cases tests/reference/cases.json]
                      [--out tests/reference/data] [--jobs NCPU]

Plants: sine (f0 = sin(3 pi x / 4)), shifted-sine (f0 = sqrt 2 sin(x + pi/4)
+ x/2 - 1), or --f0 EXPR, a plant given by an expression in x (its name is
then `custom`): numbers, x, pi, e, + - * / ^ (right-associative, binds
tighter than unary minus: -x^2 = -(x^2)), unary minus, parentheses and sin
cos tan exp ln log (= ln) sqrt tanh sinh cosh atan asin acos abs; parsed
and differentiated with sympy (parse_f0).  cases.json gives such plants as
"f0": EXPR with a "plant" name as a label.

Controllers: init, spline, spline-ut, spline-ut-scaled, dp11, dp202, static, opt;
on a plant by expression not static and not the spline family.

Conventions: f(x,u) = f0(x) + u, g = 1/2((x-c)^2 + a u^2),
gN = 1/2 (x-c)^2, w ~ N(0, sigma^2).

Readings taken where the thesis leaves room (also noted at the code):
* init: gamma_i = i/100 exactly; ||.|| is the 2-norm; a Newton step "fails"
  after 20 iterations without ||F|| < 1e-8, on a non-finite iterate or a
  singular R.  `fallbacks` = halvings + global_fallbacks (both are also given
  separately): `halvings` counts failed steps that were split in two,
  `global_fallbacks` continuations abandoned for the global minimiser.
* value (4.6): the Hessian recursion uses (3.24) with H_uu = a inside the
  inverse (the printed (3.21) drops it).
* G_k^init: on an exact distance tie the first (lowest) index of P_k is the
  one replaced.  E_j integrates over [min G_{k+1}^ext, max G_{k+1}^ext] (read
  so here; the thesis' F.2.3 writes G_k^ext).
* dp11: ties -> first minimum (smallest u).  dp202: candidate successors are
  the stage-(k+1) points inside [min, max] of G_{k+1}^init INCLUSIVE with a
  1e-9-spacing tolerance (at stage 1 two points lie exactly on the bounds);
  ties -> smallest |u|, then smallest u (exact comparisons).  static: cells
  bounded by midpoints, outer cells to +-inf; nearest point by
  floor((v - x_min)/d + 1/2) clamped; ties -> first minimum (MATLAB's min).
* Discrete controllers also report `margin` (relative gap to the best other
  control) and `near_ties` (all controls within 1e-9 relative of the
  minimum); the spline family reports `local_minima` of the final V-spline.
* opt reports `clamped` (the minimiser at the measured state on the border
  of the successor range) and `clamped_in_build` (the same over all grid
  states of stages 1..N-1).
* Plants by expression: numbers are exact rationals for sympy (0.9 -> 9/10,
  evaluated as the double nearest 0.9); ln = log = the natural logarithm;
  abs' = sign, abs'' = 0 (the Dirac term dropped).  The ranges that the
  thesis plants get from hand-derived bounds come from f0 itself, its range
  over an interval by 20001 samples:
  - opt's grid is I +- 10 sigma with I an interval holding c +- (1 + 2 sigma)
    and the case's measured states, into which f0 maps the whole grid
    with 1 + 2 sigma to spare (invariant_interval; an unbounded or
    expanding f0 is refused).  So on such a plant opt's grid, and its
    results at the 1e-6 level, depend on the x0 values a case lists;
  - the DP grid of init's global minimiser is the thesis plants' hull,
    enlarged N times by f0's range +- 1 (reach_hull).
"""

import argparse
import bisect
import json
import math
import os
import re
import sys
import warnings

import numpy as np
import scipy
from scipy import integrate, optimize, stats
from scipy.interpolate import CubicSpline
from scipy.linalg import solve_triangular

# ---------------------------------------------------------------------------
# Plants and cost
# ---------------------------------------------------------------------------

Q_SINE = 3.0 * math.pi / 4.0
SQRT2 = math.sqrt(2.0)


class Plant:
    """f0 and its first two derivatives; works on floats and numpy arrays.

    Either one of the thesis' plants by name (`sine`, `shifted-sine`, hand
    coded below) or, with `f0` given, a plant by expression (see parse_f0);
    `name` is then only a label (`custom` on the command line)."""

    def __init__(self, name, f0=None):
        self.name = name
        self.expr = None
        if f0 is None:
            if name not in ("sine", "shifted-sine"):
                raise SystemExit(f"unknown plant {name!r} (sine, shifted-sine, or give --f0 EXPR)")
            return
        self.expr = str(f0)
        self.sym, self._vec, self._sca = parse_f0(self.expr)

    @property
    def custom(self):
        return self.expr is not None

    def _vec_eval(self, i, x):
        # the numpy version, also the slow path of the scalar one: float arrays
        # so that x^(3/2) at x < 0 is nan (not complex), 1/0 is inf (no raise)
        xa = np.asarray(x, dtype=float)
        with np.errstate(all="ignore"):
            r = np.asarray(self._vec[i](xa), dtype=float)
        if r.shape != xa.shape:  # a constant derivative comes back as a scalar
            r = np.full(xa.shape, r, dtype=float)
        return r[()] if r.ndim == 0 else r

    def _sca_eval(self, i, x):
        x = float(x)
        try:
            r = self._sca[i](x)
        except (ValueError, OverflowError, ZeroDivisionError):
            r = None  # math raises where numpy returns nan / inf
        if type(r) is not float:  # also complex from a float ** fraction
            r = float(self._vec_eval(i, x))
        return r

    def f0(self, x):
        if self.expr is not None:
            return self._vec_eval(0, x)
        if self.name == "sine":
            return np.sin(Q_SINE * x)
        return SQRT2 * np.sin(x + math.pi / 4.0) + x / 2.0 - 1.0

    def df0(self, x):
        if self.expr is not None:
            return self._vec_eval(1, x)
        if self.name == "sine":
            return Q_SINE * np.cos(Q_SINE * x)
        return SQRT2 * np.cos(x + math.pi / 4.0) + 0.5

    def d2f0(self, x):
        if self.expr is not None:
            return self._vec_eval(2, x)
        if self.name == "sine":
            return -Q_SINE * Q_SINE * np.sin(Q_SINE * x)
        return -SQRT2 * np.sin(x + math.pi / 4.0)

    # scalar fast paths (math instead of numpy) for the Newton loop
    def f0_s(self, x):
        if self.expr is not None:
            return self._sca_eval(0, x)
        if self.name == "sine":
            return math.sin(Q_SINE * x)
        return SQRT2 * math.sin(x + math.pi / 4.0) + x / 2.0 - 1.0

    def df0_s(self, x):
        if self.expr is not None:
            return self._sca_eval(1, x)
        if self.name == "sine":
            return Q_SINE * math.cos(Q_SINE * x)
        return SQRT2 * math.cos(x + math.pi / 4.0) + 0.5


# The expression language of user-defined plants: numbers (decimal, optional
# exponent), x, pi, e, + - * / ^, unary minus, parentheses and the unary
# functions below.  ^ is right-associative and binds tighter than unary minus
# (-x^2 = -(x^2), 2^-x = 2^(-x)): exactly Python's **, so after checking every
# token the text is evaluated as Python with sympy objects bound to the names.
F0_FUNCTIONS = ("sin", "cos", "tan", "exp", "ln", "log", "sqrt", "tanh", "sinh",
                "cosh", "atan", "asin", "acos", "abs")
_F0_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?)"
                       r"|([A-Za-z_][A-Za-z0-9_]*)|(\^|[-+*/()])|(\S))")


def parse_f0(text):
    """f0 given as text -> (sympy expression, [f0, f0', f0''] vectorised with
    numpy, [f0, f0', f0''] on floats with math).

    Numbers become exact rationals (0.9 -> 9/10), so the derivatives are
    exact; the printed code evaluates 9/10 as the double nearest 0.9.  ln and
    log are the natural logarithm, abs is |.| with |.|' = sign and |.|'' = 0
    (the Dirac term dropped: f0'' is used away from kinks only).  Anything
    outside the language (other names, commas, **, unary plus, implicit
    products such as 2x) is rejected, as is an expression that is not real
    and finite as written (1/0, sqrt(-1))."""
    try:
        import sympy as sp
    except ImportError:
        raise SystemExit("plants by expression need sympy (tests/reference/requirements.txt)")
    X = sp.Symbol("x", real=True)
    names = {"x": X, "pi": sp.pi, "e": sp.E, "sin": sp.sin, "cos": sp.cos,
             "tan": sp.tan, "exp": sp.exp, "ln": sp.log, "log": sp.log,
             "sqrt": sp.sqrt, "tanh": sp.tanh, "sinh": sp.sinh, "cosh": sp.cosh,
             "atan": sp.atan, "asin": sp.asin, "acos": sp.acos, "abs": sp.Abs}

    def bad(why):
        return SystemExit(f"f0 {text!r}: {why}")

    code, pos, prev = [], 0, None
    while pos < len(text):
        m = _F0_TOKEN.match(text, pos)
        if m is None:  # only trailing blanks are left
            break
        pos = m.end()
        num, ident, op, other = m.groups()
        if other is not None:
            raise bad(f"unexpected character {other!r}")
        nxt = _F0_TOKEN.match(text, pos)
        nxt_tok = nxt.group(3) if nxt else None
        if num is not None:
            key = f"_n{len(names)}"
            names[key] = sp.Rational(num)
            code.append(key)
        elif ident is not None:
            if ident not in names or ident.startswith("_"):
                raise bad(f"unknown name {ident!r} (x, pi, e, {', '.join(F0_FUNCTIONS)})")
            if (ident in F0_FUNCTIONS) != (nxt_tok == "("):
                raise bad(f"{ident!r} " + ("needs an argument in parentheses"
                                           if ident in F0_FUNCTIONS else "is not a function"))
            code.append(ident)
        else:
            if op == "+" and prev in (None, "(", "+", "-", "*", "/", "^"):
                raise bad("unary plus is not part of the language")
            if op == "*" and prev == "*":
                raise bad("** is not an operator (powers are ^)")
            code.append("**" if op == "^" else op)
        prev = op if op is not None else "operand"
    if not code:
        raise bad("empty expression")
    try:
        expr = eval(" ".join(code), {"__builtins__": {}}, names)  # tokens checked above
        expr = sp.sympify(expr)
    except Exception as err:  # SyntaxError, TypeError from sympy, ...
        raise bad(f"not an expression ({type(err).__name__}: {err})")
    if not isinstance(expr, sp.Expr) or expr.free_symbols - {X}:
        raise bad("not an expression in x")
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan, sp.I):
        raise bad(f"not real and finite ({expr})")
    derivs = [expr]
    for _ in range(2):
        d = sp.diff(derivs[-1], X).replace(sp.DiracDelta, lambda *a: sp.S.Zero)
        if d.has(sp.Derivative):
            raise bad(f"no closed-form derivative ({d})")
        derivs.append(d)
    vec = [sp.lambdify(X, d, modules="numpy") for d in derivs]
    sca = [sp.lambdify(X, d, modules="math") for d in derivs]
    return expr, vec, sca


class Problem:
    def __init__(self, plant, sigma, a=2.0, c=0.0, horizon=5, f0=None):
        self.plant = Plant(plant, f0)
        self.sigma = float(sigma)
        self.a = float(a)
        self.c = float(c)
        self.N = int(horizon)
        if self.N < 1:
            raise SystemExit("horizon must be >= 1")
        if not self.sigma > 0.0:
            raise SystemExit("sigma must be > 0")

    def g(self, x, u):
        return 0.5 * ((x - self.c) ** 2 + self.a * u ** 2)

    def gN(self, x):
        return 0.5 * (x - self.c) ** 2

    def f(self, x, u):
        return self.plant.f0(x) + u


# ---------------------------------------------------------------------------
# State ranges for plants by expression (the thesis plants keep their own
# hand-derived ranges at the controllers)
# ---------------------------------------------------------------------------

RANGE_SAMPLES = 20001   # f0's range over an interval: extremes of this many samples
RANGE_MAX_STEPS = 50
RANGE_MAX_WIDTH = 1e6


def f0_range(plant, lo, hi):
    """(min, max) of f0 over [lo, hi], by dense sampling (a narrow spike
    between two samples can be missed; the margins of the callers absorb
    the sampling error of a smooth f0)."""
    v = plant.f0(np.linspace(lo, hi, RANGE_SAMPLES))
    if not np.all(np.isfinite(v)):
        raise SystemExit(f"f0 {plant.expr!r} is not finite everywhere on [{lo:g}, {hi:g}]")
    return float(v.min()), float(v.max())


def invariant_interval(plant, lo, hi, reach, margin, what):
    """An interval I containing [lo, hi] with
        f0(I widened by `reach`) widened by `margin`  inside  I,
    i.e. every state within `reach` of I drifts into I, `margin` inside.

    Search: T = f0-range(I +- reach) +- margin; if T lies in I, I is the
    answer; otherwise each side of I that T passes moves out to T's bound,
    the 1st, 2nd, 3rd, ... move of a side overshooting T's bound by 0, 1, 2,
    4, ... times the shortfall (the distance by which T passes I).
    The first move is thus the plain step I <- hull(I, T), which is all a
    saturating f0 (tanh, a bump) needs.  The plain iteration alone would
    only creep towards the fixed point of a contraction: for f0 = 0.9 x the
    shortfall shrinks by 0.9 per step and is never zero; the doubling
    overshoot passes the fixed point after a few steps, at the price of an
    interval a few per cent wider than the least one.  An expanding f0
    (2 x, exp(x)) has no such interval: its I runs away and the search
    stops with SystemExit after RANGE_MAX_STEPS steps, beyond a width of
    RANGE_MAX_WIDTH or where f0 is not finite."""
    over_lo = over_hi = 0.0
    for _ in range(RANGE_MAX_STEPS):
        flo, fhi = f0_range(plant, lo - reach, hi + reach)
        tlo, thi = flo - margin, fhi + margin
        if tlo >= lo and thi <= hi:
            return lo, hi
        if tlo < lo:
            lo = tlo - over_lo * (lo - tlo)
            over_lo = max(1.0, 2.0 * over_lo)
        if thi > hi:
            hi = thi + over_hi * (thi - hi)
            over_hi = max(1.0, 2.0 * over_hi)
        if not hi - lo <= RANGE_MAX_WIDTH:
            break
    raise SystemExit(
        f"{what}: f0 {plant.expr!r} maps no interval of width <= {RANGE_MAX_WIDTH:g} "
        f"into itself within {RANGE_MAX_STEPS} enlargements (reach {reach:g}, margin "
        f"{margin:g}); an unbounded or expanding f0 has no finite state range")


def reach_hull(plant, lo, hi, steps, margin):
    """[lo, hi] enlarged `steps` times by H <- hull(H, f0-range(H) +- margin).
    A path that starts in [lo, hi] and whose every successor lies in the hull
    of the current H and the drift f0(x), up to `margin`, stays inside for
    `steps` steps."""
    for _ in range(steps):
        flo, fhi = f0_range(plant, lo, hi)
        lo, hi = min(lo, flo - margin), max(hi, fhi + margin)
    return lo, hi


# ---------------------------------------------------------------------------
# init: minimum principle + continuation (Algorithms 2, 3, 7; Appendix C, F.1)
# ---------------------------------------------------------------------------

NEWTON_TOL = 1e-8   # Algorithm 7, tolF
NEWTON_MAXIT = 20   # Algorithm 7, MaxIt
GAMMA_STEPS = 100   # gamma = 0.01, 0.02, ..., 1 (F.1.1, stepsize = 0.01)
MAX_HALVINGS = 8    # safeguard beyond Algorithm 2: halve a failed step up to 8 times
SQRT_EPS = math.sqrt(np.finfo(float).eps)


class InitStats:
    def __init__(self):
        self.halvings = 0          # failed gamma steps that were split in two
        self.global_fallbacks = 0  # continuation abandoned -> global minimiser
        self.residual_evals = 0
        self.newton_iterations = 0


def lq_solution(prob, x0):
    """Exact solution at gamma = 0 (Appendix C): x_{k+1} = x_k + u_k is linear,
    and with z = x - c the cost 1/2(z^2 + a u^2), terminal 1/2 z^2 is LQ in z
    (z_{k+1} = z_k + u_k).  Scalar Riccati (C.13), A = B = 1, Q = 1, R = a
    (the common factor 1/2 cancels):
        K_N = 1, K_k = K_{k+1} - K_{k+1}^2 / (K_{k+1} + a) + 1,
        L_k = K_{k+1} / (K_{k+1} + a),  u_k = -L_k z_k.
    """
    N, a = prob.N, prob.a
    K = [0.0] * (N + 1)
    K[N] = 1.0
    for k in range(N - 1, -1, -1):
        K[k] = K[k + 1] - K[k + 1] ** 2 / (K[k + 1] + a) + 1.0
    z = x0 - prob.c
    U = np.empty(N)
    for k in range(N):
        u = -K[k + 1] / (K[k + 1] + a) * z
        U[k] = u
        z = z + u
    return U


def residual(prob, x0, U, gamma, stats_=None):
    """F_k(U) = a u_k + p_{k+1}, k = 0..N-1 (3.49, 4.7), noise-free propagation
    x_{k+1} = gamma f0(x_k) + (1-gamma) x_k + u_k (3.7, 4.3/4.4), costates
    p_N = x_N - c, p_k = (x_k - c) + p_{k+1} (gamma f0'(x_k) + 1 - gamma)."""
    if stats_ is not None:
        stats_.residual_evals += 1
    N, a, c, pl = prob.N, prob.a, prob.c, prob.plant
    xs = [0.0] * (N + 1)
    xs[0] = x0
    for k in range(N):
        x = xs[k]
        xs[k + 1] = gamma * pl.f0_s(x) + (1.0 - gamma) * x + U[k]
    F = [0.0] * N
    p = xs[N] - c
    for k in range(N - 1, -1, -1):
        F[k] = a * U[k] + p  # uses p_{k+1}
        x = xs[k]
        p = (x - c) + p * (gamma * pl.df0_s(x) + 1.0 - gamma)
    return np.array(F)


def newton(prob, x0, U_init, gamma, st):
    """Algorithm 7: check ||F|| < tolF first, then at most MaxIt iterations of
    forward-finite-difference Jacobian, QR, update.  Returns (U, converged)."""
    U = np.array(U_init, dtype=float)
    F = residual(prob, x0, U.tolist(), gamma, st)
    if np.linalg.norm(F) < NEWTON_TOL:
        return U, True
    N = prob.N
    for _ in range(NEWTON_MAXIT):
        st.newton_iterations += 1
        Jac = np.empty((N, N))
        for j in range(N):
            h = SQRT_EPS * max(1.0, abs(U[j]))
            Uh = U.tolist()
            Uh[j] += h
            h = Uh[j] - U[j]  # the step actually taken (exactly representable)
            Jac[:, j] = (residual(prob, x0, Uh, gamma, st) - F) / h
        if not np.all(np.isfinite(Jac)):
            return U, False
        Qm, R = np.linalg.qr(Jac)
        try:
            du = solve_triangular(R, -(Qm.T @ F))
        except np.linalg.LinAlgError:
            return U, False
        U = U + du
        F = residual(prob, x0, U.tolist(), gamma, st)
        if not (np.all(np.isfinite(U)) and np.all(np.isfinite(F))):
            return U, False
        if np.linalg.norm(F) < NEWTON_TOL:
            return U, True
    return U, False  # 'not converged'


def _advance(prob, x0, U, g0, g1, depth, st):
    """Solve at g1 starting from the solution U at g0.  On failure split
    [g0, g1] in two halves and retry (recursively, at most MAX_HALVINGS deep).
    Where the fixed step converges this is exactly the thesis' curve follower."""
    Un, ok = newton(prob, x0, U, g1, st)
    if ok:
        return Un, True
    if depth >= MAX_HALVINGS:
        return U, False
    st.halvings += 1
    gm = 0.5 * (g0 + g1)
    Um, ok = _advance(prob, x0, U, g0, gm, depth + 1, st)
    if not ok:
        return U, False
    return _advance(prob, x0, Um, gm, g1, depth + 1, st)


def noise_free_cost_and_grad(prob, x0, U):
    """J(U) = sum_k g(x_k,u_k) + gN(x_N) at gamma = 1, with its exact gradient
    dJ/du_k = a u_k + p_{k+1} (costates of the deterministic problem)."""
    N, a, c, pl = prob.N, prob.a, prob.c, prob.plant
    xs = [x0]
    J = 0.0
    for k in range(N):
        J += 0.5 * ((xs[k] - c) ** 2 + a * U[k] ** 2)
        xs.append(pl.f0_s(xs[k]) + U[k])
    J += 0.5 * (xs[N] - c) ** 2
    grad = np.empty(N)
    p = xs[N] - c
    for k in range(N - 1, -1, -1):
        grad[k] = a * U[k] + p
        p = (xs[k] - c) + p * pl.df0_s(xs[k])
    return J, grad


def global_minimiser(prob, x0, extra_starts, st):
    """Fallback of the continuation (safeguard added to Algorithm 2) where the
    continuation path folds before gamma = 1: the global minimiser of the
    noise-free N-step cost J(U).

    Method (documented, deliberately unlike a path follower):
    1. deterministic DP on a fine state grid: 3001 states uniformly on
       H = [min(x0,c) - M, max(x0,c) + M], M = 3 + |x0 - c| (f0 of both thesis
       plants maps this hull into itself up to a bounded offset, so optimal
       trajectories stay inside); a transition x -> s costs g(x, s - f0(x));
       J_N = gN.  Its optimal grid path from x0 gives a start U_dp.
       A plant by expression need not map H into itself, so there H is
       enlarged N times by H <- hull(H, f0-range(H) +- 1) (reach_hull, f0's
       range by sampling): an optimal successor lies near the stretch between
       the drift f0(x) and the target c (further out both the stage cost and
       the cost-to-go grow), so the optimal path from x0 stays on the grid
       for the N steps; an explosive f0 may not be finite there (SystemExit);
    2. BFGS (exact gradient) from U_dp, the LQ solution, the last solution the
       continuation reached and U = 0; keep the lowest J;
    3. polish with Newton at gamma = 1 (||F|| < 1e-8) when that lowers/keeps J.
    """
    N, c, pl = prob.N, prob.c, prob.plant
    M = 3.0 + abs(x0 - c)
    lo, hi = min(x0, c) - M, max(x0, c) + M
    if pl.custom:
        lo, hi = reach_hull(pl, lo, hi, N, 1.0)
    grid = np.linspace(lo, hi, 3001)
    f0g = pl.f0(grid)
    Jn = prob.gN(grid)
    choice = []
    # stage-k transition costs: rows = current state, cols = successor
    for k in range(N - 1, 0, -1):
        V = prob.g(grid[:, None], grid[None, :] - f0g[:, None]) + Jn[None, :]
        idx = np.argmin(V, axis=1)
        choice.append(idx)
        Jn = V[np.arange(grid.size), idx]
    choice.reverse()  # choice[k-1] for stage k = 1..N-1
    V0 = prob.g(x0, grid - pl.f0_s(x0)) + Jn
    s = int(np.argmin(V0))
    U_dp = np.empty(N)
    U_dp[0] = grid[s] - pl.f0_s(x0)
    for k in range(1, N):
        s_next = int(choice[k - 1][s])
        U_dp[k] = grid[s_next] - f0g[s]
        s = s_next
    starts = [U_dp, lq_solution(prob, x0), np.zeros(N)] + list(extra_starts)
    best_U, best_J = None, math.inf
    for U0 in starts:
        U0 = np.asarray(U0, dtype=float)
        if not np.all(np.isfinite(U0)) or np.max(np.abs(U0)) > 1e3:
            continue
        res = optimize.minimize(lambda U: noise_free_cost_and_grad(prob, x0, U),
                                U0, jac=True, method="BFGS",
                                options={"gtol": 1e-11, "maxiter": 2000})
        J, _ = noise_free_cost_and_grad(prob, x0, res.x)
        if J < best_J:
            best_U, best_J = res.x, J
    Un, ok = newton(prob, x0, best_U, 1.0, st)
    if ok and noise_free_cost_and_grad(prob, x0, Un)[0] <= best_J + 1e-12:
        best_U = Un
    return best_U


def init_solve(prob, x0):
    """Algorithm 2: LQ at gamma = 0, then gamma = 0.01 .. 1 by Newton, with the
    safeguard (halved steps, then the global minimiser).  Returns (U, InitStats)."""
    st = InitStats()
    U = lq_solution(prob, x0)
    for i in range(1, GAMMA_STEPS + 1):
        g0 = (i - 1) / GAMMA_STEPS
        g1 = i / GAMMA_STEPS
        U, ok = _advance(prob, x0, U, g0, g1, 0, st)
        if not ok:
            st.global_fallbacks += 1
            U = global_minimiser(prob, x0, [U], st)
            break
    return U, st


def init_value(prob, x0, U):
    """Approximate value (3.5)/(4.6) at gamma = 1, in the 1/2 convention of g:
        J0 = sum_{k=0}^{N-1} [g(x_k,u_k) + 1/2 sigma^2 h_{k+1}] + gN(x_N),
    along the noise-free trajectory (3.7) of U.

    Hessian recursion (Theorem 3.3) in scalar form.  From (3.22)-(3.25) with
    H_k = g + p_{k+1}(f + w):  H_xx = g_xx + p_{k+1} f_xx = 1 + p_{k+1} f_xx,
    H_xu = g_xu + p_{k+1} f_xu = 0, H_uu = g_uu + p_{k+1} f_uu = a,
    d2H/dx dp = f_x (3.23), d2H/du dp = f_u (3.25).  (3.24) gives
        dmu/dx = -(f_u h_{k+1} f_u + H_uu)^{-1} (H_ux + f_u h_{k+1} f_x),
    and inserting into (3.22):
        h_k = H_xx + f_x h_{k+1} f_x
              - (f_x h_{k+1} f_u + H_xu)^2 / (f_u^2 h_{k+1} + H_uu),
    i.e. with f_u = 1, H_xu = 0:
        h_N = gN'' = 1,
        h_k = (1 + p_{k+1} f_xx(x_k)) + f_x^2 h_{k+1}
              - (f_x h_{k+1} f_u)^2 / (f_u^2 h_{k+1} + a).
    (The printed (3.21) lacks the "+ H_uu" inside the inverse; (3.24) has it.)
    """
    N, a, c, pl, s2 = prob.N, prob.a, prob.c, prob.plant, prob.sigma ** 2
    xs = [x0]
    for k in range(N):
        xs.append(pl.f0_s(xs[k]) + U[k])
    p = [0.0] * (N + 1)
    p[N] = xs[N] - c
    for k in range(N - 1, -1, -1):
        p[k] = (xs[k] - c) + p[k + 1] * pl.df0_s(xs[k])
    h = [0.0] * (N + 1)
    h[N] = 1.0
    fu = 1.0
    for k in range(N - 1, -1, -1):
        fx = float(pl.df0(xs[k]))
        fxx = float(pl.d2f0(xs[k]))
        h[k] = (1.0 + p[k + 1] * fxx) + fx * fx * h[k + 1] \
            - (fx * h[k + 1] * fu) ** 2 / (fu * fu * h[k + 1] + a)
    J0 = 0.0
    for k in range(N):
        J0 += prob.g(xs[k], U[k]) + 0.5 * s2 * h[k + 1]
    J0 += prob.gN(xs[N])
    return J0


# ---------------------------------------------------------------------------
# Adaptive grid (spline controllers' steps 2-5; (3.52)-(3.54), (4.10), F.2)
# ---------------------------------------------------------------------------

P_OFFSETS = np.array([-1.5, -0.75, -0.375, 0.0, 0.375, 0.75, 1.5])


def ut_propagate(prob, x0, U):
    """Unscaled UT (alpha = 1) prediction of mean/variance of x_1..x_N under U.
    Step k maps x_{k-1} -> x_k with points m, m -+ sqrt((1+kappa_k) v),
    weights kappa/(1+kappa), 1/(2(1+kappa)) each, then adds sigma^2;
    kappa_1 = kappa_2 = 2, kappa_k = 2.5 - 2k/N for k >= 3 (F.2.1, n = 1)."""
    N, pl = prob.N, prob.plant
    means, varis = [float(x0)], [0.0]
    for k in range(1, N + 1):
        kap = 2.0 if k <= 2 else 2.5 - 2.0 * k / N
        m, v = means[-1], varis[-1]
        s = math.sqrt((1.0 + kap) * v)
        pts = [m, m - s, m + s]
        w = [kap / (1.0 + kap), 1.0 / (2.0 * (1.0 + kap)), 1.0 / (2.0 * (1.0 + kap))]
        ys = [pl.f0_s(pt) + U[k - 1] for pt in pts]
        my = sum(wi * yi for wi, yi in zip(w, ys))
        vy = sum(wi * (yi - my) ** 2 for wi, yi in zip(w, ys)) + prob.sigma ** 2
        means.append(my)
        varis.append(vy)
    return means, varis


def adaptive_grids(prob, x0, U):
    """Returns (G_init[k], G_ext[k]) for k = 0..N as sorted numpy arrays."""
    means, varis = ut_propagate(prob, x0, U)
    c, sig = prob.c, prob.sigma
    G_init, G_ext = [], []
    for k in range(prob.N + 1):
        m = means[k]
        std = math.sqrt(varis[k])
        P = m + std * P_OFFSETS
        G = P.copy()
        if k >= 3 and P.min() <= c <= P.max():
            i = int(np.argmin(np.abs(P - c)))  # first index on an exact tie
            if i == 3:
                G[3] = c
            else:
                G[i] = c
                G[6 - i] = 2.0 * m - c
        G = np.sort(G)  # order is preserved by the rule; sorting is a no-op guard
        lo, hi = G[0], G[-1]
        E = np.sort(np.concatenate([G, [lo - 3 * sig, lo - 1.5 * sig,
                                        hi + 1.5 * sig, hi + 3 * sig]]))
        G_init.append(G)
        G_ext.append(E)
    return G_init, G_ext


# ---------------------------------------------------------------------------
# spline, spline-ut, spline-ut-scaled (Algorithms 4, 8)
# ---------------------------------------------------------------------------

INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _fast_eval(cs):
    """Scalar evaluator of a scipy CubicSpline (same polynomial pieces)."""
    xk = cs.x.tolist()
    co = cs.c.T.tolist()  # per piece: [c3, c2, c1, c0] in powers of (y - x_i)
    n = len(xk) - 1

    def ev(y):
        i = bisect.bisect_right(xk, y) - 1
        if i < 0:
            i = 0
        elif i >= n:
            i = n - 1
        t = y - xk[i]
        c3, c2, c1, c0 = co[i]
        return ((c3 * t + c2) * t + c1) * t + c0
    return ev


def expectation_quad(cs, lo, hi, mean, sigma):
    """E_j = int_lo^hi J(y) N(y; mean, sigma^2) dy by adaptive quadrature
    (QUADPACK QAGP, the spline knots as break points), NOT divided by the
    enclosed mass (Remark F.1)."""
    ev = _fast_eval(cs)
    knots = [float(t) for t in cs.x[1:-1]]

    def integrand(y):
        z = (y - mean) / sigma
        return ev(y) * math.exp(-0.5 * z * z) * INV_SQRT_2PI / sigma

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", integrate.IntegrationWarning)
        val, _err = integrate.quad(integrand, lo, hi, points=knots,
                                   epsabs=1e-12, epsrel=1e-12, limit=500)
    return val


def spline_global_min(u, V):
    """Global minimum of the not-a-knot cubic spline through (u_j, V_j) over
    [min u, max u] (no extrapolation).  Independent of a closed form: dense
    scan (64 samples per piece), then for every local minimum of the samples a
    bracketed root (brentq) of the spline derivative; the two ends are
    candidates too.  Returns (u*, V*, candidates sorted by V)."""
    cs = CubicSpline(u, V, bc_type="not-a-knot")
    d = cs.derivative()
    pieces = [np.linspace(u[i], u[i + 1], 65)[:-1] for i in range(len(u) - 1)]
    grid = np.concatenate(pieces + [np.array([u[-1]])])
    vals = cs(grid)
    cands = [(float(u[0]), float(cs(u[0]))), (float(u[-1]), float(cs(u[-1])))]
    for i in range(1, grid.size - 1):
        if vals[i] <= vals[i - 1] and vals[i] <= vals[i + 1]:
            a_, b_ = grid[i - 1], grid[i + 1]
            da, db = float(d(a_)), float(d(b_))
            if da < 0.0 < db:
                r = optimize.brentq(lambda t: float(d(t)), a_, b_,
                                    xtol=1e-15, rtol=4 * np.finfo(float).eps,
                                    maxiter=200)
            else:
                r = grid[i]
            cands.append((float(r), float(cs(r))))
    cands.sort(key=lambda t: t[1])
    ustar, vstar = cands[0]
    return ustar, vstar, cands


def spline_controller(prob, x0, U_init, variant="spline"):
    """Algorithms 4 and 8, steps 1-8.  variant in {spline, spline-ut,
    spline-ut-scaled}; they differ only in E_j (step 7)."""
    N, sig, pl = prob.N, prob.sigma, prob.plant
    G_init, G_ext = adaptive_grids(prob, x0, U_init)
    J = CubicSpline(G_ext[N], prob.gN(G_ext[N]), bc_type="not-a-knot")
    if variant == "spline-ut":
        off = math.sqrt(3.0) * sig
        w0, w1 = 2.0 / 3.0, 1.0 / 6.0
    elif variant == "spline-ut-scaled":
        alpha = 0.01
        off = alpha * math.sqrt(3.0) * sig
        w0_unscaled = 2.0 / 3.0
        w0 = (w0_unscaled + alpha ** 2 - 1.0) / alpha ** 2  # (D.15), j = 0
        w1 = (1.0 / 6.0) / alpha ** 2                        # (D.15), j != 0
    for k in range(N - 1, -1, -1):
        succ = G_init[k + 1]
        lo, hi = float(G_ext[k + 1][0]), float(G_ext[k + 1][-1])
        if variant == "spline":
            E = np.array([expectation_quad(J, lo, hi, float(s), sig) for s in succ])
        else:
            # UT points evaluated on the spline J_{k+1}, extrapolating with the
            # end polynomials if ever needed (CubicSpline extrapolate=True).
            E = w0 * J(succ) + w1 * (J(succ + off) + J(succ - off))
        states = G_ext[k] if k > 0 else np.array([x0], dtype=float)
        Jk = np.empty(states.size)
        for i, xi in enumerate(states):
            uu = succ - pl.f0_s(float(xi))
            V = prob.g(xi, uu) + E
            ustar, vstar, cands = spline_global_min(uu, V)
            Jk[i] = vstar
        if k > 0:
            J = CubicSpline(G_ext[k], Jk, bc_type="not-a-knot")
        else:
            return ustar, cands


# ---------------------------------------------------------------------------
# Discrete DPs: dp11, dp202 (adaptive), static (offline)
# ---------------------------------------------------------------------------

def cell_masses(lo, hi, centres, sigma):
    """mass[r, p] = P(lo_p < Y < hi_p), Y ~ N(centres[r], sigma^2); upper
    tails by norm.sf for accuracy."""
    centres = np.asarray(centres, dtype=float)[:, None]
    zl = (np.asarray(lo)[None, :] - centres) / sigma
    zh = (np.asarray(hi)[None, :] - centres) / sigma
    upper = zl > 0.0
    m_low = stats.norm.cdf(zh) - stats.norm.cdf(zl)
    m_up = stats.norm.sf(zl) - stats.norm.sf(zh)
    return np.where(upper, m_up, m_low)


def midpoint_cells(points):
    """Cells bounded by midpoints, outer cells to -inf / +inf."""
    pts = np.asarray(points, dtype=float)
    mid = 0.5 * (pts[:-1] + pts[1:])
    lo = np.concatenate([[-np.inf], mid])
    hi = np.concatenate([mid, [np.inf]])
    return lo, hi


def pick(V, u, rule):
    """Index of the minimum of V (1-D) with a tie rule; also the relative
    margin to the best candidate with a different control value."""
    vmin = V.min()
    ties = np.flatnonzero(V == vmin)
    if rule == "abs" and ties.size > 1:
        order = sorted(ties, key=lambda t: (abs(u[t]), u[t]))
        best = int(order[0])
    else:
        best = int(ties[0])  # first minimum (smallest u: u is increasing)
    other = V[u != u[best]]
    margin = float((other.min() - vmin) / max(1.0, abs(vmin))) if other.size else math.inf
    return best, margin, near_ties(V, u)


NEAR_TIE_REL = 1e-9


def near_ties(V, u):
    """Controls whose value is within NEAR_TIE_REL (relative) of the minimum:
    an implementation that sums in another order may pick any of them."""
    vmin = V.min()
    sel = V <= vmin + NEAR_TIE_REL * max(1.0, abs(vmin))
    return sorted({float(t) for t in np.asarray(u)[sel]})


def dp11_controller(prob, x0, U_init):
    """Section 4.5.1 as read here: the 11 points of G_k^ext, the 7
    candidate controls u = x_{k+1}^(j) - f0(x), x_{k+1}^(j) in G_{k+1}^init,
    E[J_{k+1}] = sum over the 11 points of G_{k+1}^ext of J_{k+1} times the
    Gaussian mass of the point's cell (midpoints, outer cells to +-inf),
    centred at f(x,u) = x_{k+1}^(j).  Ties (never seen): first minimum."""
    N, pl = prob.N, prob.plant
    G_init, G_ext = adaptive_grids(prob, x0, U_init)
    Jn = prob.gN(G_ext[N])
    for k in range(N - 1, -1, -1):
        succ = G_init[k + 1]
        lo, hi = midpoint_cells(G_ext[k + 1])
        E = cell_masses(lo, hi, succ, prob.sigma) @ Jn
        states = G_ext[k] if k > 0 else np.array([x0], dtype=float)
        Jk = np.empty(states.size)
        for i, xi in enumerate(states):
            uu = succ - pl.f0_s(float(xi))
            V = prob.g(xi, uu) + E
            b, margin, ties = pick(V, uu, "first")
            Jk[i] = V[b]
        if k == 0:
            return float(uu[b]), margin, ties
        Jn = Jk


DP202_POINTS = 202


def dp202_controller(prob, x0, U_init):
    """Section 4.5.3 with the choices fixed here: stage-k states = 202 points uniform
    on [min G_k^ext, max G_k^ext] (k = 0: the measured state), J_N = gN; the
    candidate successors = stage-(k+1) points inside [min G_{k+1}^init,
    max G_{k+1}^init] (inclusive), reached by u = s - f0(x); E[J_{k+1}](s) =
    sum of J_{k+1} at the stage-(k+1) points times the cell masses centred at
    s.  Ties: smallest |u|, then smallest u."""
    N, pl = prob.N, prob.plant
    G_init, G_ext = adaptive_grids(prob, x0, U_init)
    states = [None] + [np.linspace(G_ext[k][0], G_ext[k][-1], DP202_POINTS)
                       for k in range(1, N + 1)]
    Jn = prob.gN(states[N])
    for k in range(N - 1, -1, -1):
        nxt = states[k + 1]
        # Inclusive, with a tolerance of 1e-9 grid spacings: at stage 1 the
        # variance is exactly sigma^2, G_1^init spans mean -+ 1.5 sigma and
        # G_1^ext mean -+ 4.5 sigma, so points 67 and 134 of the 202 lie
        # EXACTLY on the G_1^init bounds (3 sigma = 67 * 9 sigma / 201); an
        # exact floating-point comparison would include or drop them by
        # rounding.  In exact arithmetic they are inside, so include them.
        tol = 1e-9 * (nxt[1] - nxt[0])
        mask = (nxt >= G_init[k + 1][0] - tol) & (nxt <= G_init[k + 1][-1] + tol)
        succ = nxt[mask]
        lo, hi = midpoint_cells(nxt)
        E = cell_masses(lo, hi, succ, prob.sigma) @ Jn
        xs = states[k] if k > 0 else np.array([x0], dtype=float)
        UU = succ[None, :] - pl.f0(xs)[:, None]
        V = prob.g(xs[:, None], UU) + E[None, :]
        if k == 0:
            b, margin, ties = pick(V[0], UU[0], "abs")
            return float(UU[0, b]), margin, ties
        # values only (a tie does not change the minimum value)
        Jn = V.min(axis=1)


# Tables 4.1, 4.2: (state interval, control interval)
STATIC_TABLE = {
    ("sine", 0.1): ((-1.0, 1.0), (-2.0, 2.0)),
    ("sine", 0.2): ((-1.1, 1.0), (-2.1, 2.0)),
    ("sine", 0.3): ((-1.8, 1.7), (-2.8, 2.7)),
    ("shifted-sine", 1.0): ((-10.0, 10.0), (-11.0, 11.0)),
    ("shifted-sine", 3.0): ((-13.0, 13.0), (-14.0, 14.0)),
    ("shifted-sine", 5.0): ((-23.0, 20.0), (-24.0, 21.0)),
}
STATIC_STATES, STATIC_CONTROLS = 250, 300


class StaticController:
    """F.3: 250 states x 300 controls equally spaced; the deterministic
    successor f0(x_i) + u_t snapped to the nearest state point (clamped); the
    noise as the Gaussian centred at the snapped point integrated over each
    state cell (midpoints; the mass beyond the grid lumped on the border
    points, F.4/F.5); N DP stages from J_N = gN; first-stage control table;
    at run time the measured state snaps to the nearest state point.
    Ties: first minimum over the control index (MATLAB's min), recorded."""

    def __init__(self, prob):
        key = (prob.plant.name, round(prob.sigma, 12))
        if key not in STATIC_TABLE:
            raise SystemExit(
                f"static: no grid for (plant={prob.plant.name}, sigma={prob.sigma}); "
                "only the (plant, sigma) pairs of Tables 4.1/4.2 are in the "
                "reference (the Rust side owns the extrapolation rule)")
        (xl, xh), (ul, uh) = STATIC_TABLE[key]
        self.prob = prob
        xs = np.linspace(xl, xh, STATIC_STATES)
        us = np.linspace(ul, uh, STATIC_CONTROLS)
        self.xs, self.us = xs, us
        self.xl = xl
        self.d = (xh - xl) / (STATIC_STATES - 1)
        succ = prob.plant.f0(xs)[:, None] + us[None, :]
        S = self.snap(succ)
        lo, hi = midpoint_cells(xs)
        M = cell_masses(lo, hi, xs, prob.sigma)  # M[s, j]: centred at xs[s]
        G = prob.g(xs[:, None], us[None, :])
        J = prob.gN(xs)
        rows = np.arange(STATIC_STATES)
        for _k in range(prob.N - 1, -1, -1):
            EJ = M @ J
            V = G + EJ[S]
            t = np.argmin(V, axis=1)  # first minimum
            J = V[rows, t]
        self.table = us[t]
        self.ties = [near_ties(V[r], us) for r in rows]
        # relative margin of the first-stage decision to the best other control
        Vs = np.sort(V, axis=1)
        self.margin = (Vs[:, 1] - Vs[:, 0]) / np.maximum(1.0, np.abs(Vs[:, 0]))

    def snap(self, v):
        i = np.floor((np.asarray(v) - self.xl) / self.d + 0.5)
        return np.clip(i, 0, STATIC_STATES - 1).astype(int)

    def control(self, x):
        i = int(self.snap(x))
        return float(self.table[i]), float(self.margin[i]), self.ties[i]


# ---------------------------------------------------------------------------
# opt: the exact N-step stochastic MPC policy, discretised otherwise
# ---------------------------------------------------------------------------

OPT_POINTS = 8001     # grid points of J_k
OPT_WINDOW_SDS = 10.0  # Gaussian window of the expectation, +- sigma multiples
OPT_MIN_SIGMA_STEPS = 10.0  # plants by expression: sigma >= this many grid steps
OPT_CACHE = {}


class OptController:
    """J_N = gN, J_k(x) = min_u g(x, u) + E[J_{k+1}(f0(x) + u + w)]; the first
    control of the optimal N-step policy at the measured state, and J_0 there.

    A different discretisation from src/controller/opt.rs (cubic splines, the
    closed-form Gaussian integral, exact piecewise minima): here J_k lives on
    a fine uniform grid; Q_{k+1}(s) = E[J_{k+1}(s + w)] is the trapezoidal
    quadrature of the Gaussian on that grid (a discrete convolution over
    +-10 sigma, weights normalised to sum 1), so Q is known at the inner
    grid points; min over the successor mean s = f0(x) + u by a scan of those
    points, refined by the parabola through the best one and its neighbours.
    Errors are O(h^2) in Q and O(h^3) in the refined minimum.

    Range (chosen here, not copied): the optimal successor lies between the
    drift f0(x) and the target region c +- (2 + 2 sigma).  sine: |f0| <= 1,
    so the inner range [-(3 + 2 sigma), 3 + 2 sigma] around c holds every
    successor.  shifted-sine: f0(x) is within x/2 - 1 +- sqrt 2, so a grid
    [-L, L] + c with L = 2 (10 sigma + 2.42 + 2 + 2 sigma) keeps f0 of every
    grid state inside the inner range [-L + 10 sigma, L - 10 sigma].
    A plant by expression: with m = 1 + 2 sigma and W = 10 sigma (the
    window), the inner range is an interval I that contains c +- m and the
    measured states the controller is built for (`states`: a case's x0
    values), and into which f0 maps the whole grid with m to spare:
    f0(I +- W) +- m inside I (invariant_interval); the grid is I +- W.  So
    the drift of every grid state is at least m inside the successor range,
    and so is the target c.  An f0 without such an interval (unbounded,
    expanding) is refused (SystemExit), as is an I so wide that sigma would
    be less than OPT_MIN_SIGMA_STEPS grid steps.
    A minimiser on the border of the inner range is counted (`clamped` at
    the measured state, `clamped_in_build` over all grid states and the
    stages 1..N-1)."""

    def __init__(self, prob, states=()):
        key = (prob.plant.name, prob.sigma, prob.a, prob.c, prob.N)
        rng = None
        if prob.plant.custom:
            m = 1.0 + 2.0 * prob.sigma
            lo = min([prob.c - m] + [float(v) for v in states])
            hi = max([prob.c + m] + [float(v) for v in states])
            rng = (lo, hi)
            key = key + (prob.plant.expr, rng)
        if key not in OPT_CACHE:
            OPT_CACHE[key] = self._build(prob, rng)
        self.prob = prob
        self.s, self.q1, self.clamped_build = OPT_CACHE[key]

    @staticmethod
    def _minimise(prob, s, q, e):
        """For drifts e (array): (s*, min_s a/2 (s - e)^2 + Q(s), on_border)."""
        e = np.atleast_1d(np.asarray(e, dtype=float))
        h = s[1] - s[0]
        out_s = np.empty(e.size)
        out_v = np.empty(e.size)
        border = np.zeros(e.size, dtype=bool)
        for lo in range(0, e.size, 500):
            ee = e[lo:lo + 500, None]
            V = 0.5 * prob.a * (s[None, :] - ee) ** 2 + q[None, :]
            i = np.argmin(V, axis=1)
            rows = np.arange(i.size)
            inner = (i > 0) & (i < s.size - 1)
            ic = np.clip(i, 1, s.size - 2)
            vm, v0, vp = V[rows, ic - 1], V[rows, ic], V[rows, ic + 1]
            den = vm - 2.0 * v0 + vp
            t = np.where(inner & (den > 0), 0.5 * (vm - vp) / np.where(den > 0, den, 1.0), 0.0)
            out_s[lo:lo + 500] = np.where(inner, s[ic] + t * h, s[i])
            out_v[lo:lo + 500] = np.where(inner, v0 - 0.25 * (vm - vp) * t, V[rows, i])
            border[lo:lo + 500] = ~inner
        return out_s, out_v, border

    @classmethod
    def _build(cls, prob, rng=None):
        sig, c = prob.sigma, prob.c
        win = OPT_WINDOW_SDS * sig
        if prob.plant.custom:
            lo, hi = invariant_interval(prob.plant, rng[0], rng[1], win,
                                        1.0 + 2.0 * sig, "opt's grid")
            x = np.linspace(lo - win, hi + win, OPT_POINTS)
            if sig < OPT_MIN_SIGMA_STEPS * (x[1] - x[0]):
                raise SystemExit(
                    f"opt: the grid [{x[0]:g}, {x[-1]:g}] that f0 {prob.plant.expr!r} "
                    f"needs is too wide for {OPT_POINTS} points at sigma = {sig:g} "
                    f"(step {x[1] - x[0]:.3g} > sigma / {OPT_MIN_SIGMA_STEPS:g})")
        else:
            if prob.plant.name == "sine":
                half = 3.0 + 2.0 * sig + win
            else:
                half = 2.0 * (win + 2.42 + 2.0 + 2.0 * sig)
            x = np.linspace(c - half, c + half, OPT_POINTS)
        h = x[1] - x[0]
        d = int(math.ceil(win / h))
        k = np.arange(-d, d + 1) * h / sig
        w = np.exp(-0.5 * k * k)
        w /= w.sum()
        s = x[d:OPT_POINTS - d]
        drift = prob.plant.f0(x)
        J = prob.gN(x)
        clamped = 0
        for _stage in range(prob.N - 1, 0, -1):
            q = np.convolve(J, w[::-1], mode="valid")  # Q at s = x[d..n-d)
            _, v, border = cls._minimise(prob, s, q, drift)
            clamped += int(border.sum())
            J = 0.5 * (x - c) ** 2 + v
        q1 = np.convolve(J, w[::-1], mode="valid")
        return s, q1, clamped

    def control(self, x):
        e = float(self.prob.plant.f0(x))
        s_star, v, border = self._minimise(self.prob, self.s, self.q1, [e])
        u = float(s_star[0] - e)
        value = float(0.5 * (x - self.prob.c) ** 2 + v[0])
        return u, value, bool(border[0]), self.clamped_build


# ---------------------------------------------------------------------------
# Controller dispatch, closed loop
# ---------------------------------------------------------------------------

CONTROLLERS = ("init", "spline", "spline-ut", "spline-ut-scaled", "dp11", "dp202", "static", "opt")


# not for plants by expression: static's grids are the thesis' tables, and
# the spline family is not checked against this reference on such plants
NOT_FOR_CUSTOM = ("static", "spline", "spline-ut", "spline-ut-scaled")


class Controller:
    """`states`: the measured states the controller will see (opt's grid on a
    plant by expression covers them)."""

    def __init__(self, prob, name, states=()):
        if name not in CONTROLLERS:
            raise SystemExit(f"unknown controller {name!r}; one of {', '.join(CONTROLLERS)}")
        if prob.plant.custom and name in NOT_FOR_CUSTOM:
            raise SystemExit(f"controller {name!r} is not in the reference for a plant "
                             f"given by expression (f0 = {prob.plant.expr!r}); "
                             f"not for such plants: {', '.join(NOT_FOR_CUSTOM)}")
        self.prob, self.name = prob, name
        self.static = StaticController(prob) if name == "static" else None
        self.opt = OptController(prob, states) if name == "opt" else None

    def control(self, x):
        x = float(x)
        prob = self.prob
        out = {"x": x, "u": None, "u_sequence": None, "value": None, "fallbacks": 0}
        if self.name == "static":
            u, margin, ties = self.static.control(x)
            out.update(u=u, margin=margin, near_ties=ties)
            return out
        if self.name == "opt":
            u, value, border, clamped_build = self.opt.control(x)
            out.update(u=u, value=value, clamped=border, clamped_in_build=clamped_build)
            return out
        U, st = init_solve(prob, x)
        out["fallbacks"] = st.halvings + st.global_fallbacks
        out["halvings"] = st.halvings
        out["global_fallbacks"] = st.global_fallbacks
        out["newton_iterations"] = st.newton_iterations
        out["residual_evals"] = st.residual_evals
        out["stationarity_residual"] = float(np.linalg.norm(residual(prob, x, U, 1.0)))
        if self.name == "init":
            out.update(u=float(U[0]), u_sequence=[float(v) for v in U],
                       value=float(init_value(prob, x, U)))
        elif self.name.startswith("spline"):
            u, cands = spline_controller(prob, x, U, self.name)
            out.update(u=float(u), u_sequence=[float(v) for v in U],
                       local_minima=[[cu, cv] for cu, cv in cands])
        elif self.name == "dp11":
            u, margin, ties = dp11_controller(prob, x, U)
            out.update(u=u, margin=margin, near_ties=ties)
        elif self.name == "dp202":
            u, margin, ties = dp202_controller(prob, x, U)
            out.update(u=u, margin=margin, near_ties=ties)
        return out


def closed_loop(prob, ctrl, x0, noise):
    """x_{k+1} = f(x_k, u_k) + w_k for T = len(noise) steps, MPC (the controller
    re-solved at every measured state); C = sum_{k<T} g(x_k,u_k) + gN(x_T)."""
    xs, us = [float(x0)], []
    cost = 0.0
    fallbacks = 0
    for w in noise:
        r = ctrl.control(xs[-1])
        u = r["u"]
        fallbacks += r["fallbacks"]
        cost += prob.g(xs[-1], u)
        us.append(u)
        xs.append(float(prob.f(xs[-1], u)) + float(w))
    cost += prob.gN(xs[-1])
    return {"cost": float(cost), "x": xs, "u": us, "fallbacks": fallbacks}


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------

LIST_OPTS = ("--x", "--noise", "--x0", "--sigma", "--a", "--c", "--f0")


def _join_negative(argv):
    """Make `--x -1,-0.8` (and `--f0 -x^2`) work: argparse would take
    '-1,-0.8' for an option."""
    out, i = [], 0
    while i < len(argv):
        t = argv[i]
        if t in LIST_OPTS and i + 1 < len(argv):
            out.append(f"{t}={argv[i + 1]}")
            i += 2
        else:
            out.append(t)
            i += 1
    return out


def _floats(s):
    return [float(t) for t in s.split(",") if t.strip() != ""]


def _in_worker(fn, case):
    # SystemExit is no Exception: in a Pool worker it would end the process
    # and leave pool.map waiting for the lost result
    try:
        return fn(case)
    except SystemExit as err:
        raise RuntimeError(f"{case.get('plant')} sigma={case.get('sigma')} "
                           f"{case.get('controller')}: {err}") from None


def _control_case(case):
    prob = Problem(case["plant"], float(case["sigma"]), f0=case.get("f0"))
    xs = [float(x) for x in case["x"]]
    ctrl = Controller(prob, case["controller"], xs)
    return dict(case, results=[ctrl.control(x) for x in xs])


def _closed_loop_case(case):
    prob = Problem(case["plant"], float(case["sigma"]), f0=case.get("f0"))
    ctrl = Controller(prob, case["controller"], [case["x0"]])
    run = closed_loop(prob, ctrl, case["x0"], case["noise"])
    # fallbacks: the run's safeguard events (init: halved steps and global fallbacks);
    # compare.py treats runs with any as path-sensitive.
    return dict(case, cost=run["cost"], fallbacks=run["fallbacks"])


def _control_task(case):
    return _in_worker(_control_case, case)


def _modern_case(case):
    import modern_ref

    prob = Problem(case["plant"], float(case["sigma"]))
    return dict(case, results=[modern_ref.control(prob, case["controller"], float(x), init_solve)
                               for x in case["x"]])


def _modern_task(case):
    return _in_worker(_modern_case, case)


def _closed_loop_task(case):
    return _in_worker(_closed_loop_case, case)


def _write_json(path, doc):
    """Atomically, one case per line, so that a diff of the stored files reads well."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write("{\n")
        items = list(doc.items())
        for i, (k, v) in enumerate(items):
            sep = "," if i + 1 < len(items) else ""
            if isinstance(v, list):
                f.write(f"  {json.dumps(k)}: [\n")
                for j, e in enumerate(v):
                    esep = "," if j + 1 < len(v) else ""
                    f.write(f"    {json.dumps(e, allow_nan=False)}{esep}\n")
                f.write(f"  ]{sep}\n")
            else:
                f.write(f"  {json.dumps(k)}: {json.dumps(v, allow_nan=False)}{sep}\n")
        f.write("}\n")
    os.replace(tmp, path)


def generate(cases_path, out_dir, jobs):
    """Every case of `cases_path` (tests/reference/cases.json) through the
    reference, into `out_dir`: the thesis plants' `control` cases to one
    `control-<controller>.json` per controller and `closed_loop` to
    `closed_loop.json`; the plants by expression (`control_custom`,
    `closed_loop_custom`) to `custom-control-<controller>.json` and
    `custom-closed_loop.json`. The Rust tests read these files."""
    import multiprocessing

    with open(cases_path) as f:
        cases = json.load(f)
    os.makedirs(out_dir, exist_ok=True)
    control = [dict(plant=c["plant"], sigma=c["sigma"], controller=name, x=c["x"])
               for name in CONTROLLERS for c in cases["control"][name]]
    custom = cases.get("control_custom", {})
    control_custom = [dict(plant=c["plant"], f0=c["f0"], sigma=c["sigma"],
                           controller=name, x=c["x"])
                      for name in custom for c in custom[name]]
    loops = cases["closed_loop"]
    loops_custom = cases.get("closed_loop_custom", [])
    # the opt builds on plants by expression are the longest tasks: first, so
    # that the short ones fill the gaps
    tasks = ([(0, i, t) for i, t in enumerate(control)]
             + [(1, i, t) for i, t in enumerate(control_custom)])
    tasks.sort(key=lambda t: not (t[0] == 1 and t[2]["controller"] == "opt"))
    loop_tasks = ([(0, i, t) for i, t in enumerate(loops)]
                  + [(1, i, t) for i, t in enumerate(loops_custom)])
    loop_tasks.sort(key=lambda t: not (t[0] == 1 and t[2]["controller"] == "opt"))
    modern = cases.get("modern", {})
    modern_tasks = [dict(plant=c["plant"], sigma=c["sigma"], controller=name, x=c["x"])
                    for name in modern for c in modern[name]]
    with multiprocessing.Pool(jobs) as pool:
        done = pool.map(_control_task, [t[2] for t in tasks], chunksize=1)
        runs = pool.map(_closed_loop_task, [t[2] for t in loop_tasks], chunksize=1)
        modern_done = pool.map(_modern_task, modern_tasks, chunksize=1)
    done = {(t[0], t[1]): d for t, d in zip(tasks, done)}
    runs = {(t[0], t[1]): r for t, r in zip(loop_tasks, runs)}
    versions = {"numpy": np.__version__, "scipy": scipy.__version__}
    stamp = "tests/reference/mpc_ref.py generate"
    for name in CONTROLLERS:
        _write_json(os.path.join(out_dir, f"control-{name}.json"), {
            "generated_by": stamp,
            "versions": versions,
            "cases": [done[0, i] for i, c in enumerate(control) if c["controller"] == name],
        })
    _write_json(os.path.join(out_dir, "closed_loop.json"), {
        "generated_by": stamp,
        "versions": versions,
        "runs": [runs[0, i] for i in range(len(loops))],
    })
    # today's methods (modern_ref.py): tree at robust horizons 1 and 2, moments
    for name in modern:
        _write_json(os.path.join(out_dir, f"modern-{name}.json"), {
            "generated_by": stamp,
            "versions": versions,
            "cases": [d for d in modern_done if d["controller"] == name],
        })
    if not (control_custom or loops_custom):
        return
    import sympy
    versions = dict(versions, sympy=sympy.__version__)
    for name in custom:
        _write_json(os.path.join(out_dir, f"custom-control-{name}.json"), {
            "generated_by": stamp,
            "versions": versions,
            "cases": [done[1, i] for i, c in enumerate(control_custom)
                      if c["controller"] == name],
        })
    if loops_custom:
        _write_json(os.path.join(out_dir, "custom-closed_loop.json"), {
            "generated_by": stamp,
            "versions": versions,
            "runs": [runs[1, i] for i in range(len(loops_custom))],
        })


def main(argv=None):
    argv = _join_negative(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="write the stored reference outputs")
    here = os.path.dirname(os.path.abspath(__file__))
    g.add_argument("--cases", default=os.path.join(here, "cases.json"))
    g.add_argument("--out", default=os.path.join(here, "data"))
    g.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    for name in ("control", "run"):
        p = sub.add_parser(name)
        which = p.add_mutually_exclusive_group(required=True)
        which.add_argument("--plant", choices=["sine", "shifted-sine"])
        which.add_argument("--f0", help="the plant by expression in x (its name is `custom`)")
        p.add_argument("--sigma", required=True, type=float)
        p.add_argument("--controller", required=True, choices=CONTROLLERS)
        p.add_argument("--a", type=float, default=2.0)
        p.add_argument("--c", type=float, default=0.0)
        p.add_argument("--horizon", type=int, default=5)
        if name == "control":
            p.add_argument("--x", required=True, type=_floats)
        else:
            p.add_argument("--x0", required=True, type=float)
            p.add_argument("--noise", required=True, type=_floats)
    args = ap.parse_args(argv)
    if args.cmd == "generate":
        generate(args.cases, args.out, args.jobs)
        return
    plant = args.plant if args.f0 is None else "custom"
    prob = Problem(plant, args.sigma, args.a, args.c, args.horizon, f0=args.f0)
    states = args.x if args.cmd == "control" else [args.x0]
    ctrl = Controller(prob, args.controller, states)
    meta = {"plant": plant}
    if args.f0 is not None:
        meta["f0"] = args.f0
    meta.update({"sigma": prob.sigma, "a": prob.a, "c": prob.c,
                 "horizon": prob.N, "controller": args.controller})
    if args.cmd == "control":
        doc = dict(meta, results=[ctrl.control(x) for x in args.x])
    else:
        doc = dict(meta, x0=args.x0, **closed_loop(prob, ctrl, args.x0, args.noise))
    json.dump(doc, sys.stdout, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
