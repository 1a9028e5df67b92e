"""Type stubs of the compiled module: the Rust library's plants,
controllers, closed loop and Monte-Carlo benchmark (use them through
:mod:`mpclab`)."""

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

_State = Union[float, Sequence[float], npt.NDArray[np.float64]]

class Plant:
    """A plant: ``x+ = f(x, u) + w``, its dimensions, names, initial states
    and noise levels."""

    @staticmethod
    def resolve(name_or_path: str) -> Plant:
        """A built-in plant by name, or a TOML plant file by path (``--plant``)."""
    @staticmethod
    def from_expr(
        f0: str,
        sigma: Union[None, float, Sequence[float]] = None,
        x0: Optional[Sequence[float]] = None,
        name: Optional[str] = None,
    ) -> Plant:
        """The thesis' form ``x+ = f0(x) + u + w`` from an expression in x.
        With one noise level (default 0.2) and no name: the command line's
        ``--f0`` plant ``custom``; ``sigma`` may list several levels (the
        first is the default), ``x0`` the initial states (default -1, -0.8,
        ..., 1)."""
    @staticmethod
    def from_toml(text: str) -> Plant:
        """A plant from the text of a plant file (README, "Your own plant")."""
    @property
    def name(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def formula(self) -> str:
        """f0 for the thesis' form, else the expressions joined with '; '."""
    @property
    def states(self) -> int:
        """n, the number of states."""
    @property
    def controls(self) -> int:
        """m, the number of controls."""
    @property
    def state_names(self) -> List[str]: ...
    @property
    def control_names(self) -> List[str]: ...
    @property
    def thesis_form(self) -> bool:
        """Whether the plant is x+ = f0(x) + u + w (one state, one control)."""
    @property
    def x0(self) -> npt.NDArray[np.float64]:
        """The initial states (the benchmark's default): (k,) or (k, n)."""
    @property
    def noise_levels(self) -> npt.NDArray[np.float64]:
        """sigma per level (levels,), or standard deviations (levels, n)."""
    @property
    def default_sigma(self) -> Union[float, npt.NDArray[np.float64]]:
        """The first noise level."""
    @property
    def horizon(self) -> Optional[int]:
        """The plant's own horizon N (None: 5)."""
    @property
    def steps(self) -> int:
        """The closed-loop steps of an episode (the plant's, else 10)."""
    @property
    def bounds(self) -> List[Tuple[float, float]]:
        """(lo, hi) per control, +-inf for no bound."""
    def f(self, x: _State, u: _State) -> Union[float, npt.NDArray[np.float64]]:
        """f(x, u), the next state without noise."""
    def __eq__(self, other: object) -> bool: ...

class Decision:
    """What ``mpclab control --json`` reports at one state."""

    @property
    def x(self) -> Union[float, npt.NDArray[np.float64]]: ...
    @property
    def u(self) -> Union[float, npt.NDArray[np.float64]]:
        """The first control (a float for one control)."""
    @property
    def value(self) -> Optional[float]:
        """The controller's estimate of the N-step expected cost (init: (4.6))."""
    @property
    def plan(self) -> Optional[npt.NDArray[np.float64]]:
        """init's control sequence U: (N,) or (N, m)."""
    @property
    def solution(self) -> Optional[npt.NDArray[np.float64]]:
        """tree: one control per node in stage order; saa, moments: their U."""
    @property
    def fallbacks(self) -> int:
        """Fallbacks in this call (global minimiser, DP-to-init)."""
    @property
    def halved_steps(self) -> int:
        """Halved continuation steps in this call."""

class Controller:
    """A model predictive controller on one problem, as ``mpclab control``
    builds it (see :func:`mpclab.controller`)."""

    def __init__(self, kind: str, plant: Plant, flags: Optional[Mapping[str, str]] = None) -> None: ...
    def __call__(self, x: _State) -> Union[float, npt.NDArray[np.float64]]:
        """The first control at x: a float for one control, else (m,)."""
    def decide(self, x: _State) -> Decision:
        """u, the value, init's plan and the method's own solution at x."""
    def _many(self, xs: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
    def _closed_loop(
        self, x0: Sequence[float], noise: npt.NDArray[np.float64]
    ) -> Tuple[List[float], List[float], List[float], List[float], float]: ...
    @property
    def name(self) -> str: ...
    @property
    def plant(self) -> Plant: ...
    @property
    def horizon(self) -> int: ...
    @property
    def sigma(self) -> Union[float, npt.NDArray[np.float64]]: ...
    @property
    def noise_cov(self) -> npt.NDArray[np.float64]: ...
    @property
    def states(self) -> int: ...
    @property
    def controls(self) -> int: ...
    @property
    def a(self) -> Optional[float]: ...
    @property
    def c(self) -> Optional[float]: ...

class EnvCore:
    """The plant side of :class:`mpclab.Env`."""

    def __init__(self, plant: Plant, flags: Optional[Mapping[str, str]] = None) -> None: ...
    def reset(self, x0: Sequence[float]) -> None: ...
    def step(self, u: Sequence[float], w: Sequence[float]) -> Tuple[float, float]:
        """(stage cost, the run's cost so far); the state moves to f(x, u) + w."""
    def terminal_cost(self) -> float: ...
    @property
    def x(self) -> List[float]: ...
    @property
    def k(self) -> int: ...
    @property
    def bounds(self) -> List[Tuple[float, float]]: ...
    @property
    def states(self) -> int: ...
    @property
    def controls(self) -> int: ...

def _bench(
    plant: Plant,
    flags: Optional[Mapping[str, str]],
    x0: Optional[str],
    runs: int,
    steps: Optional[int],
    seed: int,
    controllers: str,
    threads: Optional[int],
    dp202_runs: Optional[int],
    modern_runs: Optional[int],
) -> str: ...
def _noise(
    plant: Plant, flags: Optional[Mapping[str, str]], seed: int, x0_index: int, run: int, steps: int
) -> npt.NDArray[np.float64]: ...
def controller_names() -> List[str]:
    """The controllers, in report order."""
def plant_names() -> List[str]:
    """The built-in plants."""
def option_names() -> Tuple[List[str], List[str]]:
    """(the problem's keyword arguments, the controllers' options)."""
