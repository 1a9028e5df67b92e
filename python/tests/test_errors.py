"""Bad input raises ValueError with the command line's message."""

import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import mpclab
from conftest import cli_error


@pytest.mark.parametrize(
    "call,args",
    [
        (lambda: mpclab.controller("nope", "sine"), ["control", "--controller", "nope", "--x=1"]),
        (lambda: mpclab.plant("nope"), ["control", "--plant", "nope", "--x=1"]),
        (lambda: mpclab.controller("spline", "sine", sigma=-0.1), ["control", "--sigma=-0.1", "--controller", "spline", "--x=1"]),
        (lambda: mpclab.controller("spline", "sine", horizon=13), ["control", "--horizon", "13", "--controller", "spline", "--x=1"]),
        (lambda: mpclab.controller("tree", "reactor", a=2.0), ["control", "--plant", "reactor", "--a", "2", "--controller", "tree", "--x=0.3,0.01"]),
        (lambda: mpclab.controller("tree", "sine", tree_robust_horizon=9), ["control", "--controller", "tree", "--tree-robust-horizon", "9", "--x=1"]),
        (lambda: mpclab.controller("tree", "sine", tree_weights="heavy"), ["control", "--controller", "tree", "--tree-weights", "heavy", "--x=1"]),
        (lambda: mpclab.controller("init", "sine", u_min=[1, 2]), ["control", "--u-min", "1,2", "--x=1"]),
        (lambda: mpclab.controller("opt", "sine", sigma=[0.2, 0.3]), ["control", "--sigma", "0.2,0.3", "--controller", "opt", "--x=1"]),
        (lambda: mpclab.controller("init", "sine", epsilon=0.1), ["control", "--epsilon", "0.1", "--x=1"]),
        (lambda: mpclab.bench("sine", "init", runs=1), ["bench", "--controllers", "init", "--runs", "1"]),
        (lambda: mpclab.bench("sine", ["init", "init"], runs=4), ["bench", "--controllers", "init,init", "--runs", "4"]),
        (lambda: mpclab.bench("sine", "init", runs=4, threads=0), ["bench", "--controllers", "init", "--runs", "4", "--threads", "0"]),
    ],
)
def test_value_error_with_the_command_lines_message(call, args):
    want = cli_error(*args)
    with pytest.raises(ValueError) as e:
        call()
    assert str(e.value) == want


def test_bad_states_and_options():
    ctl = mpclab.controller("spline", "sine")
    with pytest.raises(ValueError, match="invalid x"):
        ctl([1.0, 2.0])
    with pytest.raises(ValueError, match="must be finite"):
        ctl(float("nan"))
    with pytest.raises(ValueError, match="unknown option 'tree_depth'"):
        mpclab.controller("tree", "sine", tree_depth=2)
    with pytest.raises(ValueError, match="invalid xs"):
        ctl.many(np.zeros((3, 2)))
    with pytest.raises(TypeError):
        mpclab.controller("spline", "sine", horizon=2.5)


def test_ctrl_c_stops_bench_cleanly(tmp_path):
    script = tmp_path / "long_bench.py"
    # A process started in the background by a shell without job control
    # (a CI runner's `cmd &`) inherits SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: the script sets the one an
    # interactive session has, so the test sees mpclab's handling of Ctrl-C.
    script.write_text(
        "import signal, sys, mpclab\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "print('start', flush=True)\n"
        "try:\n"
        "    mpclab.bench('sine', 'spline,dp202', 0.2, runs=1_000_000, seed=1, threads=2)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', flush=True)\n"
        "    sys.exit(3)\n"
    )
    p = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "start"
    time.sleep(1.5)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    try:
        out, err = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("no exit 30 s after SIGINT; its threads:\n" + _stacks_and_kill(p))
    assert p.returncode == 3 and "interrupted" in out, (p.returncode, out, err)
    assert time.monotonic() - t0 < 10


def _stacks_and_kill(p):
    """Every thread's stack of the running process `p` (where gdb is
    installed), then `p` killed: what a hung Ctrl-C was waiting on."""
    stacks = "(gdb not installed)"
    if shutil.which("gdb"):
        r = subprocess.run(
            ["gdb", "-p", str(p.pid), "-batch", "-ex", "thread apply all bt"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        stacks = r.stdout[-20000:]
    p.kill()
    _, err = p.communicate()
    return stacks + "\nstderr:\n" + err[-5000:]
