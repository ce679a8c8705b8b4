"""`egomocap train-prior`: train a motion prior on the windows of an `egomocap dataset` folder.

Training windows: every 10-frame window (stride 1) of the train split's clips, mirrored left-right
as well (a mirrored person moves as plausibly), in the prior's representation (see
:mod:`ego_global_optimizer.priors`). Validation: every window of the val split, unmirrored; the
figure is the reconstruction MPJPE in millimetres (posterior mean -> decoder), in the prior's own
frame (all its frames are rigid, so millimetres mean the same in each).

Loss (paper Eq. 1): mean squared error of the normalised window + ``beta`` x KL divergence to
N(0, I) per window, divided by the window's 450 numbers so that ``beta`` does not depend on the
latent size. Adam, cosine learning-rate decay, CPU only, seeded. A checkpoint is written after
every epoch beside the output (``<out>.ckpt``); ``--resume`` continues from it.
"""

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ego_global_optimizer.priors import (
    DEFAULT_CONFIGS,
    FEATURES,
    WINDOW,
    MotionPrior,
    parameter_count,
    prior_frames,
    to_prior_frame,
)
from ego_msgs_py.skeleton import MIRROR

GLOBAL_FRAMES = {"gravity": "global_gravity", "first_camera": "global_first_camera"}




def load_manifest(data_dir):
    path = Path(data_dir) / "manifest.json"
    try:
        return json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"dataset {data_dir}: cannot read manifest.json ({err.strerror}); "
                         "make one with `egomocap dataset`") from None


def sliding_windows(array, length=WINDOW):
    """(T, ...) -> (T - length + 1, length, ...) views, stride 1 (none if T < length)."""
    if len(array) < length:
        return np.zeros((0, length) + array.shape[1:], dtype=array.dtype)
    return np.lib.stride_tricks.sliding_window_view(array, length, axis=0).transpose(
        (0, array.ndim) + tuple(range(1, array.ndim)))


def mirror_windows(windows, kind):
    """Left-right mirror image of windows (N, T, 15, 3) in their own frame."""
    axis = 0 if kind in ("local", "global_first_camera") else 1  # camera x is right; gravity frame y is left
    mirrored = windows[:, :, list(MIRROR)].copy()
    mirrored[..., axis] *= -1.0
    return mirrored


def clip_windows(npz_path, kind):
    """All windows of one dataset clip in the representation ``kind``: (N, 10, 15, 3) float32."""
    data = np.load(npz_path)
    if kind == "local":
        return sliding_windows(data["local"]).astype(np.float32)
    world = torch.from_numpy(sliding_windows(data["global"]).astype(np.float64))
    cameras = torch.from_numpy(sliding_windows(data["cam_to_world"]).astype(np.float64))
    rotation, translation = prior_frames(kind, world, cameras)
    return to_prior_frame(world, rotation, translation).numpy().astype(np.float32)


def split_windows(data_dir, kind, split):
    manifest = load_manifest(data_dir)
    clips = [c for c in manifest["clips"] if c["split"] == split]
    parts = [clip_windows(Path(data_dir) / c["file"], kind) for c in clips]
    parts = [p for p in parts if len(p)]
    if not parts:
        raise ValueError(f"dataset {data_dir}: no {split} clip of {WINDOW} frames or more")
    return np.concatenate(parts), manifest, [c["clip"] for c in clips]


def manifest_digest(manifest):
    return hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()[:16]


def git_commit():
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parents[1])
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"




def validation_mpjpe_mm(prior, windows, batch=1024):
    prior.eval()
    errors = []
    with torch.no_grad():
        for start in range(0, len(windows), batch):
            x = torch.from_numpy(windows[start:start + batch])
            errors.append(torch.linalg.vector_norm(prior.reconstruct(x) - x, dim=-1).mean(dim=(1, 2)))
    return 1000.0 * float(torch.cat(errors).mean())


def _progress(epoch, epochs, step, steps, loss, started):
    done = (epoch * steps + step) / (epochs * steps)
    bar = "#" * int(30 * done)
    eta = (time.monotonic() - started) / max(done, 1e-9) * (1 - done)
    sys.stderr.write(f"\r  epoch {epoch + 1}/{epochs} [{bar:<30}] loss {loss:.4f}  eta {eta:4.0f} s")
    sys.stderr.flush()


