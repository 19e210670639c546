"""Multimodal DEFINET for a dual manipulator (Tokuda et al., sections III-B and III-D), in PyTorch.

Two weight-shared image branches (a VGG backbone) see the ROI-applied current and target images; their
feature maps are subtracted and globally average-pooled (or, with --pool-grid N, average-pooled into
N x N cells and flattened, as the shipped models are); the current poses of both arms and their
force/torque readings each go through an FC-64 layer; the concatenation goes through two FC-256 layers
and two FC-6 heads, one per arm, which predict r* - r.

Because global average pooling is linear, GAP(f_cur - f_tgt) = GAP(f_cur) - GAP(f_tgt): the network is
exported as an ENCODER (image -> pooled feature vector, run once on the target and once per frame on the
current image) and a HEAD (pooled features of both, poses, forces -> 2 x 6), plus the FULL graph for
comparison. Units and normalisation of every input and output travel in each ONNX file's metadata
(key `vservo.spec`, JSON), so that the Rust side cannot disagree with training.

With --fusion early the two images meet before the backbone instead (current, target and their
difference as three input channels of one backbone): the encoder then only pools the image (what is
cached for the target), the head holds the backbone, and the contract with perception is unchanged.

    python training/definet.py train --data DIR --out models/NAME [--backbone small|vgg16] [--no-ft] [--fusion early]
    python training/definet.py export --out models/NAME     # re-export from models/NAME/checkpoint.pt
    python training/definet.py ensemble --members models/A models/B --out models/NAME   # average A and B
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import dataset as ds  # noqa: E402

CONTRACT_VERSION = 1
AXES = ["x", "y", "z", "rx", "ry", "rz"]
POSE_UNITS = ["m", "m", "m", "rad", "rad", "rad"]
WRENCH_UNITS = ["N", "N", "N", "Nm", "Nm", "Nm"]
# Floors on the per-component scale, so that an axis that never moves (z, rx, ry) is not blown up.
POSE_STD_FLOOR = [1e-3, 1e-3, 1e-3, math.radians(0.5), math.radians(0.5), math.radians(0.5)]
DELTA_STD_FLOOR = [1e-3, 1e-3, 1e-3, math.radians(1.0), math.radians(1.0), math.radians(1.0)]
WRENCH_STD_FLOOR = [0.1, 0.1, 0.1, 0.01, 0.01, 0.01]

BACKBONES = {
    # The paper's VGG16 feature extractor (13 conv layers, 4 of its 5 pools; GAP follows).
    "vgg16": [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512],
    # Reduced-width VGG-style backbone: 5 conv layers, for camera rate on 2 CPU cores at 128 x 128.
    "small": [16, "M", 32, "M", 64, "M", 64, "M", 128],
    # "small" with one more conv and pool in front (8 channels at full size), for 256 x 256 inputs:
    # the same 8 x 8 x 128 map at about 1.4x the multiply-adds of "small" at 128.
    "small256": [8, "M", 16, "M", 32, "M", 64, "M", 64, "M", 128],
}


def make_backbone(kind: str, width_div: int = 1, batch_norm: bool = True, in_channels: int = 1) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    c_in = in_channels
    for v in BACKBONES[kind]:
        if v == "M":
            layers.append(nn.MaxPool2d(2))
            continue
        c = max(1, int(v) // width_div)
        layers.append(nn.Conv2d(c_in, c, 3, padding=1, bias=not batch_norm))
        if batch_norm:
            layers.append(nn.BatchNorm2d(c))
        layers.append(nn.ReLU(inplace=True))
        c_in = c
    return nn.Sequential(*layers), c_in


class Encoder(nn.Module):
    """image [B, 1, H, W] (normalised) -> pooled features [B, C * grid * grid].

    grid 1 is the paper's global average pooling. With grid g the feature map is average-pooled
    into g x g cells and flattened (channel, then cell row, then cell column): still linear, so
    subtracting the target's pooled features stays exact, and where in the image a feature fired
    is kept (the two pads lie in different cells)."""

    def __init__(self, backbone: nn.Sequential, grid: int = 1):
        super().__init__()
        self.backbone = backbone
        self.grid = grid

    def forward(self, image):
        return pool_cells(self.backbone(image), self.grid)


def pool_cells(f, grid: int):
    """Feature map [B, C, S, S] -> [B, C * grid * grid]: the global average for grid 1, else the
    average over grid x grid cells, flattened (channel, then cell row, then cell column)."""
    if grid == 1:
        return f.mean(dim=(2, 3))
    # A fixed kernel (the map side over the grid), so that the export is a plain AveragePool.
    return nn.functional.avg_pool2d(f, int(f.shape[-1]) // grid).flatten(1)


class Head(nn.Module):
    """(pooled current features, pooled target features, poses [B,2,6], forces [B,2,6]) -> [B, 2, 6]."""

    def __init__(self, feat: int, use_ft: bool = True, ft_width: int = 6):
        super().__init__()
        self.use_ft = use_ft
        self.pose_fc = nn.Sequential(nn.Linear(12, 64), nn.ReLU(inplace=True))
        n = feat + 64
        if use_ft:
            self.ft_fc = nn.Sequential(nn.Linear(2 * ft_width, 64), nn.ReLU(inplace=True))
            n += 64
        self.trunk = nn.Sequential(nn.Linear(n, 256), nn.ReLU(inplace=True), nn.Linear(256, 256), nn.ReLU(inplace=True))
        self.out_a = nn.Linear(256, 6)
        self.out_b = nn.Linear(256, 6)

    def forward(self, f_cur, f_tgt, poses, forces=None):
        return self.fuse(f_cur - f_tgt, poses, forces)

    def fuse(self, image_part, poses, forces=None):
        """The head on an already formed image feature vector [B, feat]."""
        parts = [image_part, self.pose_fc(poses.flatten(1))]
        if self.use_ft:
            parts.append(self.ft_fc(forces.flatten(1)))
        h = self.trunk(torch.cat(parts, dim=1))
        return torch.stack([self.out_a(h), self.out_b(h)], dim=1)


class ImagePool(nn.Module):
    """Early fusion's encoder: image [B, 1, H, W] -> the image average-pooled by `k`, flattened
    [B, (H / k) * (W / k)]. The target's "features" are then its pooled image, computed once."""

    def __init__(self, k: int, side: int):
        super().__init__()
        self.k, self.side = k, side // k

    def forward(self, image):
        x = nn.functional.avg_pool2d(image, self.k) if self.k > 1 else image
        return x.flatten(1)


