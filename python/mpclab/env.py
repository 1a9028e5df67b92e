"""A Gymnasium-style environment on an mpclab problem, so that a learned
policy and the thesis' controllers can be compared on the same noise.

The episodes are the Monte-Carlo runs of ``mpclab bench --seed SEED`` in the
benchmark's order: episode e starts from the plant's initial state
``e % k`` (k initial states) with the noise of run ``e // k``, so a policy
that acts as a controller does reproduces that controller's closed loops
exactly.
"""

from __future__ import annotations

import operator
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from . import _mpclab

try:  # Gymnasium's base class and spaces where it is installed.
    import gymnasium as _gym
    from gymnasium import spaces as _spaces

    _Base: Any = _gym.Env
except ImportError:  # pragma: no cover - depends on the machine
    _gym = None
    _spaces = None
    _Base = object


class Env(_Base):  # type: ignore[misc]
    """``Env(plant, sigma, seed)``: ``reset()`` starts an episode, ``step(u)``
    applies the control ``u`` (a float for one control, else m numbers; held
    inside the problem's bounds), returns ``(observation, reward, terminated,
    truncated, info)``. The observation is the state (an array of n), the
    reward the negative stage cost ``-g(x_k, u_k)``, and the episode
    terminates after ``steps`` steps (the plant's episode length, else 10),
    where the reward also carries the negative terminal cost, so the rewards
    of an episode add up to minus its closed-loop cost.

    ``info``: ``stage_cost``, ``cost`` (the episode's cost so far, with the
    terminal cost once terminated: the library's own sum), ``terminal_cost``
    at the end, ``u`` (the control applied), ``k``, ``x0_index``, ``run``.

    ``reset(seed=s)`` restarts the sequence of episodes on the noise of seed
    ``s``; ``reset(options={"x0_index": i, "run": r})`` picks an episode,
    ``options={"x0": x}`` another initial state (on the noise of the current
    episode's index).
    """

    metadata: Dict[str, Any] = {"render_modes": []}
    render_mode = None

    def __init__(
        self,
        plant: Union[str, "_mpclab.Plant"] = "sine",
        sigma: Any = None,
        seed: int = 1,
        *,
        steps: Optional[int] = None,
        **problem: Any,
    ) -> None:
        from . import _flags, _plant

        self.plant = _plant(plant)
        self._flags = _flags(dict(sigma=sigma, **problem))
        self._core = _mpclab.EnvCore(self.plant, self._flags)
        self.steps = self.plant.steps if steps is None else operator.index(steps)
        self.seed = operator.index(seed)
        self._x0 = np.asarray(self.plant.x0, dtype=np.float64).reshape(-1, self.plant.states)
        self._episode = 0
        self._noise = np.zeros((self.steps, self.plant.states))
        self._info: Dict[str, Any] = {}
        bounds = self._core.bounds
        self._lo = np.array([b[0] for b in bounds])
        self._hi = np.array([b[1] for b in bounds])
        n, m = self.plant.states, self.plant.controls
        if _spaces is not None:
            self.observation_space = _spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
            self.action_space = _spaces.Box(self._lo, self._hi, shape=(m,), dtype=np.float64)

    @property
    def state(self) -> np.ndarray:
        """The current state x_k."""
        return np.asarray(self._core.x, dtype=np.float64)

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        """Starts the next episode (see the class); returns (observation, info)."""
        from . import noise as _noise

        if _gym is not None:
            super().reset(seed=seed)
        if seed is not None:
            self.seed = operator.index(seed)
            self._episode = 0
        options = dict(options or {})
        k = len(self._x0)
        e = self._episode
        i = operator.index(options.get("x0_index", e % k))
        r = operator.index(options.get("run", e // k if "x0_index" not in options else 0))
        if not 0 <= i < k:
            raise ValueError(f"invalid x0_index: {i} (the plant has {k} initial states)")
        x0 = options.get("x0")
        x0 = self._x0[i] if x0 is None else np.ravel(np.asarray(x0, dtype=np.float64))
        w = _noise(self.plant, seed=self.seed, x0_index=i, run=r, steps=self.steps, **self._noise_flags())
        self._noise = np.asarray(w, dtype=np.float64).reshape(self.steps, -1)
        self._core.reset([float(v) for v in x0])
        self._episode += 1
        self._info = {"x0_index": i, "run": r}
        return self.state, {"x0_index": i, "run": r, "k": 0}

    def _noise_flags(self) -> Dict[str, Any]:
        return {k: self._flags[k] for k in ("sigma", "noise_cov") if k in self._flags}

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """Applies the control ``action``; returns (observation, reward,
        terminated, truncated, info)."""
        k = self._core.k
        if k >= self.steps:
            raise RuntimeError("the episode has terminated: call reset()")
        u = np.clip(np.ravel(np.asarray(action, dtype=np.float64)), self._lo, self._hi)
        g, cost = self._core.step([float(v) for v in u], [float(v) for v in self._noise[k]])
        terminated = self._core.k >= self.steps
        info = dict(self._info)
        info.update(k=k, u=u if u.size > 1 else float(u[0]), stage_cost=g)
        reward = -g
        if terminated:
            term = self._core.terminal_cost()
            reward = -(g + term)
            cost = cost + term
            info["terminal_cost"] = term
        info["cost"] = cost
        return self.state, reward, terminated, False, info

    def render(self) -> None:
        return None

    def close(self) -> None:
        return None
