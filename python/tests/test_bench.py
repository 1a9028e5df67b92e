"""bench is `mpclab bench`'s report; closed_loop, noise and Env reproduce
its closed loops on the common random numbers."""

import json

import numpy as np
import pytest

import mpclab

# The keys whose values depend on the machine, not on the seed (report.rs).
TIMING = {"step_time_s", "relative_time", "elapsed_s", "threads", "timing_states"}


def strip(report):
    out = {k: v for k, v in report.items() if k not in TIMING}
    out["controllers"] = [{k: v for k, v in c.items() if k not in TIMING} for c in report["controllers"]]
    return out


def cli_report(cli, tmp_path, *args):
    out = tmp_path / "report.json"
    cli("bench", "--quiet", "--out", str(out), *args)
    return json.loads(out.read_text())


@pytest.mark.parametrize(
    "plant,controllers,sigma,runs,seed,extra,kwargs",
    [
        ("sine", "init,spline,static,tree,saa,opt", "0.2", 6, 7, [], {}),
        ("shifted-sine", "init,spline-ut,dp11,moments", "3", 5, 2, ["--x0=-4,0,4", "--steps", "6"], dict(x0=[-4, 0, 4], steps=6)),
        ("reactor", "init,tree", "0.002", 3, 1, ["--steps", "4", "--modern-runs", "2"], dict(steps=4, modern_runs=2)),
    ],
)
def test_bench_is_the_command_lines_report(cli, tmp_path, plant, controllers, sigma, runs, seed, extra, kwargs):
    want = cli_report(
        cli, tmp_path, "--plant", plant, "--controllers", controllers, "--sigma", sigma,
        "--runs", str(runs), "--seed", str(seed), "--threads", "2", *extra,
    )
    got = mpclab.bench(plant, controllers.split(","), float(sigma), runs=runs, seed=seed, threads=1, **kwargs)
    assert strip(got.json) == strip(want)
    assert got["controllers"] == tuple(controllers.split(","))
    names = list(got["controllers"])
    for i, c in enumerate(want["controllers"]):
        assert names[i] == c["name"]
        assert np.array_equal(got["mean_cost"][i], np.asarray(c["mean_cost"]))
        assert np.array_equal(got["stderr"][i], np.asarray(c["stderr"]))
        assert got["runs_per_controller"][i] == c["runs"]
    assert got["x0"].shape[0] == len(want["x0"])


def test_to_pandas():
    pd = pytest.importorskip("pandas")
    rep = mpclab.bench("sine", "init,spline", 0.2, runs=3, seed=1, threads=1, x0=[-1, 1])
    df = rep.to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == 4
    assert list(df["controller"]) == ["init", "init", "spline", "spline"]
    assert df["mean_cost"].tolist() == rep["mean_cost"].ravel().tolist()


def welford(costs):
    n, mean, m2 = 0, 0.0, 0.0
    for x in costs:
        n += 1
        d = x - mean
        mean += d / n
        m2 += d * (x - mean)
    return mean, np.sqrt(m2 / (n - 1) / n)


@pytest.mark.parametrize("plant,kind", [("sine", "spline"), ("shifted-sine", "tree"), ("reactor", "init")])
def test_env_and_closed_loop_reproduce_the_command_lines_runs(cli, tmp_path, plant, kind):
    runs, seed, steps = 3, 5, 4
    p = mpclab.plant(plant)
    want = cli_report(
        cli, tmp_path, "--plant", plant, "--controllers", kind, "--runs", str(runs),
        "--seed", str(seed), "--steps", str(steps), "--threads", "1",
    )["controllers"][0]
    ctl = mpclab.controller(kind, p)
    env = mpclab.Env(p, seed=seed, steps=steps)
    k = len(p.x0.reshape(len(p.x0), -1))
    env_costs = np.zeros((runs, k))
    loop_costs = np.zeros((runs, k))
    for e in range(runs * k):
        obs, info = env.reset()
        m, i = info["run"], info["x0_index"]
        assert (m, i) == (e // k, e % k)
        total = 0.0
        done = False
        while not done:
            obs, reward, done, truncated, info = env.step(ctl(obs if p.states > 1 else obs[0]))
            total += reward
            assert not truncated
        env_costs[m, i] = info["cost"]
        assert np.isclose(-total, info["cost"], rtol=1e-12)
        w = mpclab.noise(p, seed=seed, x0_index=i, run=m, steps=steps)
        traj = mpclab.closed_loop(ctl, p.x0[i], w)
        loop_costs[m, i] = traj.cost
        assert traj.stage_cost.shape == (steps,)
    assert np.array_equal(env_costs, loop_costs)
    for i in range(k):
        mean, se = welford(env_costs[:, i])
        assert mean == want["mean_cost"][i]
        assert np.isclose(se, want["stderr"][i], rtol=1e-12)
    assert [ctl(x) for x in p.x0] == [u if np.ndim(u) == 0 else u[0] for u in want["u0"]]


def test_env_spaces_and_episode_end():
    env = mpclab.Env("sine-bounded", 0.2, seed=3)
    obs, info = env.reset(options={"x0_index": 1, "run": 2})
    assert obs.shape == (1,) and info == {"x0_index": 1, "run": 2, "k": 0}
    for k in range(env.steps):
        obs, r, done, trunc, info = env.step(5.0)
        assert info["u"] == 0.5  # held inside the plant's bounds
        assert done == (k == env.steps - 1)
    assert "terminal_cost" in info
    with pytest.raises(RuntimeError):
        env.step(0.0)


def test_env_passes_gymnasiums_checker():
    gym = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    for plant in ("sine", "reactor"):
        env = mpclab.Env(plant, seed=1)
        assert isinstance(env, gym.Env)
        check_env(env, skip_render_check=True)
