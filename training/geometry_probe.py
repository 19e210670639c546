"""How well could a perfect reader of the cloth's geometry tell rz? Is the network or its input the limit?

`vservo collect --cloth-state` records every capture's cloth particles beside the image (the
simulator's privileged state). This probe fits regressors from what a camera above the table can see
of the cloth, given exactly, to the pose label, on the same training episodes and held-out episodes
as `definet.py train` (seed 0 unless --seed), and prints their rz MAE per arm beside the network's
on the same pairs (overall, near the target, and at the exact press pose after a history of moves),
against the pad label or, with --label fabric, the fabric-consistent one (data with slip fields).

The cloth has no texture and the checker is projected from a fixed projector, so a flat patch's
in-plane motion shows nowhere but at the cloth's outline. What the camera can see, then:
- `height`: the cloth's height field in the table's frame (Eulerian, where the ROI keeps it): the
  checker's shifts and the shading show it; here it is given exact, as a perfect depth camera would;
- `outline`: how far the cloth's edge moved along its normal, where the ROI keeps it;
- `ft`: both arms' wrenches at the two captures; `ft_current`: at the current capture alone, which
  is what the network is given;
- `image`: the network's own image input, average-pooled (`--image-pool`) where the ROI keeps it:
  whether a reader of the grey levels, linear or an MLP, gets what the geometry gives.
And, as a ceiling no camera reaches, `particles`: every particle's displacement, the masked ones
under the pads included (they stick to the pads, so this holds rz unless a patch slipped).

Each feature set is fitted with ridge regression (standardised features, alpha picked on a quarter
of the training episodes) and, with --mlp, with a two-layer MLP. Feature sets are the differences
target - current, as the network's head sees the difference of its two encodings.

    .venv/bin/python training/geometry_probe.py --data DATA/cs/seed101 ... --model models/definet-small
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import torch

import dataset as ds
import definet as dn
import return_floor as rf

# Eulerian height grid over the table, m: the cloth's 25 cm square plus a margin for its moves.
GRID_HALF_M = 0.135
GRID_CELLS = 54
FEATURE_SETS = (
    "height", "outline", "height+outline", "ft", "height+outline+ft", "image", "image+ft",
    "ft_current", "height+outline+ft_current", "image+ft_current", "particles",
)


def load_cloth(roots: list[str]) -> np.ndarray:
    """Per image of ds.load_many(roots) (targets then currents, folder by folder): particles x 5."""
    parts = []
    for r in roots:
        meta = json.load(open(os.path.join(r, "labels.json")))["meta"]
        cs = meta.get("cloth_state")
        if cs is None:
            raise SystemExit(f"{r}/labels.json: no meta.cloth_state (collect with --cloth-state)")
        n, p = int(meta["pairs"]), int(cs["particles"])
        arrays = []
        for key in ("target", "current"):
            path = os.path.join(r, cs["files"][key])
            a = np.fromfile(path, dtype="<f4")
            if a.size != n * p * 5:
                raise SystemExit(f"{path}: {a.size} floats, expected {n} pairs x {p} particles x 5")
            arrays.append(a.reshape(n, p, 5))
        parts.append(np.concatenate(arrays))
    return np.concatenate(parts)


def pixel_of_table(cloth: np.ndarray) -> np.ndarray:
    """Least-squares affine map from table (x, y) to stored-image (u, v), from the particles on the table."""
    flat = cloth[:200].reshape(-1, 5)
    flat = flat[np.abs(flat[:, 2]) < 1e-4]
    a = np.c_[flat[:, :2], np.ones(len(flat))]
    return np.linalg.lstsq(a, flat[:, 3:5], rcond=None)[0]


def kept(mask: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    side = mask.shape[0]
    ui, vi = np.clip(u.astype(int), 0, side - 1), np.clip(v.astype(int), 0, side - 1)
    inside = (u >= 0) & (u < side) & (v >= 0) & (v < side)
    return inside & (mask[vi, ui] > 0)


def height_fields(cloth: np.ndarray) -> np.ndarray:
    """Each image's cloth height on the Eulerian grid: particle heights splatted bilinearly, then
    normalised by the splat weights (0 where no cloth is: the table)."""
    n = len(cloth)
    g = GRID_CELLS
    h = 2 * GRID_HALF_M / (g - 1)
    fx = (cloth[:, :, 0] + GRID_HALF_M) / h
    fy = (cloth[:, :, 1] + GRID_HALF_M) / h
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    tx, ty = fx - x0, fy - y0
    num = np.zeros((n, g * g))
    den = np.zeros((n, g * g))
    rows = np.repeat(np.arange(n), cloth.shape[1]).reshape(n, -1)
    for dx, dy, w in ((0, 0, (1 - tx) * (1 - ty)), (1, 0, tx * (1 - ty)), (0, 1, (1 - tx) * ty), (1, 1, tx * ty)):
        xi, yi = np.clip(x0 + dx, 0, g - 1), np.clip(y0 + dy, 0, g - 1)
        np.add.at(num, (rows, yi * g + xi), w * cloth[:, :, 2])
        np.add.at(den, (rows, yi * g + xi), w)
    return num / np.maximum(den, 1e-9)


def outline_normal(cloth: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
    """The edge particles (grid border, corners counted on both edges) and, per image, each one's
    position along its edge's outward normal, m."""
    grid = np.arange(side * side).reshape(side, side)
    idx = np.concatenate([grid[0, :], grid[-1, :], grid[:, 0], grid[:, -1]])
    # Grid rows run along x at fixed y (row 0 the -y edge), columns along y (column 0 the -x edge).
    axis = np.concatenate([np.full(side, 1), np.full(side, 1), np.full(side, 0), np.full(side, 0)])
    return idx, cloth[:, idx, axis]


