"""mpclab from Python: the controllers of a 2006 thesis on stochastic optimal
control, today's methods and the exact optimum, with the closed loop and the
Monte-Carlo benchmark of the ``mpclab`` command line.

Every number comes from the same Rust library the command line runs; this
module only turns Python arguments into the command line's settings and the
results into numpy arrays.

>>> import mpclab
>>> sine = mpclab.plant("sine")
>>> ctl = mpclab.controller("spline", sine, sigma=0.2, a=2.0, horizon=5)
>>> round(ctl(-1.0), 4)
0.5168

See docs/PYTHON.md in the repository for an overview.
"""

from __future__ import annotations

import json
import operator
from dataclasses import dataclass
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _mpclab
from ._mpclab import Decision, Plant, __version__, controller_names, option_names, plant_names
from .env import Env

__all__ = [
    "BenchReport",
    "Controller",
    "Decision",
    "Env",
    "Plant",
    "Trajectory",
    "bench",
    "closed_loop",
    "controller",
    "controller_names",
    "noise",
    "option_names",
    "plant",
    "plant_names",
    "__version__",
]

#: The problem's keyword arguments: the command line's flags of those names.
PROBLEM_OPTIONS: Tuple[str, ...] = tuple(option_names()[0])
#: The controllers' options: the command line's flags of those names.
CONTROLLER_OPTIONS: Tuple[str, ...] = tuple(option_names()[1])
_INTEGER_OPTIONS = {
    "horizon",
    "tree_robust_horizon",
    "saa_samples",
    "dp202_points",
    "static_points",
}
_VECTOR_OPTIONS = {"sigma", "noise_cov", "u_min", "u_max"}


def plant(name_or_path: Union[str, Plant]) -> Plant:
    """A built-in plant by name (``sine``, ``shifted-sine``, ``reactor``, ...)
    or a TOML plant file by path, as ``--plant`` takes it."""
    if isinstance(name_or_path, Plant):
        return name_or_path
    return Plant.resolve(str(name_or_path))


_plant = plant


def _number(v: Any) -> str:
    # A whole number as written, else repr, which reads back to the same double.
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v))


def _flag_text(name: str, value: Any) -> str:
    """One keyword argument as the text of the command line's flag."""
    if name in _VECTOR_OPTIONS:
        if isinstance(value, str):
            return value
        return ",".join(_number(v) for v in np.ravel(np.asarray(value)))
    if name in _INTEGER_OPTIONS:
        if isinstance(value, bool):
            raise TypeError(f"{name} must be a whole number, not {value!r}")
        return str(operator.index(value))
    if name in ("a", "c", "epsilon", "penalty"):
        return _number(value)
    if isinstance(value, str):
        return value
    if name == "starts" and isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    if name in PROBLEM_OPTIONS or name in CONTROLLER_OPTIONS:
        raise TypeError(f"{name} must be a string, not {type(value).__name__}")
    # Not an option: the library names the ones there are.
    return str(value)


def _flags(options: Mapping[str, Any]) -> Dict[str, str]:
    return {k: _flag_text(k, v) for k, v in options.items() if v is not None}


class Controller(_mpclab.Controller):
    """A model predictive controller on one problem (make one with
    :func:`controller`).

    ``ctl(x)`` is the first control at the measured state ``x`` (a float for
    one control, else an array of m), exactly what ``mpclab control --json``
    prints there; ``ctl.decide(x)`` adds the value estimate, init's plan and
    the method's own solution; ``ctl.many(xs)`` runs over an array of states.
    """

    def many(self, xs: Any) -> np.ndarray:
        """The first controls at every state of ``xs``: shape (k,) for a plant
        of one state (or (k, 1)), else (k, n). Returns (k,) for one control,
        else (k, m). Runs in Rust with the GIL released; Ctrl-C stops it."""
        xs = np.ascontiguousarray(xs, dtype=np.float64)
        return self._many(xs)

    def closed_loop(self, x0: Any, noise: Any) -> "Trajectory":
        """:func:`closed_loop` with this controller."""
        return closed_loop(self, x0, noise)