class FusionHead(nn.Module):
    """Early fusion's head: the current and target images (as ImagePool gives them) and their
    difference stacked as three input channels of one backbone, so that the two images are
    compared pixel by pixel before any pooling; the feature map is average-pooled into grid x grid
    cells, batch-normalised (the map is all positive, unlike the Siamese difference) and goes on
    into the same trunk as the Siamese head."""

    def __init__(self, backbone: nn.Sequential, channels: int, side: int, grid: int, use_ft: bool):
        super().__init__()
        self.backbone, self.side, self.grid = backbone, side, grid
        self.bn = nn.BatchNorm1d(channels * grid * grid)
        self.h = Head(channels * grid * grid, use_ft)

    def forward(self, f_cur, f_tgt, poses, forces=None):
        c = f_cur.reshape(-1, 1, self.side, self.side)
        t = f_tgt.reshape(-1, 1, self.side, self.side)
        f = pool_cells(self.backbone(torch.cat([c, t, c - t], dim=1)), self.grid)
        return self.h.fuse(self.bn(f), poses, forces)


class Definet(nn.Module):
    """fusion "late" (the paper's): a Siamese encoder per image and the head on the difference of
    their pooled features. fusion "early": the images average-pooled by `input_pool` are the
    "features", and the head runs one backbone on both (FusionHead); `image_side` is then needed.
    `input_pool` > 1 average-pools the input image first in either (2: a 128 x 128 input is seen
    at 64 x 64), inside the graph, so the model contract's image size stays the collector's."""

    def __init__(
        self,
        backbone: str = "small",
        width_div: int = 1,
        batch_norm: bool = True,
        use_ft: bool = True,
        pool_grid: int = 1,
        fusion: str = "late",
        input_pool: int = 1,
        image_side: int = 0,
        target_ft: bool = False,
    ):
        super().__init__()
        # With target_ft the force input is [B, 2, 12] per arm: the current wrench, then the one
        # at the target image's capture.
        ftw = 12 if target_ft else 6
        bb, channels = make_backbone(backbone, width_div, batch_norm, 3 if fusion == "early" else 1)
        if fusion == "early":
            if image_side <= 0 or image_side % input_pool:
                raise ValueError(f"early fusion: image side {image_side} must be a positive multiple of --input-pool {input_pool}")
            if target_ft:
                raise ValueError("target_ft: only with fusion late")
            self.encoder = ImagePool(input_pool, image_side)
            self.head = FusionHead(bb, channels, image_side // input_pool, pool_grid, use_ft)
            self.feat = (image_side // input_pool) ** 2
        elif fusion == "late":
            if input_pool > 1:
                bb = nn.Sequential(nn.AvgPool2d(input_pool), *bb)
            self.encoder = Encoder(bb, pool_grid)
            self.feat = channels * pool_grid * pool_grid
            self.head = Head(self.feat, use_ft, ftw)
        else:
            raise ValueError(f"fusion {fusion!r}: expected late or early")

    def forward(self, img_cur, img_tgt, poses, forces=None):
        return self.head(self.encoder(img_cur), self.encoder(img_tgt), poses, forces)


class EnsembleEncoder(nn.Module):
    """image -> the members' pooled features, concatenated [B, sum of their feature dims]: still
    one feature vector per image, so the target's is computed once as for a single network."""

    def __init__(self, encoders: list[nn.Module]):
        super().__init__()
        self.encoders = nn.ModuleList(encoders)

    def forward(self, image):
        return torch.cat([e(image) for e in self.encoders], dim=1)


class EnsembleHead(nn.Module):
    """Each member's head on its slice of the features; the members' outputs are denormalised
    with each member's own output statistics, averaged, and normalised again with the first
    member's, so that the ensemble's output reads as the first member's spec says."""

    def __init__(self, heads: list[nn.Module], dims: list[int], out_specs: list[dict]):
        super().__init__()
        self.heads = nn.ModuleList(heads)
        self.bounds = [(sum(dims[:i]), sum(dims[: i + 1])) for i in range(len(dims))]
        k = len(heads)
        m0, s0 = (torch.tensor(out_specs[0][f], dtype=torch.float32) for f in ("mean", "std"))
        for i, o in enumerate(out_specs):
            m, s = (torch.tensor(o[f], dtype=torch.float32) for f in ("mean", "std"))
            # (mean_i (y_i * s_i + m_i) - m_0) / s_0 = sum_i (y_i * a_i + b_i)
            self.register_buffer(f"scale{i}", s / (k * s0))
            self.register_buffer(f"shift{i}", (m - m0) / (k * s0))

    def forward(self, f_cur, f_tgt, poses, forces=None):
        out = 0
        for i, (head, (lo, hi)) in enumerate(zip(self.heads, self.bounds)):
            y = head(f_cur[:, lo:hi], f_tgt[:, lo:hi], poses, forces)
            out = out + y * getattr(self, f"scale{i}") + getattr(self, f"shift{i}")
        return out


class Ensemble(nn.Module):
    """The mean of several trained networks' predictions, as one network with the same encoder /
    head contract (members must agree on every input's normalisation: the same data and split)."""

    def __init__(self, members: list[tuple[Definet, dict]]):
        super().__init__()
        self.encoder = EnsembleEncoder([n.encoder for n, _ in members])
        self.feat = sum(n.feat for n, _ in members)
        self.head = EnsembleHead([n.head for n, _ in members], [n.feat for n, _ in members], [sp["output"] for _, sp in members])

    def forward(self, img_cur, img_tgt, poses, forces=None):
        return self.head(self.encoder(img_cur), self.encoder(img_tgt), poses, forces)


# What ensemble members must agree on: everything that shapes the inputs.
ENSEMBLE_SHARED = ("image", "poses", "forces", "preprocess")


def make_ensemble(args) -> None:
    """Writes OUT/checkpoint.pt holding every member's checkpoint, and exports it."""
    cks = [torch.load(os.path.join(m, "checkpoint.pt"), map_location="cpu", weights_only=False) for m in args.members]
    for m, ck in zip(args.members, cks):
        if "members" in ck:
            raise SystemExit(f"{m}/checkpoint.pt: is an ensemble already; expected a single trained network")
    first = cks[0]
    use_ft = not first["config"]["no_ft"]
    for m, ck in zip(args.members[1:], cks[1:]):
        if (not ck["config"]["no_ft"]) != use_ft:
            raise SystemExit(f"{m}/checkpoint.pt: config.no_ft = {ck['config']['no_ft']}, expected {first['config']['no_ft']} as in {args.members[0]}")
        for key in ENSEMBLE_SHARED:
            if ck["spec"].get(key) != first["spec"].get(key):
                raise SystemExit(f"{m}/spec.json: field {key!r} differs from {args.members[0]}'s; ensemble members must be trained on the same data and split")
    os.makedirs(args.out, exist_ok=True)
    cfg = {
        "ensemble": [os.path.abspath(m) for m in args.members],
        "no_ft": first["config"]["no_ft"],
        "combine": "mean of the members' denormalised outputs",
        "members": [ck["config"] for ck in cks],
    }
    out = {
        "config": cfg,
        "spec": first["spec"],
        "members": [{"config": ck["config"], "spec": ck["spec"], "state_dict": ck["state_dict"]} for ck in cks],
    }
    torch.save(out, os.path.join(args.out, "checkpoint.pt"))
    export(args.out)


class FullGraph(nn.Module):
    """The single-graph export: both branches, subtraction, GAP and head in one ONNX."""

    def __init__(self, net: Definet):
        super().__init__()
        self.net = net

    def forward(self, image_current, image_target, poses, *forces):
        return self.net(image_current, image_target, poses, forces[0] if forces else None)


class HeadGraph(nn.Module):
    def __init__(self, head: Head):
        super().__init__()
        self.head = head

    def forward(self, features_current, features_target, poses, *forces):
        return self.head(features_current, features_target, poses, forces[0] if forces else None)


def eq3_loss(pred, truth, weights=(1.0, 1.0, 1.0, 1.0)):
    """Paper eq. 3: alpha|dt_A| + beta|deta_A| + gamma|dt_B| + epsilon|deta_B| (Euclidean norms), batch mean."""
    d = pred - truth
    eps = 1e-9
    ta = torch.sqrt((d[:, 0, :3] ** 2).sum(1) + eps)
    ra = torch.sqrt((d[:, 0, 3:] ** 2).sum(1) + eps)
    tb = torch.sqrt((d[:, 1, :3] ** 2).sum(1) + eps)
    rb = torch.sqrt((d[:, 1, 3:] ** 2).sum(1) + eps)
    a, b, g, e = weights
    return (a * ta + b * ra + g * tb + e * rb).mean()


# ---------------------------------------------------------------- normalisation (the model contract)


def circular_mean(a: np.ndarray, axis: int = 0) -> np.ndarray:
    return np.arctan2(np.sin(a).mean(axis), np.cos(a).mean(axis))


def fit_spec(d: ds.Dataset, train_idx: np.ndarray, use_ft: bool) -> dict:
    """Normalisation statistics from the training split only."""
    poses = d.poses[train_idx]
    ref = poses.mean(0)
    ref[:, 3:] = circular_mean(poses[:, :, 3:], 0)
    rel = poses - ref
    rel[:, :, 3:] = ds.wrap_angle(rel[:, :, 3:])
    pose_std = np.maximum(rel.std(0), POSE_STD_FLOOR)
    delta = d.delta[train_idx]
    delta_mean = delta.mean(0)
    delta_std = np.maximum(delta.std(0), DELTA_STD_FLOOR)
    used = np.unique(np.concatenate([d.current[train_idx], d.target[train_idx]]))
    px = d.images[used].astype(np.float64) / 255.0
    h, w = d.image_shape
    spec = {
        "contract": CONTRACT_VERSION,
        "image": {
            "shape": [1, 1, h, w],
            "layout": "NCHW, one grayscale channel, row-major, row 0 at the top",
            "dtype": "f32",
            "normalize": "x = (u8 / 255 - mean) / std",
            "mean": float(px.mean()),
            "std": float(max(px.std(), 1e-3)),
        },
        "poses": {
            "shape": [1, 2, 6],
            "rows": ["arm_a", "arm_b"],
            "components": AXES,
            "units": POSE_UNITS,
            "frame": "as in the training data: see dataset.pose_layout",
            "normalize": "x = d / std, d = pose - reference, angles of d wrapped to (-pi, pi]",
            "reference": ref.tolist(),
            "std": pose_std.tolist(),
        },
        "output": {
            "name": "delta",
            "shape": [1, 2, 6],
            "rows": ["arm_a", "arm_b"],
            "components": AXES,
            "units": POSE_UNITS,
            "meaning": "r* - r of each arm (target minus current), in the arm's base frame",
            "denormalize": "delta = y * std + mean",
            "mean": delta_mean.tolist(),
            "std": delta_std.tolist(),
            "servoed_axes": ["x", "y", "rz"],
        },
    }
    if use_ft:
        wr = d.wrenches[train_idx]
        spec["forces"] = {
            "shape": [1, 2, 6],
            "rows": ["arm_a", "arm_b"],
            "components": ["fx", "fy", "fz", "tx", "ty", "tz"],
            "units": WRENCH_UNITS,
            "frame": "as in the training data: see dataset.wrench_layout",
            "normalize": "x = (wrench - mean) / std",
            "mean": wr.mean(0).tolist(),
            "std": np.maximum(wr.std(0), WRENCH_STD_FLOOR).tolist(),
        }
    return spec


def norm_images(u8: np.ndarray, spec: dict, mask: np.ndarray | None) -> torch.Tensor:
    x = u8.astype(np.float32)
    if mask is not None:
        x = x * mask.astype(np.float32)
    x = (x / 255.0 - spec["image"]["mean"]) / spec["image"]["std"]
    return torch.from_numpy(x.astype(np.float32)).unsqueeze(1)


def norm_poses(p: np.ndarray, spec: dict) -> torch.Tensor:
    s = spec["poses"]
    d = p - np.array(s["reference"])
    d[..., 3:] = ds.wrap_angle(d[..., 3:])
    return torch.from_numpy((d / np.array(s["std"])).astype(np.float32))


def norm_forces(f: np.ndarray, spec: dict) -> torch.Tensor:
    """[..., 2, 6] wrenches, or [..., 2, 12] (current then target, with `target_ft`): each 6-block
    normalised with the same per-arm statistics."""
    s = spec["forces"]
    mean, std = np.array(s["mean"]), np.array(s["std"])
    if f.shape[-1] == 12:
        mean, std = np.concatenate([mean, mean], axis=-1), np.concatenate([std, std], axis=-1)
    return torch.from_numpy(((f - mean) / std).astype(np.float32))


def force_input(wr_cur: np.ndarray, wr_tgt: np.ndarray | None, spec: dict) -> np.ndarray:
    """The wrenches as the network takes them: the current ones, and with `target_ft` the target
    capture's appended per arm."""
    if not spec.get("target_ft"):
        return wr_cur
    if wr_tgt is None:
        raise SystemExit("target_ft: these data do not record the wrench at the target capture")
    return np.concatenate([wr_cur, wr_tgt], axis=-1)


def norm_delta(y: np.ndarray, spec: dict) -> torch.Tensor:
    s = spec["output"]
    return torch.from_numpy(((y - np.array(s["mean"])) / np.array(s["std"])).astype(np.float32))


def denorm_delta(y: np.ndarray, spec: dict) -> np.ndarray:
    s = spec["output"]
    return y.astype(np.float64) * np.array(s["std"]) + np.array(s["mean"])


# ---------------------------------------------------------------- training


def split_by_episode(d: ds.Dataset, val_frac: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Held-out validation: whole press-down episodes, so no image is in both splits."""
    ep = d.episode if d.episode is not None else np.arange(d.n_pairs)
    uniq = np.unique(ep)
    rng = np.random.default_rng(seed)
    rng.shuffle(uniq)
    n_val = max(1, int(round(len(uniq) * val_frac)))
    val_eps = set(uniq[:n_val].tolist())
    is_val = np.array([e in val_eps for e in ep])
    return np.nonzero(~is_val)[0], np.nonzero(is_val)[0]


def split_appended(d: ds.Dataset, n_old: int, val_frac: float, old_seed: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The split of a dataset whose first `n_old` pairs are an earlier training run's data: those
    pairs are split exactly as that run split them (so its validation episodes stay unseen), the
    appended ones by their own episodes."""
    old = ds.Dataset(d.images, d.target[:n_old], d.current[:n_old], d.poses[:n_old], d.wrenches[:n_old], d.delta[:n_old], d.roi_mask, d.recipe, d.episode[:n_old], d.states)
    tr_o, va_o = split_by_episode(old, val_frac, old_seed)
    new = ds.Dataset(d.images, d.target[n_old:], d.current[n_old:], d.poses[n_old:], d.wrenches[n_old:], d.delta[n_old:], d.roi_mask, d.recipe, d.episode[n_old:], d.states)
    tr_n, va_n = split_by_episode(new, val_frac, seed)
    return np.concatenate([tr_o, tr_n + n_old]), np.concatenate([va_o, va_n + n_old])


def batch_tensors(d: ds.Dataset, idx: np.ndarray, spec: dict, use_ft: bool):
    cur = norm_images(d.images[d.current[idx]], spec, d.roi_mask)
    tgt = norm_images(d.images[d.target[idx]], spec, d.roi_mask)
    poses = norm_poses(d.poses[idx], spec)
    wt = d.wrenches_target[idx] if d.wrenches_target is not None else None
    forces = norm_forces(force_input(d.wrenches[idx], wt, spec), spec) if use_ft else None
    return cur, tgt, poses, forces


@torch.no_grad()
def evaluate(net: Definet, d: ds.Dataset, idx: np.ndarray, spec: dict, use_ft: bool, bs: int = 128):
    net.eval()
    preds, losses = [], []
    for s in range(0, len(idx), bs):
        b = idx[s : s + bs]
        cur, tgt, poses, forces = batch_tensors(d, b, spec, use_ft)
        y = net(cur, tgt, poses, forces)
        losses.append(float(eq3_loss(y, norm_delta(d.delta[b], spec))) * len(b))
        preds.append(denorm_delta(y.numpy(), spec))
    pred = np.concatenate(preds)
    err = pred - d.delta[idx]
    err[..., 3:] = ds.wrap_angle(err[..., 3:])
    return sum(losses) / len(idx), pred, err


def per_axis_mae(err: np.ndarray) -> dict:
    """Mean absolute error per arm and axis, translations in mm, rotations in deg."""
    out = {}
    for a, arm in enumerate(["arm_a", "arm_b"]):
        m = np.abs(err[:, a, :]).mean(0)
        out[arm] = {
            **{f"{ax}_mm": float(m[i] * 1e3) for i, ax in enumerate(AXES[:3])},
            **{f"{ax}_deg": float(math.degrees(m[3 + i])) for i, ax in enumerate(AXES[3:])},
        }
    return out


def pair_batches(d: ds.Dataset, perm: np.ndarray, batch: int):
    """Batches of pairs, each pair's two images encoded separately."""
    for s in range(0, len(perm), batch):
        b = perm[s : s + batch]
        imgs = np.concatenate([d.current[b], d.target[b]])
        k = np.arange(len(b))
        wt = d.wrenches_target[b] if d.wrenches_target is not None else None
        yield imgs, k, k + len(b), d.poses[b], d.wrenches[b], wt, d.delta[b]


def episode_batches(d: ds.Dataset, episodes: np.ndarray, per_batch: int, identity: bool = False):
    """Batches of whole press-down episodes: their captures' images once, and every ordered pair
    (current i, target k != i) within each episode as indices into them (ds.all_ordered_pairs's
    pairs, in the same labelling). With `identity`, also (i, i) with the label zero: a current
    image equal to the target means no motion, the fixed point the servo loop must settle on."""
    for s in range(0, len(episodes), per_batch):
        imgs, cur, tgt, poses, wr, wt, de = [], [], [], [], [], [], []
        for e in episodes[s : s + per_batch]:
            st = d.states[int(e)]
            base = len(imgs)
            imgs.extend(ii for ii, _, _ in st)
            for i, (ii, pi, fi) in enumerate(st):
                for k, (ik, pk, fk) in enumerate(st):
                    if i == k and not identity:
                        continue
                    dl = ds.pair_label(d, ii, pi, ik, pk)
                    cur.append(base + i)
                    tgt.append(base + k)
                    poses.append(pi)
                    wr.append(fi)
                    wt.append(fk)
                    de.append(dl)
        yield np.array(imgs), np.array(cur), np.array(tgt), np.array(poses), np.array(wr), np.array(wt), np.array(de)


def train(args) -> None:
    torch.set_num_threads(args.threads)
    # --seed draws the validation split (and so the normalisation); --init-seed the weights'
    # initialisation, the batch order and the augmentation noise.
    init_seed = args.seed if args.init_seed is None else args.init_seed
    torch.manual_seed(init_seed)
    np.random.seed(init_seed)
    use_ft = not args.no_ft
    t0 = time.time()
    d = ds.load_many(args.data, args.label)
    print(f"loaded {d.n_pairs} pairs, {d.images.shape[0]} images {d.image_shape} in {time.time() - t0:.1f}s", flush=True)
    init = None
    if args.init:
        # Fine-tuning: the init model's weights and normalisation, and its validation episodes
        # kept out of training (the new folders, appended after its own, get their own split).
        init = torch.load(os.path.join(args.init, "checkpoint.pt"), map_location="cpu", weights_only=False)
        old_dirs = init["config"]["data"]
        if [os.path.abspath(x) for x in args.data[: len(old_dirs)]] != [os.path.abspath(x) for x in old_dirs]:
            raise SystemExit(f"--init {args.init}: --data must start with its training folders {old_dirs}, got {args.data}")
        if bool(init["config"]["no_ft"]) != bool(args.no_ft):
            raise SystemExit(f"--init {args.init}: it was trained with no_ft={init['config']['no_ft']}, this run has no_ft={args.no_ft}")
        n_old = ds.load_many(old_dirs, args.label).n_pairs if len(old_dirs) > 1 else ds.load(old_dirs[0], args.label).n_pairs
        tr, va = split_appended(d, n_old, args.val_frac, init["config"]["seed"], args.seed)
        spec = init["spec"]
    else:
        tr, va = split_by_episode(d, args.val_frac, args.seed)
        spec = fit_spec(d, tr, use_ft)
    # Training set: Algorithm 1's pairs, or every ordered pair of captures within the training episodes.
    dt, tr_idx = d, tr
    if args.all_pairs and d.states is not None:
        dt = ds.all_ordered_pairs(d, np.unique(d.episode[tr]))
        tr_idx = np.arange(dt.n_pairs)
        print(f"training on all ordered pairs within episodes: {dt.n_pairs} (Algorithm 1 gives {len(tr)})", flush=True)
    if args.target_ft:
        if args.no_ft:
            raise SystemExit("--target-ft: not with --no-ft")
        if args.fusion != "late":
            raise SystemExit("--target-ft: only with --fusion late")
        if d.wrenches_target is None:
            raise SystemExit("--target-ft: these data do not record the wrench at the target capture")
        spec["target_ft"] = True
        spec["forces"]["shape"] = [1, 2, 12]
        spec["forces"]["components"] = spec["forces"]["components"] + [f"target_{c}" for c in spec["forces"]["components"]]
        spec["forces"]["meaning"] = "per arm the current wrench, then the wrench at the target image's capture; both normalised with the same mean and std"
    spec["preprocess"] = preprocess_spec(d)
    spec["dataset"] = {"format": d.recipe.get("format", "unknown"), "pose_layout": d.recipe.get("pose_layout", ""), "wrench_layout": d.recipe.get("wrench_layout", "")}
    if args.fusion == "early" and d.image_shape[0] != d.image_shape[1]:
        raise SystemExit(f"--fusion early: images are {d.image_shape}, expected square")
    net = Definet(args.backbone, args.width_div, not args.no_bn, use_ft, args.pool_grid, args.fusion, args.input_pool, d.image_shape[0], args.target_ft)
    if init is not None:
        net.load_state_dict(init["state_dict"])
        print(f"initialised from {args.init} (epoch {init.get('epoch', '?')}), its normalisation kept", flush=True)
    opt = torch.optim.Adadelta(net.parameters(), lr=args.lr)
    weights = tuple(args.loss_weights)
    os.makedirs(args.out, exist_ok=True)
    history = []
    best = (float("inf"), None)
    rng = np.random.default_rng(init_seed)
    deadline = t0 + args.max_minutes * 60.0 if args.max_minutes > 0 else float("inf")
    # Episode batches: the captures of a few press-down episodes are encoded once and every ordered
    # pair among them is formed on the pooled features (GAP is linear, so this is the same network):
    # 5 encodings per episode instead of 40 for its 20 pairs.
    by_episode = args.episode_batch > 0 and d.states is not None and args.all_pairs
    train_eps = np.unique(d.episode[tr])
    n_batches = (len(train_eps) + args.episode_batch - 1) // args.episode_batch if by_episode else (len(tr_idx) + args.batch - 1) // args.batch
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, args.epochs * n_batches), eta_min=args.lr * args.lr_final) if args.lr_final < 1.0 else None
    ft_sigma = np.array(args.ft_noise, dtype=np.float64)
    for epoch in range(args.epochs):
        net.train()
        tl, n = 0.0, 0
        te = time.time()
        batches = episode_batches(d, rng.permutation(train_eps), args.episode_batch, args.identity_pairs) if by_episode else pair_batches(dt, rng.permutation(tr_idx), args.batch)
        for imgs, cur_i, tgt_i, poses_np, wr_np, wt_np, delta_np in batches:
            if use_ft and ft_sigma.any():
                # The sensor's white noise, and a residual bias per sample (calibration error).
                wr_np = wr_np + rng.normal(0.0, 1.0, wr_np.shape) * ft_sigma + rng.normal(0.0, 1.0, (wr_np.shape[0], 2, 1)) * ft_sigma
                if wt_np is not None:
                    wt_np = wt_np + rng.normal(0.0, 1.0, wt_np.shape) * ft_sigma + rng.normal(0.0, 1.0, (wt_np.shape[0], 2, 1)) * ft_sigma
            feats = net.encoder(norm_images(d.images[imgs], spec, d.roi_mask))
            forces = norm_forces(force_input(wr_np, wt_np, spec), spec) if use_ft else None
            y = net.head(feats[cur_i], feats[tgt_i], norm_poses(poses_np, spec), forces)
            loss = eq3_loss(y, norm_delta(delta_np, spec), weights)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            tl += float(loss.detach()) * len(cur_i)
            n += len(cur_i)
            if time.time() > deadline:
                print(f"time budget of {args.max_minutes} min reached inside epoch {epoch + 1} after {n} samples", flush=True)
                break
        vl, _, err = evaluate(net, d, va, spec, use_ft)
        mae = per_axis_mae(err)
        history.append({"epoch": epoch + 1, "train_samples": n, "train_loss": tl / n, "val_loss": vl, "val_mae": mae, "seconds": time.time() - te})
        print(
            f"epoch {epoch + 1:3d} train {tl / n:.4f} val {vl:.4f}  "
            f"A x {mae['arm_a']['x_mm']:.2f} y {mae['arm_a']['y_mm']:.2f} mm rz {mae['arm_a']['rz_deg']:.2f} deg  "
            f"B x {mae['arm_b']['x_mm']:.2f} y {mae['arm_b']['y_mm']:.2f} mm rz {mae['arm_b']['rz_deg']:.2f} deg  "
            f"({time.time() - te:.0f}s)",
            flush=True,
        )
        if vl < best[0]:
            best = (vl, epoch + 1)
            torch.save({"state_dict": net.state_dict(), "spec": spec, "config": config(args)}, os.path.join(args.out, "checkpoint.pt"))
        write_metrics(args, d, tr, va, spec, history, best, use_ft, int(len(tr_idx)))
        if time.time() > deadline:
            print(f"time budget of {args.max_minutes} min reached after epoch {epoch + 1}", flush=True)
            break
    k = va[0]
    wt = d.wrenches_target[k] if d.wrenches_target is not None else None
    export(args.out, (d.images[d.current[k]], d.images[d.target[k]], d.poses[k], force_input(d.wrenches[k], wt, spec), d.delta[k]))


def config(args) -> dict:
    return {k: v for k, v in vars(args).items() if k != "func"}


def write_metrics(args, d, tr, va, spec, history, best, use_ft, n_train_samples) -> None:
    zero_err = -d.delta[va]  # predicting "no motion": the baseline any model must beat
    best_row = next((h for h in history if h["epoch"] == best[1]), history[-1])
    m = {
        "model": os.path.basename(os.path.normpath(args.out)),
        "uses_force_torque": use_ft,
        "dataset": {
            "dirs": [os.path.abspath(x) for x in args.data],
            "pairs": d.n_pairs,
            "images": int(d.images.shape[0]),
            "image_shape": list(d.image_shape),
            "train_pairs": int(len(tr)),
            "train_samples_per_epoch": n_train_samples,
            "train_sampling": ("all ordered pairs of captures within each training episode (n(n-1) per press for n captures: 20 for Algorithm 1's 5)" if args.all_pairs else "Algorithm 1 pairs")
            + (f", {args.episode_batch} episodes per batch, each capture encoded once" if args.episode_batch > 0 and args.all_pairs else "")
            + (", plus each capture paired with itself (label zero)" if args.identity_pairs and args.episode_batch > 0 and args.all_pairs else ""),
            "val_pairs": int(len(va)),
            "split": f"by press-down episode, {args.val_frac:.0%} held out, seed {args.seed}",
            "recipe": d.recipe,
            "collect_command": args.collect_cmd,
        },
        "config": config(args),
        "loss": "paper eq. 3 on normalised outputs, weights alpha, beta, gamma, epsilon = " + str(list(args.loss_weights)),
        "optimizer": f"Adadelta(lr={args.lr})" + (f", cosine-annealed to {args.lr * args.lr_final:g} over {args.epochs} epochs" if args.lr_final < 1.0 else ""),
        "augmentation": {"ft_noise_sigma": list(args.ft_noise)} if any(args.ft_noise) else {},
        "best_epoch": best[1],
        "val_mae": best_row["val_mae"],
        "val_mae_zero_predictor": per_axis_mae(zero_err),
        "history": history,
        "normalization": {k: spec[k] for k in ("image", "poses", "forces", "output") if k in spec},
    }
    with open(os.path.join(args.out, "metrics.json"), "w") as f:
        json.dump(m, f, indent=1)


def preprocess_spec(d: ds.Dataset) -> dict:
    """How a camera frame becomes the model input, as the collector did it (sim_hal::camera::
    Camera::downsample_square): the centred square crop of the render, box-downsampled with integer
    box bounds (`y0 = oy * crop / side`) and rounded means, then the model-size ROI mask (0 = masked)."""
    h, w = d.image_shape
    r = d.recipe
    sw, sh = int(r.get("render_width_px", 640)), int(r.get("render_height_px", 480))
    crop = int(r.get("crop_px", min(sw, sh)))
    p = {
        "source_width": sw,
        "source_height": sh,
        "crop": [(sw - crop) // 2, (sh - crop) // 2, crop, crop],
        "resize": "box-int",
        "output_width": w,
        "output_height": h,
        "mask_fill": 0,
    }
    if d.roi_mask is not None:
        p["roi_mask_rle"] = rle(d.roi_mask)
    return p


def rle(mask: np.ndarray) -> list[int]:
    """Run lengths of a 0/1 mask in row-major order, starting with a run of zeros (possibly empty)."""
    flat = mask.reshape(-1).astype(np.uint8)
    runs, cur, n = [], 0, 0
    for v in flat:
        if v == cur:
            n += 1
        else:
            runs.append(n)
            cur, n = v, 1
    runs.append(n)
    return [int(r) for r in runs]


# ---------------------------------------------------------------- export


def _network(cfg: dict, spec: dict, state_dict: dict) -> Definet:
    side = int(spec["image"]["shape"][2])
    net = Definet(cfg["backbone"], cfg["width_div"], not cfg["no_bn"], not cfg["no_ft"], cfg.get("pool_grid", 1), cfg.get("fusion", "late"), cfg.get("input_pool", 1), side, bool(spec.get("target_ft")))
    net.load_state_dict(state_dict)
    return net


def load_checkpoint(out: str):
    """(network, spec, config, uses force/torque) of MODEL_DIR/checkpoint.pt: one trained network,
    or an ensemble of them (`definet.py ensemble`)."""
    ck = torch.load(os.path.join(out, "checkpoint.pt"), map_location="cpu", weights_only=False)
    cfg = ck["config"]
    if "members" in ck:
        net = Ensemble([(_network(m["config"], m["spec"], m["state_dict"]), m["spec"]) for m in ck["members"]])
    else:
        net = _network(cfg, ck["spec"], ck["state_dict"])
    net.eval()
    return net, ck["spec"], cfg, not cfg["no_ft"]


def backbone_info(cfg: dict) -> dict:
    if "members" in cfg:
        return {"ensemble": [backbone_info(m) for m in cfg["members"]], "combine": cfg["combine"]}
    return {"kind": cfg["backbone"], "width_div": cfg["width_div"], "batch_norm": not cfg["no_bn"], "pool_grid": cfg.get("pool_grid", 1), "fusion": cfg.get("fusion", "late"), "input_pool": cfg.get("input_pool", 1)}


def _onnx_export(module, args, path, in_names, out_names):
    kw = dict(input_names=in_names, output_names=out_names, opset_version=17, do_constant_folding=True)
    try:
        torch.onnx.export(module, args, path, dynamo=False, **kw)
    except TypeError:
        torch.onnx.export(module, args, path, external_data=False, **kw)


def export(out: str, sample=None) -> None:
    import onnx

    net, spec, cfg, use_ft = load_checkpoint(out)
    h, w = spec["image"]["shape"][2:]
    img = torch.zeros(1, 1, h, w)
    feat = torch.zeros(1, net.feat)
    pz = torch.zeros(1, 2, 6)
    fz = torch.zeros(1, 2, 12 if spec.get("target_ft") else 6)
    graphs = {
        "encoder": (net.encoder, (img,), ["image"], ["features"]),
        "head": (
            HeadGraph(net.head),
            (feat, feat, pz) + ((fz,) if use_ft else ()),
            ["features_current", "features_target", "poses"] + (["forces"] if use_ft else []),
            ["delta"],
        ),
        "full": (
            FullGraph(net),
            (img, img, pz) + ((fz,) if use_ft else ()),
            ["image_current", "image_target", "poses"] + (["forces"] if use_ft else []),
            ["delta"],
        ),
    }
    common = dict(spec)
    common["feature_dim"] = net.feat
    common["backbone"] = backbone_info(cfg)
    common["uses_force_torque"] = use_ft
    common["graphs"] = {
        name: {"inputs": {n: list(a.shape) for n, a in zip(ins, args)}, "outputs": {outs[0]: [1, net.feat] if name == "encoder" else [1, 2, 6]}}
        for name, (_, args, ins, outs) in graphs.items()
    }
    for name, (mod, args, ins, outs) in graphs.items():
        path = os.path.join(out, f"{name}.onnx")
        with torch.no_grad():
            _onnx_export(mod, args, path, ins, outs)
        m = onnx.load(path)
        s = dict(common)
        s["role"] = name
        del m.metadata_props[:]
        for k, v in (("vservo.spec", json.dumps(s)), ("vservo.role", name), ("vservo.contract", str(CONTRACT_VERSION))):
            e = m.metadata_props.add()
            e.key, e.value = k, v
        onnx.checker.check_model(m)
        onnx.save(m, path, save_as_external_data=False)
        print(f"exported {path} ({os.path.getsize(path) / 1e6:.2f} MB)")
    with open(os.path.join(out, "spec.json"), "w") as f:
        json.dump(common, f, indent=1)
    import fixture

    fixture.write(out, sample)


def evaluate_cmd(args) -> None:
    """Validation MAE of a trained model on the held-out episodes of other folders (split as `train`
    splits them), overall and on the pairs near the target, where the servo loop settles."""
    torch.set_num_threads(args.threads)
    net, spec, _, use_ft = load_checkpoint(args.model)
    d = ds.load_many(args.data, args.label)
    _, va = split_by_episode(d, args.val_frac, args.seed)
    if args.all:
        va = np.arange(d.n_pairs)
    _, _, err = evaluate(net, d, va, spec, use_ft)
    out = {"model": os.path.abspath(args.model), "data": [os.path.abspath(x) for x in args.data], "label": args.label, "pairs": int(len(va)), "val_mae": per_axis_mae(err)}
    if d.fabric_offset is not None:
        # How far the fabric label is from the pad label on these pairs: the slip between captures.
        shift = np.abs(np.degrees(ds.wrap_angle(d.fabric_offset[d.target[va], :, 5] - d.fabric_offset[d.current[va], :, 5])))
        out["fabric_minus_pad_rz_deg"] = {"mean": shift.mean(0).round(3).tolist(), "p90": np.percentile(shift, 90, axis=0).round(3).tolist(), "share_over_0.1": (shift > 0.1).mean(0).round(3).tolist()}
    lab = d.delta[va]
    near = (np.abs(lab[:, :, :2]).max(axis=(1, 2)) <= args.near_mm * 1e-3) & (np.abs(np.degrees(lab[:, :, 5])).max(axis=1) <= args.near_deg)
    if near.any():
        out["near"] = {"within_mm": args.near_mm, "within_deg": args.near_deg, "pairs": int(near.sum()), "val_mae": per_axis_mae(err[near])}
    print(json.dumps(out, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description="Multimodal DEFINET: train and export")
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True, nargs="+", help="dataset folder(s) written by `vservo collect`")
    t.add_argument("--out", required=True, help="model folder, e.g. models/definet-small")
    t.add_argument("--backbone", choices=sorted(BACKBONES), default="small")
    t.add_argument("--width-div", type=int, default=1, help="divide every conv width by this (vgg16 at /4: 4)")
    t.add_argument("--no-bn", action="store_true", help="plain VGG convs without batch norm (as in the paper)")
    t.add_argument("--no-ft", action="store_true", help="ablation: no force/torque input")
    t.add_argument("--label", choices=ds.LABELS, default="pad", help="pad: the pads' pose difference (the paper's); fabric: corrected by how the cloth slipped under each pad between the two captures, where the fabric says the pad should go (data with slip_* fields)")
    t.add_argument("--pool-grid", type=int, default=1, help="average-pool the feature map into N x N cells and flatten (1: the paper's global average pooling)")
    t.add_argument("--fusion", choices=["late", "early"], default="late", help="late: the paper's Siamese branches, subtracted after the backbone; early: current, target and their difference as three input channels of one backbone (the encoder only pools the image)")
    t.add_argument("--input-pool", type=int, default=1, help="average-pool the input image by this first, inside the graph (2: a 128 x 128 image is seen at 64 x 64)")
    t.add_argument("--target-ft", action="store_true", help="also give the head the wrench at the target image's capture (per arm after the current one: forces [1, 2, 12]); the paper gives the current one only")
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument("--batch", type=int, default=32)
    t.add_argument("--lr", type=float, default=1.0, help="Adadelta learning rate")
    t.add_argument("--loss-weights", type=float, nargs=4, default=[1.0, 1.0, 1.0, 1.0], metavar=("ALPHA", "BETA", "GAMMA", "EPSILON"))
    t.add_argument("--algorithm1-pairs-only", dest="all_pairs", action="store_false", help="train on Algorithm 1's 4 pairs per press only (default: all 20 ordered pairs of the 5 captures)")
    t.add_argument("--val-frac", type=float, default=0.15)
    t.add_argument("--seed", type=int, default=0, help="the validation split's draw (and the initialisation's, unless --init-seed)")
    t.add_argument("--init-seed", type=int, default=None, help="the initialisation, batch order and augmentation draw (default: --seed): another network on the same split and normalisation, e.g. an ensemble member")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--collect-cmd", default="", help="the `vservo collect` command(s) that made the data, for metrics.json")
    t.add_argument("--episode-batch", type=int, default=8, help="press-down episodes per batch, each capture encoded once for all its pairs (0: batches of --batch pairs)")
    t.add_argument("--init", default="", help="fine-tune: start from MODEL_DIR/checkpoint.pt, keep its normalisation and validation episodes (--data must start with its folders)")
    t.add_argument("--identity-pairs", action="store_true", help="with --episode-batch: also train on (capture, itself) with the label zero")
    t.add_argument("--lr-final", type=float, default=1.0, help="cosine-anneal the learning rate to lr * this over the run (1: constant, as in the paper)")
    t.add_argument("--ft-noise", type=float, nargs=6, default=[0.0] * 6, metavar=("FX", "FY", "FZ", "TX", "TY", "TZ"), help="augment wrenches with white noise and a per-sample residual bias of this sigma (N, N m)")
    t.add_argument("--max-minutes", type=float, default=0.0, help="stop after the epoch that crosses this budget (0: none)")
    t.set_defaults(func=train)
    e = sub.add_parser("export")
    e.add_argument("--out", required=True)
    e.set_defaults(func=lambda a: export(a.out))
    n = sub.add_parser("ensemble", help="one model folder that averages several trained networks' predictions (same data and split)")
    n.add_argument("--members", required=True, nargs="+", help="trained model folders (checkpoint.pt)")
    n.add_argument("--out", required=True)
    n.set_defaults(func=make_ensemble)
    v = sub.add_parser("eval", help="a model's MAE on the held-out episodes of --data (overall and near the target)")
    v.add_argument("--model", required=True)
    v.add_argument("--data", required=True, nargs="+")
    v.add_argument("--val-frac", type=float, default=0.15)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--all", action="store_true", help="every pair of --data, not only the held-out episodes")
    v.add_argument("--label", choices=ds.LABELS, default="pad", help="score against the pad or the fabric label (see train --label)")
    v.add_argument("--near-mm", type=float, default=1.0)
    v.add_argument("--near-deg", type=float, default=1.0)
    v.add_argument("--threads", type=int, default=2)
    v.set_defaults(func=evaluate_cmd)
    a = ap.parse_args()
    a.func(a)


if __name__ == "__main__":
    main()
