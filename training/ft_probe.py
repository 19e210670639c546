"""How much of the rz difference the force/torque alone tells, on the pairs a servo run sees.

In a servo run the target is the flat cloth at the press pose. Each press-down episode of a
`vservo collect` dataset starts with that capture, so its later captures paired with the first one
are (current -> flat target) pairs. This fits, per arm, a least-squares linear model of the rz
difference (target - current) on the current wrenches of both arms (and, as an upper bound, also on
the true x-y differences of both arms) and prints its mean absolute error next to the spread of the
labels, over all such pairs and over those within 2.5 deg.

    .venv/bin/python training/ft_probe.py DATA/seed1 DATA/seed2 ...
"""

from __future__ import annotations

import sys

import numpy as np

import dataset as ds


def pairs_to_first_capture(dirs: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(wrenches [n, 12], x-y differences mm [n, 4], rz differences deg [n, 2])."""
    w, dxy, drz = [], [], []
    for path in dirs:
        d = ds.load(path)
        if not d.states:
            raise SystemExit(f"{path}: no per-episode capture states in this dataset format")
        for states in d.states.values():
            _, p0, _ = states[0]
            for _, p, f in states[1:]:
                dl = p0 - p
                w.append(np.asarray(f).ravel())
                dxy.append(dl[:, :2].ravel() * 1e3)
                drz.append(np.degrees(ds.wrap_angle(dl[:, 5])))
    return np.array(w), np.array(dxy), np.array(drz)


def fit_mae(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x = np.c_[x, np.ones(len(x))]
    coef = np.linalg.lstsq(x, y, rcond=None)[0]
    return np.abs(y - x @ coef).mean(0)


def main(dirs: list[str]) -> None:
    w, dxy, drz = pairs_to_first_capture(dirs)
    for name, keep in [("all", np.ones(len(drz), bool)), ("|rz| < 2.5 deg", (np.abs(drz) < 2.5).all(1))]:
        y = drz[keep]
        print(f"{name}: {keep.sum()} pairs; rz label mean |.| A {np.abs(y[:, 0]).mean():.2f}, B {np.abs(y[:, 1]).mean():.2f} deg")
        a = fit_mae(w[keep], y)
        b = fit_mae(np.c_[w[keep], dxy[keep]], y)
        print(f"  linear in both wrenches: MAE A {a[0]:.2f}, B {a[1]:.2f} deg")
        print(f"  linear in both wrenches and the true x-y differences: MAE A {b[0]:.2f}, B {b[1]:.2f} deg")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
