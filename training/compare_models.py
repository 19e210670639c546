"""Do two trained models make the same rz errors? Is what is left in the network or in its inputs?

On the held-out episodes of --data (split as `definet.py train` splits them, seed 0 unless --seed),
for models A and B (both must have been trained on these folders with that split):
- each model's rz MAE per arm, overall and on the pairs within --near-mm and --near-deg;
- the correlation of the two models' signed rz errors, and the rz MAE of the mean of their outputs
  (an ensemble of the two): errors that correlate near 1 and an ensemble no better than either say
  the rest is in the inputs, not in one network (or in the labels: with --label pad, the slip
  between two captures is an error every model that sees only the fabric shares);
- for model A: its rz MAE on --train-pairs training pairs against held out (over-fitting?), the
  correlation of its held-out residual with the label (shrinkage toward zero), and the held-out R^2
  of a least-squares fit of its residual on both arms' wrenches fitted on the training pairs (does
  force/torque hold what the network missed?).

    .venv/bin/python training/compare_models.py --a models/definet-small --b OUT/m_gap --data DIRS...
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import dataset as ds
import definet as dn


def rz_deg(err: np.ndarray) -> np.ndarray:
    """Signed rz error per pair and arm, deg."""
    return np.degrees(ds.wrap_angle(err[..., 5]))


def heldout_r2(x_fit: np.ndarray, y_fit: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """R^2 on (x, y) of a least-squares fit (with intercept) made on (x_fit, y_fit)."""
    coef = np.linalg.lstsq(np.c_[x_fit, np.ones(len(x_fit))], y_fit, rcond=None)[0]
    pred = np.c_[x, np.ones(len(x))] @ coef
    return 1.0 - ((y - pred) ** 2).mean(0) / y.var(0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="model folder (with checkpoint.pt)")
    ap.add_argument("--b", required=True, help="model folder to compare with")
    ap.add_argument("--data", required=True, nargs="+")
    ap.add_argument("--val-frac", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--near-mm", type=float, default=1.0)
    ap.add_argument("--near-deg", type=float, default=1.0)
    ap.add_argument("--train-pairs", type=int, default=4000)
    ap.add_argument("--label", choices=ds.LABELS, default="pad", help="score against the pad or the fabric label (definet.py train --label): errors two models share may be the label's")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    d = ds.load_many(args.data, args.label)
    tr, va = dn.split_by_episode(d, args.val_frac, args.seed)
    lab = d.delta[va]
    near = (np.abs(lab[:, :, :2]).max(axis=(1, 2)) <= args.near_mm * 1e-3) & (
        np.abs(np.degrees(lab[:, :, 5])).max(axis=1) <= args.near_deg
    )
    out: dict = {"label": args.label, "pairs": int(len(va)), "near_pairs": int(near.sum()), "models": {}}
    preds, errs = [], []
    for name, folder in [("a", args.a), ("b", args.b)]:
        net, spec, _, use_ft = dn.load_checkpoint(folder)
        _, p, err = dn.evaluate(net, d, va, spec, use_ft)
        e = rz_deg(err)
        preds.append(p)
        errs.append(e)
        out["models"][name] = {
            "folder": folder,
            "rz_mae_deg": np.abs(e).mean(0).round(3).tolist(),
            "rz_mae_near_deg": np.abs(e[near]).mean(0).round(3).tolist() if near.any() else None,
        }
    corr = lambda x, y: [float(np.corrcoef(x[:, k], y[:, k])[0, 1].round(3)) for k in range(2)]  # noqa: E731
    out["rz_error_correlation"] = corr(errs[0], errs[1])
    if near.any():
        out["rz_error_correlation_near"] = corr(errs[0][near], errs[1][near])
    ens = np.mean(preds, axis=0) - lab
    out["ensemble_rz_mae_deg"] = np.abs(rz_deg(ens)).mean(0).round(3).tolist()

    net, spec, _, use_ft = dn.load_checkpoint(args.a)
    rng = np.random.default_rng(args.seed)
    tr_sub = np.sort(rng.choice(tr, size=min(args.train_pairs, len(tr)), replace=False))
    _, _, err_tr = dn.evaluate(net, d, tr_sub, spec, use_ft)
    e_tr, e_va = rz_deg(err_tr), errs[0]
    w = d.wrenches.reshape(len(d.wrenches), -1)
    out["a_train_vs_heldout"] = {
        "train_pairs": int(len(tr_sub)),
        "rz_mae_train_deg": np.abs(e_tr).mean(0).round(3).tolist(),
        "rz_mae_heldout_deg": np.abs(e_va).mean(0).round(3).tolist(),
        "residual_label_correlation": corr(e_va, np.degrees(lab[:, :, 5])),
        "residual_on_wrenches_heldout_r2": heldout_r2(w[tr_sub], e_tr, w[va], e_va).round(3).tolist(),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