def ridge(xtr: np.ndarray, ytr: np.ndarray, n_fit: int, alphas: list[float]):
    """Ridge regression on standardised features (a feature's scale floored at a hundredth of the
    median one, so that cells the cloth hardly ever reaches are not blown up into noise). The first
    `n_fit` rows fit each alpha, the rest pick the one with the smallest MAE; then all rows fit it.
    Returns (predict, alpha)."""
    mu, sd = xtr.mean(0), xtr.std(0)
    sd = np.maximum(sd, 0.01 * np.median(sd) + 1e-12)
    ym = ytr.mean(0)
    z = (xtr - mu) / sd
    zf, yf, zh, yh = z[:n_fit], ytr[:n_fit] - ym, z[n_fit:], ytr[n_fit:]
    g_fit, b_fit = zf.T @ zf, zf.T @ yf
    g_all, b_all = g_fit + zh.T @ zh, b_fit + zh.T @ (yh - ym)
    eye = np.eye(z.shape[1])
    best = min(alphas, key=lambda a: float(np.abs(zh @ np.linalg.solve(g_fit + a * n_fit * eye, b_fit) + ym - yh).mean()))
    coef = np.linalg.solve(g_all + best * len(z) * eye, b_all)
    return (lambda x: ((x - mu) / sd) @ coef + ym), best