def controller(
    kind: str,
    plant: Union[str, Plant] = "sine",
    *,
    sigma: Any = None,
    a: Optional[float] = None,
    c: Optional[float] = None,
    horizon: Optional[int] = None,
    noise_cov: Any = None,
    u_min: Any = None,
    u_max: Any = None,
    epsilon: Optional[float] = None,
    penalty: Optional[float] = None,
    **options: Any,
) -> Controller:
    """Controller ``kind`` (``init``, ``spline``, ``spline-ut``,
    ``spline-ut-scaled``, ``dp11``, ``dp202``, ``static``, ``tree``, ``saa``,
    ``moments``, ``opt``) on ``plant``, built exactly as ``mpclab control``
    builds it from the flags of the same names.

    Problem: ``sigma`` (one number, or one per state), ``noise_cov`` (n x n),
    ``a``, ``c`` (the thesis' cost; its plants only), ``horizon``, ``u_min``,
    ``u_max`` (one number or one per control, ±inf for none), ``epsilon``,
    ``penalty`` (state constraints). Anything not given is the plant's default.

    ``options``: the controllers' options, the command line's flags with ``_``
    for ``-``: ``init_continuation``, ``tree_robust_horizon``,
    ``tree_weights``, ``tree_beyond``, ``tree_rule``, ``moments_rule``,
    ``moments_tightening``, ``saa_samples``, ``saa_chance``, ``starts``,
    ``dp202_points``, ``static_points``.

    Bad input raises ``ValueError`` with the command line's message.
    """
    flags = _flags(
        dict(
            sigma=sigma,
            a=a,
            c=c,
            horizon=horizon,
            noise_cov=noise_cov,
            u_min=u_min,
            u_max=u_max,
            epsilon=epsilon,
            penalty=penalty,
            **options,
        )
    )
    return Controller(kind, _plant(plant), flags)


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run: ``x`` the states x_0..x_T ((T+1,) for one state,
    else (T+1, n)), ``u`` the controls ((T,) or (T, m)), ``stage_cost`` the
    stage costs g(x_k, u_k) (T,), ``step_time`` each controller call's wall
    time in seconds, ``cost`` the run's cost (stage costs plus the terminal
    cost at x_T)."""

    x: np.ndarray
    u: np.ndarray
    stage_cost: np.ndarray
    step_time: np.ndarray
    cost: float

    @property
    def terminal_cost(self) -> float:
        """The cost at x_T, as the run added it."""
        return self.cost - float(np.sum(self.stage_cost))


def _shape(flat: Sequence[float], width: int) -> np.ndarray:
    a = np.asarray(flat, dtype=np.float64)
    return a if width == 1 else a.reshape(-1, width)


def closed_loop(ctl: Controller, x0: Any, noise: Any) -> Trajectory:
    """Runs ``ctl`` in closed loop from ``x0`` on the given noise
    ``w_0..w_{T-1}`` (shape (T,) for one state, else (T, n), already scaled):
    ``x_{k+1} = f(x_k, u_k) + w_k``, the library's closed loop itself."""
    n = ctl.states
    x0 = [float(v) for v in np.ravel(np.asarray(x0, dtype=np.float64))]
    w = np.ascontiguousarray(noise, dtype=np.float64)
    if n > 1 and w.ndim == 2 and w.shape[1] != n:
        raise ValueError(f"invalid noise: shape {w.shape}, expected (T, {n})")
    x, u, g, t, cost = ctl._closed_loop(x0, w.ravel())
    return Trajectory(
        x=_shape(x, n),
        u=_shape(u, ctl.controls),
        stage_cost=np.asarray(g, dtype=np.float64),
        step_time=np.asarray(t, dtype=np.float64),
        cost=float(cost),
    )


def noise(
    plant: Union[str, Plant] = "sine",
    *,
    sigma: Any = None,
    noise_cov: Any = None,
    seed: int = 1,
    x0_index: int = 0,
    run: int = 0,
    steps: Optional[int] = None,
) -> np.ndarray:
    """The common random numbers of ``mpclab bench --seed SEED``: the noise
    of run ``run`` from the ``x0_index``-th initial state, ``steps`` steps
    (the plant's episode length by default), shape (T,) for one state, else
    (T, n). A closed loop on it is the one the benchmark simulates."""
    p = _plant(plant)
    flags = _flags(dict(sigma=sigma, noise_cov=noise_cov))
    steps = p.steps if steps is None else operator.index(steps)
    w = _mpclab._noise(p, flags, operator.index(seed), operator.index(x0_index), operator.index(run), steps)
    return w if p.states == 1 else w.reshape(-1, p.states)


# Per-controller fields of the report that hold one number per controller.
_PER_CONTROLLER = (
    "fallbacks",
    "halved_steps",
    "out_of_range",
    "runs",
    "relative_time",
    "thesis_relative_time",
    "infeasible",
)
# Per-controller fields with one entry per initial state.
_PER_X0 = (
    "mean_cost",
    "stderr",
    "u0",
    "gap_to_opt_pct",
    "gap_to_opt_stderr_pct",
    "bound_active_share",
)


