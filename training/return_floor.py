"""What does a model read at the exact press pose after a history of moves?

`vservo collect --fine-moves K` ends every episode's captures exactly at the press pose r_0: the pair
(current = that last capture, target = the flat I_0) has the label zero in pose, but the cloth has
been moved (and may have slipped under a pad) in between. It is meant as the state a converged servo
run ends in, but after Algorithm 1's moves the fabric has usually slipped under a pad (on the shipped
data the fabric label is beyond the tolerance in 81 % of the held-out returns): with the pad label a
model is scored against a pose the image does not show, so this is not a floor; use --label fabric.
For each model, on the held-out episodes of --data (split as `definet.py train` splits them) and on
the training ones, this prints the median and p90 of |rz| and the worst arm's x/y it reads, and the
share of returns where it reads both arms within the success tolerance (0.5 mm, 0.5 deg).

With --label fabric the label of a return is where the fabric says the pad should go: not zero
where the cloth slipped under a pad during the moves. The figures are then of the model's error
against that label (what it reads minus it), and `label_rz_deg_median` / `label_over_tol` say how
far the slips moved it.

    .venv/bin/python training/return_floor.py --models models/definet-small M2... --data DIRS...
"""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np
import torch

import dataset as ds
import definet as dn


def returns(d: ds.Dataset, episodes: np.ndarray, min_captures: int) -> ds.Dataset:
    """The pairs (last capture, first capture) of the episodes with at least `min_captures`."""
    cur, tgt, poses, wr, wt, lab = [], [], [], [], [], []
    for e in episodes:
        st = d.states[int(e)]
        if len(st) < min_captures:
            continue
        (i0, p0, f0), (il, pl, fl) = st[0], st[-1]
        dl = ds.pair_label(d, il, pl, i0, p0)
        cur.append(il)
        tgt.append(i0)
        poses.append(pl)
        wr.append(fl)
        wt.append(f0)
        lab.append(dl)
    s = copy.copy(d)
    s.current, s.target = np.array(cur, dtype=np.int64), np.array(tgt, dtype=np.int64)
    s.poses, s.wrenches, s.delta = np.array(poses), np.array(wr), np.array(lab)
    s.wrenches_target = np.array(wt)
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", required=True, nargs="+", help="model folders (with checkpoint.pt)")
    ap.add_argument("--data", required=True, nargs="+", help="the models' training folders, with --fine-moves ones among them")
    ap.add_argument("--val-frac", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--label", choices=ds.LABELS, default="pad", help="pad: the label of a return is zero; fabric: corrected by the slips (dataset.py)")
    ap.add_argument("--tol-mm", type=float, default=0.5)
    ap.add_argument("--tol-deg", type=float, default=0.5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    d = ds.load_many(args.data, args.label)
    if d.states is None:
        raise SystemExit("--data: these folders keep no per-episode captures (need vservo-collect-v1)")
    tr, va = dn.split_by_episode(d, args.val_frac, args.seed)
    # Algorithm 1 alone gives moves_per_press + 1 captures, a whole fine-moves episode the most; the
    # last episode of a folder may be cut short by --pairs and then does not end at r_0.
    sizes = [len(s) for s in d.states.values()]
    if max(sizes) == min(sizes):
        raise SystemExit(f"--data: no episode has more than {min(sizes)} captures (collect with --fine-moves)")
    models = [(folder, *dn.load_checkpoint(folder)) for folder in args.models]
    out: dict = {}
    for split, idx in (("held_out", va), ("training", tr)):
        s = returns(d, np.unique(d.episode[idx]), max(sizes))
        n = len(s.current)
        if n == 0:
            raise SystemExit(f"--data: no whole fine-moves episode among the {split} ones")
        label_max = [float(np.abs(s.delta[:, :, :2]).max() * 1e3), float(np.degrees(np.abs(s.delta[:, :, 5]).max()))]
        lab_rz = np.abs(np.degrees(s.delta[..., 5]))
        lab_xy = np.abs(s.delta[..., :2]).max(axis=2) * 1e3
        res: dict = {
            "returns": n,
            "label_max_mm_deg": label_max,
            "label_rz_deg_median": np.median(lab_rz, 0).round(3).tolist(),
            "label_over_tol": round(float(((lab_rz.max(1) >= args.tol_deg) | (lab_xy.max(1) >= args.tol_mm)).mean()), 3),
            "models": {},
        }
        for folder, net, spec, _, use_ft in models:
            _, _, err = dn.evaluate(net, s, np.arange(n), spec, use_ft)
            rz = np.abs(np.degrees(err[..., 5]))
            xy = np.abs(err[..., :2]).max(axis=2) * 1e3
            within = (rz.max(1) < args.tol_deg) & (xy.max(1) < args.tol_mm)
            res["models"][folder] = {
                "rz_read_deg_median": np.median(rz, 0).round(3).tolist(),
                "rz_read_deg_p90": np.percentile(rz, 90, 0).round(3).tolist(),
                "xy_read_mm_median": np.median(xy, 0).round(3).tolist(),
                "worst_arm_over_tol_deg": round(float((rz.max(1) >= args.tol_deg).mean()), 3),
                "worst_arm_over_tol_mm": round(float((xy.max(1) >= args.tol_mm).mean()), 3),
                "both_within_tolerance": round(float(within.mean()), 3),
            }
        out[split] = res
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
