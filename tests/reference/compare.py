#!/usr/bin/env python3
"""Checks that freshly generated reference outputs equal the stored ones.

Usage: compare.py STORED_DIR FRESH_DIR [--tol 1e-10]

Every `*.json` file of STORED_DIR must exist in FRESH_DIR with the same
structure (keys, list lengths, strings, booleans, integers) and every float
within TOL * max(1, |stored|). The default 1e-10 is a hundred times tighter
than the tightest tolerance the Rust tests apply to these numbers (1e-9 for
`static`), so a stored file that passes here cannot change a test's verdict,
while the rounding of another BLAS build (about 1e-15 relative) passes.
Exits 1, listing the first differences, when anything differs.

Two kinds of numbers are compared differently, because they are not
reproducible across machines however the reference is written:
* an entry (a result or a run) in which init's continuation needed a safeguard
  in either file (`halvings`, `fallbacks` > 0): there the path is close to a
  fold and the root reached changes under perturbations of 1e-12 (the
  rounding of numpy's vectorised sin/exp differs between CPUs with and without
  AVX-512), so only its structure and its non-numeric fields are compared; the
  Rust tests do not compare such entries either (tests/reference_custom.rs);
* `stationarity_residual`: the residual of an iterate that met the Newton
  tolerance 1e-8; both must be below it;
* `multistart_path_sensitive` (vector_ref.py's init): which of several local
  minima each random start of sine-chain ends in changes with the last bit of
  numpy's sin and exp; it is not compared (the stable summary beside it is).
"""

#: Newton's tolerance on the stationarity residual.
NEWTON_TOL = 1e-8

import argparse
import json
import os
import sys


def safeguarded(entry):
    """Whether init's continuation needed a safeguard in this entry."""
    return any(isinstance(entry.get(k), int) and not isinstance(entry.get(k), bool)
               and entry[k] > 0 for k in ("halvings", "fallbacks", "global_fallbacks"))


def walk(a, b, path, tol, out, stats):
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or a is None:
        if a != b:
            out.append(f"{path}: stored {a!r}, fresh {b!r}")
        return
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if isinstance(a, int) and isinstance(b, int):
            if a != b:
                out.append(f"{path}: stored {a}, fresh {b}")
            return
        d = abs(float(a) - float(b))
        scale = max(1.0, abs(float(a)))
        stats["numbers"] += 1
        stats["max_rel"] = max(stats["max_rel"], d / scale)
        if d > tol * scale:
            out.append(f"{path}: stored {a!r}, fresh {b!r} (difference {d:.3e})")
        return
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            out.append(f"{path}: keys differ: stored {sorted(a)}, fresh {sorted(b)}")
            return
        if safeguarded(a) or safeguarded(b):
            stats["path_sensitive"] += 1
            for k in a:
                if isinstance(a[k], str) and a[k] != b[k]:
                    out.append(f"{path}.{k}: stored {a[k]!r}, fresh {b[k]!r}")
            return
        for k in a:
            if k == "multistart_path_sensitive":
                stats["path_sensitive"] += 1
                continue
            if k == "stationarity_residual":
                for v, which in ((a[k], "stored"), (b[k], "fresh")):
                    if not (isinstance(v, (int, float)) and v < NEWTON_TOL):
                        out.append(f"{path}.{k}: {which} {v!r} is not below {NEWTON_TOL:g}")
                continue
            walk(a[k], b[k], f"{path}.{k}", tol, out, stats)
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: stored {len(a)} entries, fresh {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            walk(x, y, f"{path}[{i}]", tol, out, stats)
        return
    out.append(f"{path}: stored {type(a).__name__}, fresh {type(b).__name__}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stored")
    ap.add_argument("fresh")
    ap.add_argument("--tol", type=float, default=1e-10)
    args = ap.parse_args()
    names = sorted(n for n in os.listdir(args.stored) if n.endswith(".json"))
    if not names:
        sys.exit(f"compare.py: no .json files in {args.stored}")
    fresh_names = sorted(n for n in os.listdir(args.fresh) if n.endswith(".json"))
    out = []
    if names != fresh_names:
        out.append(f"files differ: stored {names}, fresh {fresh_names}")
    stats = {"numbers": 0, "max_rel": 0.0, "path_sensitive": 0}
    for n in names:
        fresh = os.path.join(args.fresh, n)
        if not os.path.exists(fresh):
            continue
        with open(os.path.join(args.stored, n)) as f:
            a = json.load(f)
        with open(fresh) as f:
            b = json.load(f)
        walk(a, b, n, args.tol, out, stats)
    print(f"reference outputs: {len(names)} files, {stats['numbers']} numbers, "
          f"largest relative difference {stats['max_rel']:.2e} (tolerance {args.tol:g}); "
          f"{stats['path_sensitive']} path-sensitive entries compared by structure only")
    if out:
        print(f"{len(out)} differences between {args.stored} and {args.fresh}:")
        for line in out[:40]:
            print("  " + line)
        if len(out) > 40:
            print(f"  ... and {len(out) - 40} more")
        print("If the reference changed on purpose, regenerate the stored files with\n"
              "  target/ci-venv/bin/python tests/reference/mpc_ref.py generate\n"
              "  target/ci-venv/bin/python tests/reference/vector_ref.py generate")
        sys.exit(1)


if __name__ == "__main__":
    main()
