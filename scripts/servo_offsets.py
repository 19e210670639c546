#!/usr/bin/env python3
"""Does an arm stop short of its target or overshoot it? Reads a `vservo bench servo --json` report
and fits, per method and arm, each final signed offset component (the pad in its target pad's
frame: dx mm, dy mm, drz deg) on the same component of the initial offset, by least squares with
an intercept. A positive slope means the arm ends on the side it started from (stops short), a
negative one that it ends beyond the target (overshoots).

    python3 scripts/servo_offsets.py out.json
"""

import json
import sys

COMPONENTS = ("dx mm", "dy mm", "drz deg")


def fit(xs, ys):
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    syy = sum((y - my) ** 2 for y in ys)
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys))
    slope = sxy / sxx if sxx > 0 else float("nan")
    corr = sxy / (sxx * syy) ** 0.5 if sxx > 0 and syy > 0 else float("nan")
    return slope, my - slope * mx, corr


def main(path):
    with open(path) as f:
        report = json.load(f)
    print(f"{path}: {report['episodes']} episodes, seed {report['seed']}, "
          f"cnn_target {report.get('cnn_target', '?')}")
    print("| method | arm | component | slope | intercept | corr |")
    print("|---|---|---|---|---|---|")
    for name, method in sorted(report["methods"].items()):
        episodes = method["episodes"]
        for arm, arm_name in enumerate("AB"):
            for k, comp in enumerate(COMPONENTS):
                xs = [e["initial_offset"][arm][k] for e in episodes]
                ys = [e["final_offset"][arm][k] for e in episodes]
                slope, intercept, corr = fit(xs, ys)
                print(f"| {name} | {arm_name} | {comp} | {slope:+.3f} | {intercept:+.3f} | {corr:+.2f} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: servo_offsets.py BENCH_SERVO_JSON")
    main(sys.argv[1])