def mlp(xtr: np.ndarray, ytr: np.ndarray, epochs: int, seed: int):
    torch.manual_seed(seed)
    mu, sd = xtr.mean(0), xtr.std(0)
    sd = np.maximum(sd, 0.01 * np.median(sd) + 1e-12)
    ym, ys = ytr.mean(0), ytr.std(0) + 1e-12
    net = torch.nn.Sequential(torch.nn.Linear(xtr.shape[1], 512), torch.nn.ReLU(), torch.nn.Linear(512, 256), torch.nn.ReLU(), torch.nn.Linear(256, ytr.shape[1]))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-2)
    x = torch.tensor((xtr - mu) / sd, dtype=torch.float32)
    y = torch.tensor((ytr - ym) / ys, dtype=torch.float32)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    g = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for b in torch.randperm(len(x), generator=g).split(256):
            opt.zero_grad()
            torch.nn.functional.smooth_l1_loss(net(x[b]), y[b], beta=0.5).backward()
            opt.step()
        sched.step()
    net.eval()

    def predict(xe: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.tensor((xe - mu) / sd, dtype=torch.float32)).numpy() * ys + ym

    return predict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, nargs="+", help="folders collected with --cloth-state (the model's training folders, same seeds)")
    ap.add_argument("--model", default="models/definet-small", help="the network to compare with (trained on these folders' images)")
    ap.add_argument("--val-frac", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--near-mm", type=float, default=1.0)
    ap.add_argument("--near-deg", type=float, default=1.0)
    ap.add_argument("--mlp", type=int, default=0, help="also fit an MLP for this many epochs")
    ap.add_argument("--label", choices=ds.LABELS, default="pad", help="fit and score against the pad or the fabric label (definet.py train --label)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--features", nargs="+", choices=FEATURE_SETS, default=list(FEATURE_SETS), help="the feature sets to probe (default: all)")
    ap.add_argument("--height-noise-mm", type=float, default=0.0, help="Gaussian noise (sigma, mm) added to every height cell of every image, as a depth camera's")
    ap.add_argument("--outline-noise-mm", type=float, default=0.0, help="Gaussian noise (sigma, mm) added to every outline position of every image")
    ap.add_argument("--image-pool", type=int, default=2, help="`image` features: the stored image average-pooled by this factor (2: 64 x 64 from 128)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    d = ds.load_many(args.data, args.label)
    cloth = load_cloth(args.data)
    if len(cloth) != len(d.images):
        raise SystemExit(f"--data: {len(cloth)} cloth states for {len(d.images)} images")
    side = int(round(np.sqrt(cloth.shape[1])))
    tr, va = dn.split_by_episode(d, args.val_frac, args.seed)

    # What each image shows, per feature set.
    affine = pixel_of_table(cloth)
    g = GRID_CELLS
    gx = np.linspace(-GRID_HALF_M, GRID_HALF_M, g)
    gxx, gyy = np.meshgrid(gx, gx)
    uv = np.c_[gxx.ravel(), gyy.ravel(), np.ones(g * g)] @ affine
    mask = d.roi_mask
    grid_kept = kept(mask, uv[:, 0], uv[:, 1])
    heights = height_fields(cloth)[:, grid_kept]
    edge_idx, edge_pos = outline_normal(cloth, side)
    # An edge particle counts where the ROI keeps it in every image (the mask is fixed; the cloth
    # moves a few mm, so this is the edge the camera always sees).
    edge_kept = kept(mask, cloth[:, edge_idx, 3], cloth[:, edge_idx, 4]).all(axis=0)
    edge_pos = edge_pos[:, edge_kept]
    # A real sensor's precision: independent Gaussian noise per image and value (seeded), to ask how
    # exact the geometry must be for what it gives.
    noise = np.random.default_rng(args.seed + 1)
    heights = heights + noise.normal(0.0, args.height_noise_mm * 1e-3, heights.shape)
    edge_pos = edge_pos + noise.normal(0.0, args.outline_noise_mm * 1e-3, edge_pos.shape)
    particles = cloth[:, :, :3].reshape(len(cloth), -1)
    # Each image's wrenches: the captures' (states) and the pairs' current ones (a step's current
    # image is the previous step's target, stored again).
    wrench = np.full((len(d.images), 12), np.nan)
    for st in d.states.values():
        for ii, _pose, w in st:
            wrench[ii] = w.reshape(-1)
    wrench[d.current] = d.wrenches.reshape(len(d.current), -1)
    if np.isnan(wrench).any():
        raise SystemExit("--data: an image has no wrench (neither a capture nor a pair's current image)")

    # What the network itself is given: the stored image (average-pooled for the ridge's sake, where
    # the ROI keeps the whole pooled cell), grey levels in [0, 1].
    k = args.image_pool
    hh, ww = d.images.shape[1] // k, d.images.shape[2] // k
    pooled = d.images[:, : hh * k, : ww * k].reshape(len(d.images), hh, k, ww, k).mean(axis=(2, 4)) / 255.0
    roi = np.ones(d.images.shape[1:]) if mask is None else (mask > 0).astype(float)
    cell_kept = roi[: hh * k, : ww * k].reshape(hh, k, ww, k).min(axis=(1, 3)) > 0
    pixels = pooled[:, cell_kept]

    def pairs(episodes):
        return ds.all_ordered_pairs(d, episodes)

    train_eps = np.unique(d.episode[tr])
    rng = np.random.default_rng(args.seed)
    inner_val = rng.choice(train_eps, size=len(train_eps) // 4, replace=False)
    inner_fit = np.setdiff1d(train_eps, inner_val)
    p_fit, p_inner = pairs(inner_fit), pairs(inner_val)
    # Held out: the stored pairs of the held-out episodes, as definet.py eval scores them.
    sets = {
        "held_out": (d.current[va], d.target[va], d.delta[va]),
    }
    s_ret = rf.returns(d, np.unique(d.episode[va]), max(len(s) for s in d.states.values()))
    sets["returns"] = (s_ret.current, s_ret.target, s_ret.delta)
    lab = d.delta[va]
    near = (np.abs(lab[:, :, :2]).max(axis=(1, 2)) <= args.near_mm * 1e-3) & (np.abs(np.degrees(lab[:, :, 5])).max(axis=1) <= args.near_deg)

    features = {
        "height": lambda c, t: heights[t] - heights[c],
        "outline": lambda c, t: edge_pos[t] - edge_pos[c],
        "height+outline": lambda c, t: np.c_[heights[t] - heights[c], edge_pos[t] - edge_pos[c]],
        "ft": lambda c, t: np.c_[wrench[c], wrench[t] - wrench[c]],
        "height+outline+ft": lambda c, t: np.c_[heights[t] - heights[c], edge_pos[t] - edge_pos[c], wrench[c], wrench[t] - wrench[c]],
        "image": lambda c, t: pixels[t] - pixels[c],
        "image+ft": lambda c, t: np.c_[pixels[t] - pixels[c], wrench[c], wrench[t] - wrench[c]],
        # The network is given the current wrench alone (its input contract), not the target's.
        "ft_current": lambda c, t: wrench[c],
        "height+outline+ft_current": lambda c, t: np.c_[heights[t] - heights[c], edge_pos[t] - edge_pos[c], wrench[c]],
        "image+ft_current": lambda c, t: np.c_[pixels[t] - pixels[c], wrench[c]],
        "particles": lambda c, t: particles[t] - particles[c],
    }
    features = {k: f for k, f in features.items() if k in args.features}
    target_of = lambda delta: np.c_[delta[:, :, 0], delta[:, :, 1], delta[:, :, 5]]  # noqa: E731

    out: dict = {
        "held_out_pairs": int(len(va)),
        "near_pairs": int(near.sum()),
        "returns": int(len(s_ret.current)),
        "features": {"height_cells": int(grid_kept.sum()), "outline_particles": int(edge_kept.sum()), "image_pixels": int(cell_kept.sum()), "particles": int(cloth.shape[1])},
        "probes": {},
    }

    net, spec, _, use_ft = dn.load_checkpoint(args.model)
    _, pred, err = dn.evaluate(net, d, va, spec, use_ft)
    e = np.degrees(ds.wrap_angle(err[..., 5]))
    _, pred_r, _ = dn.evaluate(net, s_ret, np.arange(len(s_ret.current)), spec, use_ft)
    r = np.abs(np.degrees(ds.wrap_angle(pred_r[..., 5] - s_ret.delta[..., 5])))
    out["network"] = {
        "model": args.model,
        "label": args.label,
        "rz_mae_deg": np.abs(e).mean(0).round(3).tolist(),
        "rz_mae_near_deg": np.abs(e[near]).mean(0).round(3).tolist(),
        "returns_rz_error_median_deg": np.median(r, 0).round(3).tolist(),
        "returns_within_0.5deg_both": float((r.max(1) <= 0.5).mean().round(3)),
    }
    print(json.dumps(out["network"]), flush=True)

    for name, f in features.items():
        x_fit, x_in = f(p_fit.current, p_fit.target), f(p_inner.current, p_inner.target)
        y_fit, y_in = target_of(p_fit.delta), target_of(p_inner.delta)
        xtr, ytr = np.r_[x_fit, x_in], np.r_[y_fit, y_in]
        predict_ridge, alpha = ridge(xtr, ytr, len(x_fit), [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0])
        res: dict = {"dims": int(xtr.shape[1]), "ridge_alpha": alpha}
        models = {"ridge": predict_ridge}
        if args.mlp > 0:
            models["mlp"] = mlp(xtr, ytr, args.mlp, args.seed)
        for mname, predict in models.items():
            c, t, delta = sets["held_out"]
            p = predict(f(c, t))
            e = np.degrees(ds.wrap_angle(p[:, 4:6] - delta[:, :, 5]))
            c, t, delta = sets["returns"]
            r = np.abs(np.degrees(ds.wrap_angle(predict(f(c, t))[:, 4:6] - delta[:, :, 5])))
            res[mname] = {
                "rz_mae_deg": np.abs(e).mean(0).round(3).tolist(),
                "rz_mae_near_deg": np.abs(e[near]).mean(0).round(3).tolist(),
                "returns_rz_error_median_deg": np.median(r, 0).round(3).tolist(),
                "returns_within_0.5deg_both": float((r.max(1) <= 0.5).mean().round(3)),
            }
        out["probes"][name] = res
        print(name, json.dumps(res), flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
