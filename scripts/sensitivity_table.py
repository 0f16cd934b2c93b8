"""Per-mode step AUPR and per-variation episode false-alarm rate from benchmark score files.

Usage: python scripts/sensitivity_table.py "RUN/scores/*.npz" [...]  (docs/sensitivity.md)

A failure mode's AUPR pools its episodes with every nominal and benign episode; "all" pools
everything. FAR is the share of a benign variation's (or nominal) episodes with an alarm at
the benchmark's calibrated threshold (the score file's ``alarm`` column).
"""

import glob
import os
import sys

import numpy as np
from sklearn.metrics import average_precision_score


def load(path):
    z = np.load(path, allow_pickle=False)
    mode = np.array(["-".join(e.split("-")[2:]) for e in z["episode_id"]])
    return z, mode


def rows(paths):
    """``({row: {column: value}}, columns)``: per-mode AUPR and FAR of each score file."""
    rows: dict[str, dict[str, float]] = {}
    cols = []
    for p in paths:
        z, mode = load(p)
        name = os.path.basename(p)[:-4]
        cols.append(name)
        ei = z["episode_index"]
        ep_is_fail = np.array([f not in ("nominal", "") for f in z["failure"]])
        smode = mode[ei]
        is_fail_ep = ep_is_fail[ei]
        benign = ~is_fail_ep
        rows.setdefault("all", {})[name] = average_precision_score(z["label"], z["score"])
        for m in sorted(set(smode[is_fail_ep])):
            sel = benign | (smode == m)
            rows.setdefault(m, {})[name] = average_precision_score(z["label"][sel], z["score"][sel])
        for m in sorted(set(smode[benign])):
            eps = np.unique(ei[smode == m])
            far = np.mean([z["alarm"][z["episode_index"] == e].any() for e in eps])
            rows.setdefault(f"FAR {m}", {})[name] = far
    return rows, cols


def table(paths):
    rows_, cols = rows(paths)
    print("| mode | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for r, d in rows_.items():
        print(f"| {r} | " + " | ".join(f"{d.get(c, float('nan')):.2f}" for c in cols) + " |")


if __name__ == "__main__":
    paths = []
    for a in sys.argv[1:]:
        paths += sorted(glob.glob(a))
    table(paths)