def train_prior(data_dir, kind, arch, out, epochs=20, batch=64, lr=1e-3, beta=0.01, seed=0, resume=False,
                config=None, threads=2, log=print):
    """Train and save a prior; returns its metadata (also stored in the file and a .json beside)."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    checkpoint_path = out.with_suffix(out.suffix + ".ckpt")
    config = dict(config or DEFAULT_CONFIGS[arch])

    train, manifest, train_clips = split_windows(data_dir, kind, "train")
    val, _, val_clips = split_windows(data_dir, kind, "val")
    train = np.concatenate([train, mirror_windows(train, kind)])
    flat = train.reshape(len(train), WINDOW, FEATURES)
    mean = flat.reshape(-1, FEATURES).mean(0)
    std = flat.reshape(-1, FEATURES).std(0) + 1e-3  # 1 mm floor: coordinates that barely move
    prior = MotionPrior(kind, config, mean, std)
    if config.get("linear_path"):
        prior.network.init_linear_path(prior.normalise(torch.from_numpy(train)))
    log(f"{kind} {arch}: {len(train)} training windows (mirrored), {len(val)} val windows, "
        f"{parameter_count(prior)} parameters")

    started_wall = time.monotonic()
    show_progress = sys.stderr.isatty()
    if arch == "gmm":
        prior.network.fit(prior.normalise(torch.from_numpy(train)), seed=seed)
        history = []
    else:
        optimiser = torch.optim.Adam(prior.parameters(), lr=lr)
        steps = len(train) // batch
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, epochs * steps)
        first_epoch, history = 0, []
        if resume and checkpoint_path.exists():
            state = torch.load(checkpoint_path, weights_only=True)
            prior.load_state_dict(state["prior"])
            optimiser.load_state_dict(state["optimiser"])
            schedule.load_state_dict(state["schedule"])
            first_epoch, history = state["epoch"] + 1, state["history"]
            rng.bit_generator.state = state["numpy_rng"]
            torch.set_rng_state(state["torch_rng"])
            log(f"resumed after epoch {first_epoch} from {checkpoint_path}")
        for epoch in range(first_epoch, epochs):
            prior.train()
            order = rng.permutation(len(train))
            loss_sum = 0.0
            for step in range(steps):
                x = prior.normalise(torch.from_numpy(train[order[step * batch:(step + 1) * batch]]))
                mu, logvar = prior.network.encode(x)
                z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
                reconstruction = prior.network.decode(z)
                kl = -0.5 * torch.sum(1 + logvar - mu * mu - logvar.exp(), dim=1).mean() / (WINDOW * FEATURES)
                loss = torch.mean((reconstruction - x) ** 2) + beta * kl
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                schedule.step()
                loss_sum += loss.item()
                if show_progress and step % 20 == 0:
                    _progress(epoch, epochs, step, steps, loss_sum / (step + 1), started_wall)
            val_mm = validation_mpjpe_mm(prior, val)
            history.append({"epoch": epoch + 1, "loss": loss_sum / steps, "val_mpjpe_mm": val_mm})
            if show_progress:
                sys.stderr.write("\r" + " " * 80 + "\r")
            log(f"  epoch {epoch + 1}: loss {loss_sum / steps:.4f}, val MPJPE {val_mm:.1f} mm")
            torch.save({"prior": prior.state_dict(), "optimiser": optimiser.state_dict(),
                        "schedule": schedule.state_dict(), "epoch": epoch, "history": history,
                        "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state()},
                       checkpoint_path)
    train_seconds = time.monotonic() - started_wall

    prior.eval()
    metadata = {
        "kind": kind, "config": config, "seed": seed,
        "training": {"epochs": epochs, "batch": batch, "lr": lr, "beta": beta, "mirrored": True,
                     "seconds_this_run": round(train_seconds, 1), "threads": threads, "history": history},
        "data": {"manifest_sha256_16": manifest_digest(manifest), "train_clips": train_clips,
                 "val_clips": val_clips, "train_windows": len(train), "val_windows": len(val)},
        "validation": {"reconstruction_mpjpe_mm": round(validation_mpjpe_mm(prior, val), 2)},
        "parameters": parameter_count(prior),
        "git_commit": git_commit(),
        "torch": str(torch.__version__),
    }
    if arch == "gmm":
        with torch.no_grad():
            nll = prior.network.negative_log_likelihood(prior.normalise(torch.from_numpy(val)))
        metadata["validation"]["negative_log_likelihood_per_window"] = round(float(nll.mean()), 2)
    prior.metadata = metadata
    prior.save(out)
    metadata["file_bytes"] = out.stat().st_size
    out.with_suffix(".json").write_text(json.dumps(metadata, indent=2))
    return metadata
