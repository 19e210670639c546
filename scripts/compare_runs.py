#!/usr/bin/env python3
"""Do two servo runs differ beyond chance? Reads two `vservo bench servo --json` reports of the same
episodes (same seed and episode count) and compares one method of each, episode by episode: the
success of each, the discordant episodes (A succeeds where B fails, and the reverse) and the exact
two-sided McNemar p-value on them (the binomial test of the discordant split against 1/2).

    python3 scripts/compare_runs.py A.json B.json [--method-a cnn] [--method-b cnn]
"""

import argparse
import json
import math
import sys


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact p of b successes in b + c fair coin flips."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


def outcomes(path: str, method: str) -> tuple[dict, list[bool]]:
    with open(path) as f:
        report = json.load(f)
    if method not in report["methods"]:
        sys.exit(f"{path}: no method {method!r}; it has {sorted(report['methods'])}")
    return report, [bool(e["converged"]) for e in report["methods"][method]["episodes"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--method-a", default="cnn")
    ap.add_argument("--method-b", default="cnn")
    args = ap.parse_args()
    ra, a = outcomes(args.a, args.method_a)
    rb, b = outcomes(args.b, args.method_b)
    for key in ("seed", "episodes", "scenario"):
        if ra.get(key) != rb.get(key):
            sys.exit(f"{args.b}: {key} = {rb.get(key)!r}, expected {ra.get(key)!r} as in {args.a} (the same episodes)")
    only_a = sum(x and not y for x, y in zip(a, b))
    only_b = sum(y and not x for x, y in zip(a, b))
    print(f"A {args.a} [{args.method_a}]: {sum(a)} of {len(a)} succeed")
    print(f"B {args.b} [{args.method_b}]: {sum(b)} of {len(b)} succeed")
    print(f"A succeeds where B fails: {only_a}; B where A fails: {only_b}; exact McNemar p = {mcnemar_exact(only_a, only_b):.3g}")


if __name__ == "__main__":
    main()