def _array(values: Iterable[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


class BenchReport(dict):
    """The report of ``mpclab bench`` as a dict of numpy arrays.

    Top level as in the JSON report (``plant``, ``sigma``, ``horizon``,
    ``steps``, ``runs``, ``seed``, ``threads``, ``elapsed_s``, ...), ``x0`` an
    array ((k,) or (k, n)), ``controllers`` the names in report order, and
    every per-controller field stacked over the controllers: ``mean_cost``,
    ``stderr``, ``gap_to_opt_pct``, ... of shape (controllers, k), ``u0`` of
    (controllers, k) or (controllers, k, m), ``fallbacks``, ``runs_per_controller``,
    ``relative_time``, ... of shape (controllers,) (NaN where the JSON has
    null). ``json`` is the JSON report itself, exactly as
    ``mpclab bench --out`` writes it.
    """

    json: Dict[str, Any]

    def __init__(self, text: str) -> None:
        raw = json.loads(text)
        super().__init__()
        self.json = raw
        ctls = raw["controllers"]
        for k, v in raw.items():
            if k != "controllers":
                self[k] = v
        self["x0"] = np.asarray(raw["x0"], dtype=np.float64)
        self["controllers"] = tuple(c["name"] for c in ctls)
        for f in _PER_X0:
            if any(c.get(f) is not None for c in ctls):
                nx = len(raw["x0"])
                self[f] = np.array(
                    [
                        np.full(nx, np.nan) if c.get(f) is None else np.asarray(c[f], dtype=np.float64)
                        for c in ctls
                    ]
                )
        for f in _PER_CONTROLLER:
            if any(f in c for c in ctls):
                key = "runs_per_controller" if f == "runs" else f
                self[key] = _array(c.get(f) for c in ctls)
        times = [c.get("step_time_s") for c in ctls]
        fields = sorted({k for t in times if t for k in t})
        for k in fields:
            self[f"step_time_{k}"] = _array(None if t is None else t.get(k) for t in times)

    def controller(self, name: str) -> Dict[str, Any]:
        """One controller's entry of the JSON report."""
        for c in self.json["controllers"]:
            if c["name"] == name:
                return c
        raise KeyError(name)

    def to_pandas(self) -> Any:
        """One row per (controller, initial state): controller, x0 (x0_0,
        x0_1, ... for several states), mean_cost, stderr, u0 (u0_0, ...), the
        gaps to opt where opt ran, and the controller's runs and fallbacks.
        Needs pandas."""
        try:
            import pandas as pd
        except ImportError as e:  # pragma: no cover - depends on the machine
            raise ImportError("BenchReport.to_pandas needs pandas (pip install pandas)") from e
        x0 = self["x0"]
        rows = []
        for i, name in enumerate(self["controllers"]):
            for j in range(len(x0)):
                row: Dict[str, Any] = {"controller": name}
                if x0.ndim == 1:
                    row["x0"] = x0[j]
                else:
                    row.update({f"x0_{d}": v for d, v in enumerate(x0[j])})
                for f in _PER_X0:
                    if f not in self:
                        continue
                    v = self[f][i][j]
                    if np.ndim(v) == 0:
                        row[f] = float(v)
                    else:
                        row.update({f"{f}_{d}": float(e) for d, e in enumerate(v)})
                row["runs"] = int(self["runs_per_controller"][i])
                row["fallbacks"] = int(self["fallbacks"][i])
                rows.append(row)
        return pd.DataFrame(rows)


def _x0_text(x0: Any, n: int) -> Optional[str]:
    if x0 is None or isinstance(x0, str):
        return x0
    a = np.asarray(x0, dtype=np.float64)
    if n == 1:
        return ",".join(_number(v) for v in a.ravel())
    a = a.reshape(-1, n)
    return ",".join("[" + ",".join(_number(v) for v in row) + "]" for row in a)


def bench(
    plant: Union[str, Plant] = "sine",
    controllers: Union[str, Sequence[str]] = "all",
    sigma: Any = None,
    runs: int = 2000,
    seed: int = 1,
    threads: Optional[int] = None,
    *,
    x0: Any = None,
    steps: Optional[int] = None,
    dp202_runs: Optional[int] = None,
    modern_runs: Optional[int] = None,
    **options: Any,
) -> BenchReport:
    """``mpclab bench``: every controller of ``controllers`` (a list, a
    comma-separated string or ``all``) on ``plant`` in closed loop, ``runs``
    Monte-Carlo runs per initial state (``x0``, default the plant's) on the
    common random numbers of ``seed``, then the timing pass. The problem's
    and controllers' keyword arguments are those of :func:`controller`.

    Runs on ``threads`` worker threads (default: every core) with the GIL
    released; Ctrl-C stops the workers between runs and raises
    ``KeyboardInterrupt``. Returns the report as a :class:`BenchReport`.
    """
    p = _plant(plant)
    if not isinstance(controllers, str):
        controllers = ",".join(controllers)
    flags = _flags(dict(sigma=sigma, **options))
    opt_int = lambda v: None if v is None else operator.index(v)  # noqa: E731
    text = _mpclab._bench(
        p,
        flags,
        _x0_text(x0, p.states),
        operator.index(runs),
        opt_int(steps),
        operator.index(seed),
        controllers,
        opt_int(threads),
        opt_int(dp202_runs),
        opt_int(modern_runs),
    )
    return BenchReport(text)
