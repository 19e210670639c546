"""Reader for the datasets that `vservo collect` writes (paper Algorithm 1).

A dataset folder holds the model-size (ROI-applied, cropped, resized) grayscale images and one JSON
file of labels. Every pair is

    (target image I_j, current image I_{j-1}, current poses r_{j-1} of both arms,
     current wrenches F_{j-1} of both arms)  ->  label r_j - r_{j-1} of both arms

in SI units (m, rad, N, N m). The reader turns whatever the collector wrote into numpy arrays:

    images   uint8  [n_images, H, W]
    target   int64  [n_pairs]   index into images
    current  int64  [n_pairs]
    poses    float64 [n_pairs, 2, 6]   x, y, z [m], rx, ry, rz [rad] per arm, in the arm's base frame
    wrenches float64 [n_pairs, 2, 6]   fx, fy, fz [N], tx, ty, tz [N m] per arm, sensor frame
    delta    float64 [n_pairs, 2, 6]   r* - r per arm, same units as poses (angles wrapped to (-pi, pi])
    roi_mask uint8  [H, W] or None     1 where the pixel is used, 0 where masked

`load(dir)` dispatches on what it finds in the folder; `synth.py` writes the same layout as the
collector so that the pipeline can be exercised without the simulator.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np
from PIL import Image


@dataclass
class Dataset:
    images: np.ndarray
    target: np.ndarray
    current: np.ndarray
    poses: np.ndarray
    wrenches: np.ndarray
    delta: np.ndarray
    roi_mask: np.ndarray | None
    recipe: dict = field(default_factory=dict)
    episode: np.ndarray | None = None  # press-down index per pair, for a split that never shares an episode
    # Captured states (image index, pose, wrench) per episode in capture order, when the format has them.
    states: dict | None = None
    # With label="fabric": per image, the fabric-consistent pose minus the pad's (2 x 6, base frame),
    # added to every label formed from the images (all_ordered_pairs too).
    fabric_offset: np.ndarray | None = None
    # The wrench at each pair's target capture (n_pairs x 2 x 6), where the format records it.
    wrenches_target: np.ndarray | None = None

    @property
    def n_pairs(self) -> int:
        return int(self.target.shape[0])

    @property
    def image_shape(self) -> tuple[int, int]:
        return int(self.images.shape[1]), int(self.images.shape[2])


def wrap_angle(a):
    """Wraps angles in radians to (-pi, pi]."""
    return np.asarray(a) - 2.0 * np.pi * np.floor((np.asarray(a) + np.pi) / (2.0 * np.pi))


def _read_png_gray(path: str) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("L"), dtype=np.uint8)


_UNIT_SCALE = {"m": 1.0, "mm": 1e-3, "rad": 1.0, "deg": math.pi / 180.0, "n": 1.0, "nm": 1.0, "n_m": 1.0, "n m": 1.0}


def _scale_for(units: dict, key: str, default: str) -> float:
    u = str(units.get(key, default)).strip().lower()
    if u not in _UNIT_SCALE:
        raise ValueError(f"dataset: unknown unit {u!r} for {key} (accepted: {sorted(_UNIT_SCALE)})")
    return _UNIT_SCALE[u]


def _pose_to_si(a: np.ndarray, units: dict) -> np.ndarray:
    a = np.array(a, dtype=np.float64).reshape(-1, 2, 6)
    a[..., :3] *= _scale_for(units, "pos", "m")
    a[..., 3:] *= _scale_for(units, "rot", "rad")
    return a


def _wrench_to_si(a: np.ndarray, units: dict) -> np.ndarray:
    a = np.array(a, dtype=np.float64).reshape(-1, 2, 6)
    a[..., :3] *= _scale_for(units, "force", "N")
    a[..., 3:] *= _scale_for(units, "torque", "Nm")
    return a


def _pick(d: dict, *names):
    for n in names:
        if n in d:
            return d[n]
    raise KeyError(f"none of {names} in {sorted(d)}")


# Yaw of each arm's base frame about the cell's z axis (sim_hal::base_in_cell): a base-frame vector
# is the cell-frame one turned by -yaw.
BASE_YAW_RAD = (-np.pi / 2, np.pi / 2)
LABELS = ("pad", "fabric")


def fabric_offsets(pad_cell: np.ndarray, slip: np.ndarray) -> np.ndarray:
    """Per capture (n x 2 arms), the fabric-consistent pose minus the pad pose in each arm's base
    frame (n x 2 x 6; x, y, rz non-zero). The patch stuck to a pad sits where the pad pose P
    composed with its slip S (sim_hal::cloth::PadSlip: shift in the pad frame, turn) would have
    put it unslipped: P * S. A pair's fabric label is its pad label plus the difference of its two
    captures' offsets: exactly P_t S_t S_c^-1 - P_c in rz, and in x-y up to the (turn difference x
    shift) cross term, which is zero while the shift is (it is in 95 % of the captures)."""
    th = pad_cell[:, :, 5]
    sx, sy = slip[:, :, 0], slip[:, :, 1]
    cx = np.cos(th) * sx - np.sin(th) * sy
    cy = np.sin(th) * sx + np.cos(th) * sy
    out = np.zeros(pad_cell.shape[:2] + (6,))
    for a, yaw in enumerate(BASE_YAW_RAD):
        c, s_ = np.cos(-yaw), np.sin(-yaw)
        out[:, a, 0] = c * cx[:, a] - s_ * cy[:, a]
        out[:, a, 1] = s_ * cx[:, a] + c * cy[:, a]
    out[:, :, 5] = slip[:, :, 2]
    return out


def load_collect_v1(root: str, meta_all: dict, label: str = "pad") -> Dataset:
    """`vservo-collect-v1` (sim-hal/src/collect/README.md): labels.json {"meta", "pairs"}, the images
    as raw records in target.u8 / current.u8 (record i belongs to pair i), roi_mask.u8 (255 = kept).

    label "pad" (the paper's): r_target - r_current of the pads. "fabric": where the fabric says
    the pad should go, the pad label corrected by how the patch under each pad slipped between the
    two captures (needs the pairs' slip_current / slip_target)."""
    meta = meta_all["meta"]
    pairs = meta_all["pairs"]
    n, side = int(meta["pairs"]), int(meta["image_side_px"])
    if len(pairs) != n:
        raise ValueError(f"{root}/labels.json: meta.pairs is {n} but {len(pairs)} pairs are listed")
    files = meta.get("images", {})

    def records(name: str, count: int) -> np.ndarray:
        path = os.path.join(root, name)
        a = np.fromfile(path, dtype=np.uint8)
        if a.size != count * side * side:
            raise ValueError(f"{path}: {a.size} bytes, expected {count} x {side} x {side}")
        return a.reshape(count, side, side)

    tgt = records(files.get("target", "target.u8"), n)
    cur = records(files.get("current", "current.u8"), n)
    mask = (records(files.get("roi_mask", "roi_mask.u8"), 1)[0] > 127).astype(np.uint8)
    delta = np.array([p["label"] for p in pairs], dtype=np.float64).reshape(n, 2, 6)
    offset = None
    if label == "fabric":
        try:
            pad = np.array([[p["pad_target_cell"] for p in pairs], [p["pad_current_cell"] for p in pairs]], dtype=np.float64)
            slip = np.array([[p["slip_target"] for p in pairs], [p["slip_current"] for p in pairs]], dtype=np.float64)
        except KeyError as e:
            raise ValueError(f"{root}/labels.json: label 'fabric' needs the pairs' {e} (collected before slips were recorded: collect again)") from e
        # Per image: targets then currents, as the images are stacked below.
        offset = fabric_offsets(pad.reshape(2 * n, 2, 6), slip.reshape(2 * n, 2, 3))
        delta = delta + offset[:n] - offset[n:]
    elif label != "pad":
        raise ValueError(f"label {label!r}: expected one of {LABELS}")
    delta[..., 3:] = wrap_angle(delta[..., 3:])
    # The captures of each episode: state 0 is the current image of step 1, state j the target of step j.
    states: dict = {}
    for i, p in enumerate(pairs):
        e, j = int(p["episode"]), int(p["step"])
        st = states.setdefault(e, {})
        if j == 1:
            st[0] = (n + i, np.array(p["pose_current"], dtype=np.float64), np.array(p["wrench_current"], dtype=np.float64))
        st[j] = (i, np.array(p["pose_target"], dtype=np.float64), np.array(p["wrench_target"], dtype=np.float64))
    states = {e: [st[k] for k in sorted(st)] for e, st in states.items()}
    return Dataset(
        images=np.concatenate([tgt, cur]),
        target=np.arange(n, dtype=np.int64),
        current=np.arange(n, 2 * n, dtype=np.int64),
        poses=np.array([p["pose_current"] for p in pairs], dtype=np.float64).reshape(n, 2, 6),
        wrenches=np.array([p["wrench_current"] for p in pairs], dtype=np.float64).reshape(n, 2, 6),
        delta=delta,
        roi_mask=mask,
        recipe={k: v for k, v in meta.items() if k not in ("images",)},
        episode=np.array([p["episode"] for p in pairs], dtype=np.int64),
        states=states,
        fabric_offset=offset,
        wrenches_target=np.array([p["wrench_target"] for p in pairs], dtype=np.float64).reshape(n, 2, 6),
    )


def pair_label(d: Dataset, i_img: int, pose_i: np.ndarray, k_img: int, pose_k: np.ndarray) -> np.ndarray:
    """The label of the pair (current capture i, target capture k) of one episode: pose_k - pose_i,
    corrected by the fabric offsets of the two images when d carries them (label "fabric"), angles
    wrapped. Every pair formed from d.states goes through here, so the label option holds for all."""
    dl = pose_k - pose_i
    if d.fabric_offset is not None:
        dl = dl + d.fabric_offset[k_img] - d.fabric_offset[i_img]
    dl[:, 3:] = wrap_angle(dl[:, 3:])
    return dl


def all_ordered_pairs(d: Dataset, episodes) -> Dataset:
    """Every ordered pair (current i, target k), i != k, of the captures within each given episode:
    5 captures give 20 pairs where Algorithm 1 forms 4 (j-1 -> j). The label is pose_k - pose_i
    (angles wrapped), the pose and wrench inputs those of capture i, exactly as Algorithm 1 labels
    its pairs. Shares d's images."""
    if d.states is None:
        raise ValueError("dataset has no per-episode states")
    tgt, cur, poses, wr, wt, de, ep = [], [], [], [], [], [], []
    for e in episodes:
        st = d.states.get(int(e), [])
        for i, (ii, pi, fi) in enumerate(st):
            for k, (ik, pk, fk) in enumerate(st):
                if i == k:
                    continue
                dl = pair_label(d, ii, pi, ik, pk)
                tgt.append(ik)
                cur.append(ii)
                poses.append(pi)
                wr.append(fi)
                wt.append(fk)
                de.append(dl)
                ep.append(e)
    return Dataset(
        images=d.images,
        target=np.array(tgt, dtype=np.int64),
        current=np.array(cur, dtype=np.int64),
        poses=np.array(poses),
        wrenches=np.array(wr),
        delta=np.array(de),
        roi_mask=d.roi_mask,
        recipe=d.recipe,
        episode=np.array(ep, dtype=np.int64),
        states=d.states,
        fabric_offset=d.fabric_offset,
        wrenches_target=np.array(wt),
    )


def load(root: str, label: str = "pad") -> Dataset:
    """Loads a dataset folder written by `vservo collect` (or by `synth.py`).

    Raises ValueError with the file and field when the layout is not understood.
    """
    labels_path = None
    for name in ("labels.json", "dataset.json", "pairs.json", "index.json"):
        p = os.path.join(root, name)
        if os.path.exists(p):
            labels_path = p
            break
    if labels_path is None:
        raise ValueError(f"{root}: no labels.json/dataset.json/pairs.json/index.json")
    with open(labels_path) as f:
        meta = json.load(f)
    if meta.get("meta", {}).get("format") == "vservo-collect-v1":
        return load_collect_v1(root, meta, label)
    if label != "pad":
        raise ValueError(f"{labels_path}: label {label!r} needs the vservo-collect-v1 format (pad slips)")
    units = meta.get("units", {})
    pairs = _pick(meta, "pairs", "samples")

    image_index: dict[str, int] = {}
    images: list[np.ndarray] = []

    def image_id(ref) -> int:
        if isinstance(ref, int):
            ref = meta["images"][ref]
        if ref not in image_index:
            image_index[ref] = len(images)
            images.append(_read_png_gray(os.path.join(root, ref)))
        return image_index[ref]

    tgt, cur, poses, wr, de, ep = [], [], [], [], [], []
    for k, p in enumerate(pairs):
        try:
            tgt.append(image_id(_pick(p, "target", "target_image")))
            cur.append(image_id(_pick(p, "current", "current_image")))
            poses.append(_pick(p, "current_pose", "poses", "pose"))
            wr.append(_pick(p, "current_wrench", "wrenches", "wrench", "forces"))
            de.append(_pick(p, "delta", "label", "pose_delta"))
            ep.append(p.get("episode", k))
        except KeyError as e:
            raise ValueError(f"{labels_path}: pair {k}: {e}") from e
    poses_a = _pose_to_si(np.array(poses), units)
    delta_a = _pose_to_si(np.array(de), units)
    delta_a[..., 3:] = wrap_angle(delta_a[..., 3:])
    mask = None
    mask_ref = meta.get("roi_mask")
    if isinstance(mask_ref, str) and os.path.exists(os.path.join(root, mask_ref)):
        mask = (_read_png_gray(os.path.join(root, mask_ref)) > 127).astype(np.uint8)
    imgs = np.stack(images)
    if mask is not None and mask.shape != imgs.shape[1:]:
        raise ValueError(f"{root}: roi mask is {mask.shape}, images are {imgs.shape[1:]}")
    return Dataset(
        images=imgs,
        target=np.array(tgt, dtype=np.int64),
        current=np.array(cur, dtype=np.int64),
        poses=poses_a,
        wrenches=_wrench_to_si(np.array(wr), units),
        delta=delta_a,
        roi_mask=mask,
        recipe=meta.get("recipe", {}),
        episode=np.array(ep, dtype=np.int64),
    )


def load_many(roots: list[str], label: str = "pad") -> Dataset:
    """Concatenates several dataset folders (e.g. collections with different seeds); episode numbers
    are offset so that the split by episode never mixes folders' episodes."""
    parts = [load(r, label) for r in roots]
    if len(parts) == 1:
        return parts[0]
    shapes = {p.image_shape for p in parts}
    if len(shapes) != 1:
        raise ValueError(f"datasets {roots} have different image sizes {shapes}")
    masks = [p.roi_mask for p in parts]
    if any(m is None for m in masks) or any(not np.array_equal(masks[0], m) for m in masks[1:]):
        raise ValueError(f"datasets {roots} do not share one ROI mask")
    images, tgt, cur, ep = [], [], [], []
    states: dict | None = {} if all(p.states is not None for p in parts) else None
    off_img, off_ep = 0, 0
    for p in parts:
        if states is not None:
            for e, st in p.states.items():
                states[e + off_ep] = [(ii + off_img, po, wr) for ii, po, wr in st]
        images.append(p.images)
        tgt.append(p.target + off_img)
        cur.append(p.current + off_img)
        e = p.episode if p.episode is not None else np.arange(p.n_pairs)
        ep.append(e + off_ep)
        off_img += p.images.shape[0]
        off_ep += int(e.max()) + 1
    recipe = dict(parts[0].recipe)
    recipe["parts"] = [{"dir": os.path.abspath(r), **p.recipe} for r, p in zip(roots, parts)]
    recipe["pairs"] = int(sum(p.n_pairs for p in parts))
    return Dataset(
        images=np.concatenate(images),
        target=np.concatenate(tgt),
        current=np.concatenate(cur),
        poses=np.concatenate([p.poses for p in parts]),
        wrenches=np.concatenate([p.wrenches for p in parts]),
        delta=np.concatenate([p.delta for p in parts]),
        roi_mask=masks[0],
        recipe=recipe,
        episode=np.concatenate(ep),
        states=states,
        fabric_offset=np.concatenate([p.fabric_offset for p in parts]) if label == "fabric" else None,
        wrenches_target=np.concatenate([p.wrenches_target for p in parts]) if all(p.wrenches_target is not None for p in parts) else None,
    )
