"""Writes MODEL/README.md from MODEL/metrics.json: data recipe, training run, per-axis validation MAE.

    python training/model_card.py models/NAME "one-line description"
"""

from __future__ import annotations

import json
import os
import sys


def command_flags(c: dict) -> str:
    """The train.sh options that reproduce a run, from its recorded config."""
    out = []
    # (config key, train.sh flag, default): a switch where the default is False, else a valued
    # option written when it differs from its default; in the order train.sh prints them.
    options = [
        ("no_ft", "--no-ft", False),
        ("fusion", "--fusion", "late"),
        ("input_pool", "--input-pool", 1),
        ("pool_grid", "--pool-grid", 1),
        ("target_ft", "--target-ft", False),
        ("label", "--label", "pad"),
        ("seed", "--seed", 0),
    ]
    for key, flag, default in options:
        value = c.get(key, default)
        if default is False:
            if value:
                out.append(flag)
        elif value != default:
            out.append(f"{flag} {value}")
    if c.get("init_seed") is not None and c.get("init_seed") != c.get("seed", 0):
        out.append(f"--init-seed {c['init_seed']}")
    if c.get("init"):
        out.append(f"--init {c['init']}")
    out.append(f"--epochs {c['epochs']}")
    if c.get("lr", 1.0) != 1.0:
        out.append(f"--lr {c['lr']:g}")
    if c.get("lr_final", 1.0) != 1.0:
        out.append(f"--lr-final {c['lr_final']:g}")
    if c.get("identity_pairs"):
        out.append("--identity-pairs")
    if list(c.get("loss_weights", [1.0] * 4)) != [1.0] * 4:
        out.append("--loss-weights " + " ".join(f"{w:g}" for w in c["loss_weights"]))
    if any(c.get("ft_noise", [])):
        out.append("--ft-noise " + " ".join(f"{w:g}" for w in c["ft_noise"]))
    out.append(f"--threads {c['threads']}")
    if c.get("max_minutes"):
        out.append(f"--max-minutes {c['max_minutes']:g}")
    return " " + " ".join(out)


def main(model_dir: str, about: str) -> None:
    m = json.load(open(os.path.join(model_dir, "metrics.json")))
    d, c = m["dataset"], m["config"]
    v, z = m["val_mae"], m["val_mae_zero_predictor"]
    hist = m["history"]
    rows = []
    for arm in ("arm_a", "arm_b"):
        a, b = v[arm], z[arm]
        rows.append(
            f"| {arm[-1].upper()} | {a['x_mm']:.2f} ({b['x_mm']:.2f}) | {a['y_mm']:.2f} ({b['y_mm']:.2f}) | "
            f"{a['rz_deg']:.2f} ({b['rz_deg']:.2f}) |"
        )
    epochs = "\n".join(
        f"| {h['epoch']} | {h.get('train_samples', '')} | {h['train_loss']:.4f} | {h['val_loss']:.4f} | {h['seconds']:.0f} |" for h in hist
    )
    flags = command_flags(c)
    ft = "yes" if m["uses_force_torque"] else "no (the paper's ablation)"
    if m["uses_force_torque"] and c.get("target_ft"):
        ft = "yes, the current wrench and the one captured with the target image"
    g = c.get("pool_grid", 1)
    pooling = "global average pooling (the paper's)" if g == 1 else f"average pooling into {g} x {g} cells, flattened"
    table = "\n".join(rows)
    label = (
        "the fabric label (the pads' pose difference corrected by how the cloth slipped under each pad between the two captures: where the fabric says the pad should go); the validation MAE below is against it"
        if c.get("label", "pad") == "fabric"
        else "the pads' pose difference (the paper's)"
    )
    augment = f"; F/T noise augmentation sigma {m['augmentation']['ft_noise_sigma']}" if m.get("augmentation", {}).get("ft_noise_sigma") else ""
    base = ""
    bp = os.path.join(model_dir, "metrics_base.json")
    if c.get("init") and os.path.exists(bp):
        b = json.load(open(bp))
        bc = b["config"]
        base = (
            f"\n- Fine-tuned from a model trained by `training/train.sh {','.join(b['dataset'].get('dirs', []))} MODEL{command_flags(bc)}`"
            f" ({b['optimizer']}; best epoch {b['best_epoch']} of {len(b['history'])}); its metrics are in `metrics_base.json`."
        )
    text = f"""# {m['model']}

{about}

- Backbone `{c['backbone']}` (width divisor {c['width_div']}, batch norm {not c['no_bn']}); the
  feature-map difference by {pooling}; force/torque input {ft}; 128x128 grayscale input.
- Data: {d['pairs']} pairs, {d['split']}: {d['train_pairs']} training pairs
  ({d.get('train_samples_per_epoch')} samples per epoch: {d.get('train_sampling', '')}), {d['val_pairs']} validation pairs.
  Made by `{m['dataset'].get('collect_command', '')}`.
- Labels: {label}.
- Training: `training/train.sh {','.join(d.get('dirs', []))} {model_dir}{flags}`
  ({m['optimizer']}, {m['loss']}{augment}); best epoch {m['best_epoch']} of {len(hist)}.{base}

Validation MAE per servoed axis (in brackets: predicting no motion), mm and deg:

| arm | x mm | y mm | rz deg |
|---|---|---|---|
{table}

| epoch | samples | train loss | val loss | s |
|---|---|---|---|---|
{epochs}

Inputs, outputs, units and normalisation: `spec.json` (the same JSON is in each ONNX file's
`metadata_props["vservo.spec"]`); see `training/README.md`. `fixture/` holds one validation pair
with PyTorch's and onnxruntime's outputs for `perception/tests/parity.rs`.
"""
    with open(os.path.join(model_dir, "README.md"), "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "Multimodal DEFINET trained on the simulator.")
