#!/usr/bin/env python3
"""What the CNN law's target could be made of: reads a `vservo bench servo --frames --json` report
and, per model method, prints
  1. the network's rz error against the truth binned by the true remaining |rz| (its component
     along the truth: negative means it under-reads the remaining offset), and
  2. for a few ways of combining an episode's target estimates `r(t_image) + delta` (the mean of
     all, of a time window, weighted, the median), the error each would leave at the end of the
     window: the mean of the frames' (network - truth), as `gains.cnn_target = "mean"` does.
The second is a screen on the recorded trajectories (the loop would move differently under another
estimator), not a closed-loop result: confirm a candidate with `bench servo --config`.

    python3 scripts/frame_errors.py out.json
"""

import json
import sys
import statistics as st

TOL_MM, TOL_DEG = 0.5, 0.5


def rows_by_arm(episode):
    arms = ([], [])
    for r in episode["frames"]:
        arms[int(r[1])].append(r)
    return arms


def combine(rows, weight):
    """Weighted mean of (network - truth) per component [x mm, y mm, rz deg] over the rows."""
    ws = [weight(r) for r in rows]
    tot = sum(ws)
    if tot <= 0:
        return None
    return [sum(w * (r[5 + k] - r[2 + k]) for w, r in zip(ws, rows)) / tot for k in range(3)]


def median_err(rows):
    return [st.median(r[5 + k] - r[2 + k] for r in rows) for k in range(3)]


ESTIMATORS = {
    "mean of all (shipped \"mean\")": lambda rows: combine(rows, lambda r: 1.0),
    "last 5 frames (~\"latest\")": lambda rows: combine(rows[-5:], lambda r: 1.0),
    "mean, t < 0.5 s": lambda rows: combine(rows, lambda r: float(r[0] < 0.5)),
    "mean, t < 1 s": lambda rows: combine(rows, lambda r: float(r[0] < 1.0)),
    "mean, t >= 1 s": lambda rows: combine(rows, lambda r: float(r[0] >= 1.0)),
    "weight abs(delta_rz)": lambda rows: combine(rows, lambda r: abs(r[7]) + 1e-3),
    "weight exp(-t / 1 s)": lambda rows: combine(rows, lambda r: 2.718281828 ** (-r[0])),
    "median": median_err,
}


def main(path):
    with open(path) as f:
        report = json.load(f)
    for name, m in report["methods"].items():
        eps = [e for e in m["episodes"] if e.get("frames")]
        if not eps:
            continue
        print(f"## {name}: {len(eps)} episodes with frames\n")
        print("| true remaining rz, deg | frames | network error along the truth, deg (mean) | mean abs error, deg |")
        print("|---|---|---|---|")
        edges = [0, 0.1, 0.25, 0.5, 1, 2, 3, 6]
        for lo, hi in zip(edges, edges[1:]):
            sel = [r for e in eps for r in e["frames"] if lo <= abs(r[4]) < hi]
            if sel:
                along = sum((r[7] - r[4]) * (1 if r[4] >= 0 else -1) for r in sel) / len(sel)
                mae = sum(abs(r[7] - r[4]) for r in sel) / len(sel)
                print(f"| [{lo}, {hi}) | {len(sel)} | {along:+.3f} | {mae:.3f} |")
        print("\n| target from | both arms within 0.5 mm, 0.5 deg | within 0.5 deg | median rz error, deg | p95 |")
        print("|---|---|---|---|---|")
        for label, est in ESTIMATORS.items():
            ok = ok_rz = 0
            rz = []
            for e in eps:
                errs = [est(rows) for rows in rows_by_arm(e)]
                if any(x is None for x in errs):
                    continue
                ok_rz += all(abs(x[2]) <= TOL_DEG for x in errs)
                ok += all(abs(x[2]) <= TOL_DEG and (x[0] ** 2 + x[1] ** 2) ** 0.5 <= TOL_MM for x in errs)
                rz += [abs(x[2]) for x in errs]
            rz.sort()
            p95 = rz[min(len(rz) - 1, int(0.95 * len(rz)))]
            print(f"| {label} | {ok / len(eps):.2f} | {ok_rz / len(eps):.2f} | {st.median(rz):.3f} | {p95:.3f} |")
        print()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
