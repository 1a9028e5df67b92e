"""The binding's cost: ``ctl(x)`` against the same call timed in Rust, and
``ctl.many`` over 10^5 states against a Python loop of ``ctl(x)``.

    python python/bench/speed.py [--states 100000]

Prints a Markdown table (the figures of docs/PYTHON.md).
"""

import argparse
import time
import timeit

import numpy as np

import mpclab


def per_call(fn, number):
    # The best of five repeats: the least disturbed by the machine.
    return min(timeit.repeat(fn, number=number, repeat=5)) / number


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--states", type=int, default=100_000)
    args = ap.parse_args()
    print("| controller | Rust call | `ctl(x)` | overhead |")
    print("| --- | ---: | ---: | ---: |")
    cases = [
        ("static", "sine", 0.37),
        ("static", "sine", np.array([0.37])),
        ("init", "sine", 0.37),
        ("dp11", "sine", 0.37),
        ("static", "sine-pair", np.array([0.3, -0.2])),
    ]
    for kind, plant, x in cases:
        ctl = mpclab.controller(kind, plant)
        ctl(x)
        number = 20000 if kind == "static" else 2000
        rust = min(ctl._time_decide(x, number) for _ in range(5))
        py = per_call(lambda: ctl(x), number)
        arg = "a float" if np.ndim(x) == 0 else f"an array of {np.size(x)}"
        print(f"| {kind} on {plant}, x {arg} | {rust * 1e6:.3f} µs | {py * 1e6:.3f} µs | {(py - rust) * 1e9:.0f} ns |")
    print()
    print(f"| controller | `ctl.many` on {args.states} states | Python loop of `ctl(x)` | ratio |")
    print("| --- | ---: | ---: | ---: |")
    xs = np.random.default_rng(1).uniform(-1.5, 1.5, args.states)
    for kind in ("static", "init", "spline"):
        ctl = mpclab.controller(kind, "sine")
        ctl(0.1)
        t0 = time.perf_counter()
        us = ctl.many(xs)
        t_many = time.perf_counter() - t0
        t0 = time.perf_counter()
        loop = [ctl(x) for x in xs]
        t_loop = time.perf_counter() - t0
        assert np.array_equal(us, np.array(loop))
        print(f"| {kind} | {t_many:.3f} s | {t_loop:.3f} s | {t_loop / t_many:.2f} |")


if __name__ == "__main__":
    main()
