"""Shared fixtures: the command line's side of every comparison is the
release binary (``MPCLAB_BIN``, default ``target/release/mpclab``)."""

import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = pathlib.Path(os.environ.get("MPCLAB_BIN", ROOT / "target" / "release" / "mpclab"))


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    if not BIN.exists():
        if os.environ.get("CI"):
            pytest.fail(f"the mpclab binary {BIN} is missing (cargo build --release first)")
        pytest.skip(f"the mpclab binary {BIN} is missing: cargo build --release, or set MPCLAB_BIN")
    p = subprocess.run([str(BIN), *args], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"mpclab {' '.join(args)} failed: {p.stderr}")
    return p


@pytest.fixture(scope="session")
def cli():
    """Runs the binary: ``cli(*args)`` -> CompletedProcess."""
    return _cli


@pytest.fixture(scope="session")
def control_json():
    """``mpclab control --json`` as a dict."""

    def run(*args: str) -> dict:
        return json.loads(_cli("control", "--json", *args).stdout)

    return run


def cli_error(*args: str) -> str:
    """The message of a failing command line, without ``mpclab: error: ``."""
    p = _cli(*args, check=False)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    line = p.stderr.strip()
    prefix = "mpclab: error: "
    assert line.startswith(prefix), line
    return line[len(prefix):]
