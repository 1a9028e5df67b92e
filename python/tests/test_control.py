"""ctl(x) and ctl.decide(x) are `mpclab control --json`, bit for bit."""

import math

import numpy as np
import pytest

import mpclab

THESIS_PLANTS = ["sine", "shifted-sine"]
ALL = mpclab.controller_names()


def x_arg(x):
    return "--x=" + ",".join(repr(float(v)) for v in np.ravel(x))


def same_rows(py, js):
    if js is None:
        return py is None
    a = np.asarray(js, dtype=float)
    return py is not None and np.array_equal(np.asarray(py), a.reshape(np.shape(py)))


@pytest.mark.parametrize("plant", THESIS_PLANTS)
@pytest.mark.parametrize("kind", ALL)
def test_every_controller_at_the_x0_grid(plant, kind, control_json):
    p = mpclab.plant(plant)
    ctl = mpclab.controller(kind, p)
    for x in p.x0:
        js = control_json("--plant", plant, "--controller", kind, x_arg(x))
        u = ctl(x)
        assert isinstance(u, float)
        assert u == js["u"], (plant, kind, x, u, js["u"])
        d = ctl.decide(float(x))
        assert d.u == js["u"]
        assert d.value == js["value"]
        assert same_rows(d.plan, js["u_sequence"]), (d.plan, js["u_sequence"])
        assert same_rows(d.solution, js.get("solution"))
        assert d.fallbacks == js["fallbacks"] and d.halved_steps == js["halved_steps"]


@pytest.mark.parametrize(
    "kind,flags,cli_flags",
    [
        ("spline", dict(sigma=0.3, a=0.5, c=0.25, horizon=4), ["--sigma", "0.3", "--a", "0.5", "--c", "0.25", "--horizon", "4"]),
        ("tree", dict(tree_robust_horizon=2, tree_weights="equal", tree_beyond="hold"),
         ["--tree-robust-horizon", "2", "--tree-weights", "equal", "--tree-beyond", "hold"]),
        ("saa", dict(saa_samples=16, starts="init,lq"), ["--saa-samples", "16", "--starts", "init,lq"]),
        ("init", dict(init_continuation="fixed", u_min=-0.4, u_max=0.4), ["--init-continuation", "fixed", "--u-min=-0.4", "--u-max", "0.4"]),
    ],
)
def test_options_reach_the_controller(kind, flags, cli_flags, control_json):
    ctl = mpclab.controller(kind, "sine", **flags)
    for x in (-0.9, 0.35, 1.1):
        js = control_json("--plant", "sine", "--controller", kind, *cli_flags, x_arg(x))
        assert ctl(x) == js["u"]


@pytest.mark.parametrize("kind", ["init", "tree", "saa", "moments", "spline"])
def test_a_plant_in_two_dimensions(kind, control_json):
    p = mpclab.plant("reactor")
    ctl = mpclab.controller(kind, p)
    for x in p.x0[:2]:
        js = control_json("--plant", "reactor", "--controller", kind, x_arg(x))
        assert ctl(x) == js["u"][0]
        d = ctl.decide(x)
        assert np.array_equal(d.x, np.asarray(js["x"]))
        assert same_rows(d.plan, js["u_sequence"])


def test_two_controls_give_an_array(control_json):
    ctl = mpclab.controller("init", "sine-pair")
    x = [0.7, -0.4]
    u = ctl(x)
    assert isinstance(u, np.ndarray) and u.shape == (2,)
    js = control_json("--plant", "sine-pair", "--controller", "init", x_arg(x))
    assert np.array_equal(u, np.asarray(js["u"]))
    many = ctl.many(np.array([x, x]))
    assert many.shape == (2, 2) and np.array_equal(many[1], u)


def test_the_inline_plant_is_the_command_lines(control_json):
    p = mpclab.Plant.from_expr("x/2 + sin(x)", sigma=0.3)
    assert p.name == "custom" and p.noise_levels.tolist() == [0.3]
    ctl = mpclab.controller("opt", p)
    js = control_json("--f0", "x/2 + sin(x)", "--sigma", "0.3", "--controller", "opt", "--x=1")
    assert ctl(1.0) == js["u"]
    several = mpclab.Plant.from_expr("sin(3*pi*x/4)", sigma=[0.1, 0.2], x0=[-1, 0, 1])
    assert several.noise_levels.tolist() == [0.1, 0.2]
    assert several.x0.tolist() == [-1.0, 0.0, 1.0]
    assert several.default_sigma == 0.1


def test_many_is_the_same_as_one_at_a_time():
    ctl = mpclab.controller("spline", "sine")
    xs = np.linspace(-1.5, 1.5, 301)
    us = ctl.many(xs)
    assert us.shape == xs.shape
    assert all(u == ctl(x) for u, x in zip(us, xs))
    assert np.array_equal(ctl.many(xs.reshape(-1, 1)), us)
    assert np.array_equal(ctl.many(list(xs[:5])), us[:5])


def test_plant_attributes():
    r = mpclab.plant("reactor")
    assert (r.states, r.controls) == (2, 1)
    assert r.state_names == ["cA", "cB"] and r.control_names == ["u"]
    assert r.x0.ndim == 2 and r.x0.shape[1] == 2
    assert r.noise_levels.shape[1] == 2
    assert r.horizon == 20 and r.bounds == [(10.0, 100.0)]
    s = mpclab.plant("sine")
    assert s.thesis_form and s.default_sigma == 0.2 and s.steps == 10
    assert math.isclose(s.f(0.0, 0.5), 0.5)
    assert "sine" in mpclab.plant_names()


def test_many_on_a_thread_while_another_calls_the_same_controller():
    import threading

    ctl = mpclab.controller("spline", "sine")
    xs = np.linspace(-1, 1, 20_000)
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("many", ctl.many(xs)))
    t.start()
    singles = [ctl(x) for x in xs[:200]]
    t.join(timeout=120)
    assert not t.is_alive()
    assert np.array_equal(out["many"][:200], singles)
