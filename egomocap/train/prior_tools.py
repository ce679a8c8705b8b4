"""`egomocap prior reconstruct | interpolate`: look inside a trained motion prior.

- reconstruct: encode and decode every window of a dataset clip, print the per-joint error.
- interpolate: decode the straight line between the latents of two windows (or two samples of
  the prior) and draw the decoded
  skeleton sequences, one row per step (like the paper's Fig. 3), to judge the latent space's
  smoothness.
- table: the validation figures of trained priors (their .json records) as a Markdown table.
"""

from pathlib import Path

import cv2
import numpy as np
import torch

from ego_global_optimizer.priors import WINDOW
from ego_msgs_py.skeleton import DRAW_EDGES
from egomocap.train.prior import clip_windows


def reconstruction_errors_mm(prior, windows):
    """Per-window, per-frame, per-joint reconstruction error (N, T, 15) in millimetres."""
    with torch.no_grad():
        x = torch.from_numpy(np.ascontiguousarray(windows))
        return 1000.0 * torch.linalg.vector_norm(prior.reconstruct(x) - x, dim=-1).numpy()


def latent_of(prior, spec):
    """'clip.npz:FRAME' -> the latent of the window starting at FRAME; 'random:SEED' -> a sample of
    the prior N(0, I)."""
    source, _, value = str(spec).rpartition(":")
    if not source or not value.isdigit():
        raise ValueError(f"latent '{spec}' must be written CLIP.npz:FIRST_FRAME or random:SEED")
    if source == "random":
        return torch.randn(1, prior.latent_size, generator=torch.Generator().manual_seed(int(value)))
    windows = clip_windows(Path(source), prior.kind)
    start = int(value)
    if start >= len(windows):
        raise ValueError(f"latent '{spec}': the clip has windows starting at 0..{len(windows) - 1} only")
    with torch.no_grad():
        return prior.encode(torch.from_numpy(windows[start:start + 1]))


def interpolation_picture(prior, za, zb, path, steps=5, panel=150):
    """Draw decode((1 - a) z_a + a z_b) for ``steps`` values of a from 0 to 1; returns the image."""
    with torch.no_grad():
        alphas = torch.linspace(0.0, 1.0, steps)[:, None]
        decoded = prior.decode((1 - alphas) * za + alphas * zb).numpy()             # (steps, T, 15, 3)
    # Front view: camera frame (x right, z down the body) or gravity frame (y left, z up).
    if prior.kind == "local":
        horizontal, vertical = decoded[..., 0], decoded[..., 2]
    else:
        horizontal, vertical = -decoded[..., 1], -decoded[..., 2]
    lo_h, hi_h = horizontal.min(), horizontal.max()
    lo_v, hi_v = vertical.min(), vertical.max()
    scale = 0.9 * panel / max(2.0 * (hi_h - lo_h), hi_v - lo_v, 1e-6)  # frames sit half a panel apart
    image = np.full((steps * panel + 30, WINDOW * panel // 2 + panel, 3), 255, np.uint8)
    for row in range(steps):
        top = row * panel + 30
        cv2.putText(image, f"a={float(alphas[row]):.2f}", (4, top + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        for frame in range(WINDOW):
            left = frame * panel // 2 + panel // 2
            shade = int(200 * (1 - frame / (WINDOW - 1)))
            colour = (shade, 80, 255 - shade)  # BGR: from red (first frame) to blue (last)
            u = left + panel // 4 + (horizontal[row, frame] - 0.5 * (lo_h + hi_h)) * scale
            v = top + (vertical[row, frame] - lo_v) * scale
            for a, b in DRAW_EDGES:
                cv2.line(image, (int(u[a]), int(v[a])), (int(u[b]), int(v[b])), colour, 1, cv2.LINE_AA)
    cv2.putText(image, f"{prior.kind} {prior.config['arch']} prior: latent interpolation, frames left to right",
                (4, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: cannot write the picture")
    return image


def figures_table(records):
    lines = ["| prior | architecture | val reconstruction MPJPE (mm) | training time (s) | parameters | file size (MB) |",
             "|---|---|---|---|---|---|"]
    for record in records:
        config = record["config"]
        name = config["arch"] + (" (paper size)" if config.get("latent") == 2048 else "")
        if config.get("linear_path"):
            name += " + linear path (ours)"
        if config["arch"] == "gmm":
            name = f"gmm, {config['components']} components (projection onto its {config['pca']}-d PCA space)"
        lines.append(f"| {record['kind']} | {name} | {record['validation']['reconstruction_mpjpe_mm']:.1f} | "
                     f"{record['training']['seconds_this_run']:.0f} | {record['parameters']:,} | "
                     f"{record['file_bytes'] / 1e6:.2f} |")
    return "\n".join(lines)
