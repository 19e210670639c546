#!/usr/bin/env python3
"""The real-time loop against the lockstep benchmark, episode by episode.

    vservo demo --seed S --full-window --out DIR/S        # for S = 0 .. N-1, real time
    vservo bench servo --seed 0 --episodes N --methods cnn --json lock.json
    python3 scripts/realtime_vs_lockstep.py lock.json DIR/0 DIR/1 ...

`bench servo --seed 0` gives episode i the seed i, the seed `vservo demo --seed i` perturbs the
cell with (the same PBVS move, `bench_servo::perturbation`). The two runs are not the same
trajectory: the demo's processes run on the wall clock (real inference latency and rate, the
host's scheduling) where the benchmark steps world, controller and model together with a modelled
12 ms latency. With `--full-window` the demo servos for the whole 7 s as the benchmark does, so the
final errors compare. Per episode this prints both runs' initial and final errors (planar mm,
|rz| deg, worst arm), whether each converged, and the demo's overruns; then the medians, the
success counts, and the signed rz stop-short (final over initial rz, per arm) of both.
"""

import json
import math
import statistics
import sys
from pathlib import Path

TOL_MM = 0.5
TOL_DEG = 0.5


def demo_episode(folder):
    s = json.loads((Path(folder) / "summary.json").read_text())
    if not s.get("full_window"):
        sys.exit(f"{folder}/summary.json: full_window is {s.get('full_window')}; "
                 "expected a run with --full-window (final errors at the end of the window)")
    arms = s["arms"]
    return {
        "seed": s["seed"],
        "initial_mm": [math.hypot(a["initial_error"][0], a["initial_error"][1]) for a in arms],
        "initial_rz": [a["initial_error"][2] for a in arms],
        "final_mm": [math.hypot(a["final_error"][0], a["final_error"][1]) for a in arms],
        "final_rz": [a["final_error"][2] for a in arms],
        "converged": s["converged"],
        "overruns": s["controller_overruns"],
        "corrections": s["corrections_received"],
    }


def bench_episodes(path):
    d = json.loads(Path(path).read_text())
    if d["seed"] != 0:
        sys.exit(f"{path}: seed is {d['seed']}; expected a `bench servo --seed 0` run "
                 "(episode i has seed i only there)")
    out = {}
    for e in d["methods"]["cnn"]["episodes"]:
        out[e["seed"]] = {
            "initial_mm": e["initial_error_mm"],
            # target minus current, as the demo's: the offset is current minus target
            "initial_rz": [-o[2] for o in e["initial_offset"]],
            "final_mm": e["final_error_mm"],
            "final_rz": [-o[2] for o in e["final_offset"]],
            "converged": e["converged"],
        }
    return out


def stop_short(eps):
    """Least-squares slope of the final signed rz on the initial one, over both arms."""
    xs = [i for e in eps for i in e["initial_rz"]]
    ys = [f for e in eps for f in e["final_rz"]]
    sxx = sum(x * x for x in xs)
    return sum(x * y for x, y in zip(xs, ys)) / sxx if sxx > 0 else float("nan")


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    lock = bench_episodes(sys.argv[1])
    pairs = []
    for folder in sys.argv[2:]:
        d = demo_episode(folder)
        if d["seed"] not in lock:
            sys.exit(f"{folder}: seed {d['seed']} is not among {sys.argv[1]}'s episodes "
                     f"(0 .. {max(lock)})")
        pairs.append((d, lock[d["seed"]]))
    print("| seed | initial mm / deg (real time; lockstep) | final mm / deg, real time | "
          "final mm / deg, lockstep | converged (rt / lock) | overruns |")
    print("|---|---|---|---|---|---|")
    for d, b in pairs:
        print(f"| {d['seed']} | {max(d['initial_mm']):.2f} / {max(map(abs, d['initial_rz'])):.2f}; "
              f"{max(b['initial_mm']):.2f} / {max(map(abs, b['initial_rz'])):.2f} | "
              f"{max(d['final_mm']):.3f} / {max(map(abs, d['final_rz'])):.3f} | "
              f"{max(b['final_mm']):.3f} / {max(map(abs, b['final_rz'])):.3f} | "
              f"{'yes' if d['converged'] else 'no'} / {'yes' if b['converged'] else 'no'} | "
              f"{d['overruns']} |")
    rt = [d for d, _ in pairs]
    lk = [b for _, b in pairs]
    for name, eps in (("real time", rt), ("lockstep", lk)):
        worst_mm = [max(e["final_mm"]) for e in eps]
        worst_deg = [max(map(abs, e["final_rz"])) for e in eps]
        conv = sum(e["converged"] for e in eps)
        ends_within = sum(m <= TOL_MM and d <= TOL_DEG for m, d in zip(worst_mm, worst_deg))
        print(f"{name}: converged {conv} of {len(eps)}, ending within the tolerance "
              f"{ends_within}; worst arm's final error, median "
              f"{statistics.median(worst_mm):.3f} mm / {statistics.median(worst_deg):.3f} deg; "
              f"rz stop-short slope {stop_short(eps):+.3f}")
    both = sum(d["converged"] and b["converged"] for d, b in pairs)
    only_rt = sum(d["converged"] and not b["converged"] for d, b in pairs)
    only_lk = sum(b["converged"] and not d["converged"] for d, b in pairs)
    print(f"converged in both {both}, in real time only {only_rt}, in lockstep only {only_lk}")


if __name__ == "__main__":
    main()
