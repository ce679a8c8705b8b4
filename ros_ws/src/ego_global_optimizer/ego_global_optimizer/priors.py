"""Learned motion priors over 10-frame windows of 15-joint poses (paper Sec. 3.2.1, 3.3.2).

A prior maps a window (B, T, 15, 3) in metres to a latent code and back. Architectures:

- ``conv``: the paper's sequential VAE: 1D temporal convolutions (kernel 3, no temporal
  down-sampling) with BatchNorm and LeakyReLU, a linear map from the flattened features to the
  latent mean and log-variance, and the mirrored decoder. The paper's sizes (channels
  64-64-128-256-512, latent 2048, 32.6 M parameters) are :data:`PAPER_CONV`; the shipped default
  is smaller (:data:`DEFAULT_CONFIGS`), as the validation figures in the README justify.
- ``mlp``: a VAE on the flattened window.
- ``gru``: a recurrent sequence VAE (VIBE/MEVA style): a bidirectional GRU encoder, a GRU decoder
  unrolled over the window from the latent.
- ``single_frame``: a VAE on each frame alone (no temporal model), applied frame by frame.
- ``gmm``: a Gaussian mixture (8 components, full covariance in a PCA space) on flattened windows;
  not an autoencoder: it scores windows (negative log-likelihood) and projects them.

Windows are normalised per coordinate with the training set's mean and standard deviation, which
the checkpoint stores, so callers work in metres throughout.

Representations (:func:`to_prior_frame`):

- ``local``: camera-frame local poses as they are.
- ``global_first_camera``: global poses in the camera frame of the window's first frame (the
  release's choice): P_i = T_0^-1 T_i P_local,i.
- ``global_gravity``: global poses in a gravity-aligned frame at the window's first frame: origin
  at the first neck, z up, x along the body's facing (from the shoulders), so the prior sees
  gravity and floor contact directly and is blind to where the person looks.
"""

import math
from pathlib import Path

import torch
from torch import nn

from ego_msgs_py.skeleton import JOINT_INDEX, NUM_JOINTS
from ego_msgs_py.transforms import heading_frame

SHIPPED_PRIORS = Path(__file__).resolve().parent / "models"
WINDOW = 10
FEATURES = NUM_JOINTS * 3
KINDS = ("local", "global_first_camera", "global_gravity")
ARCHITECTURES = ("conv", "mlp", "gru", "single_frame", "gmm")

PAPER_CONV = {"arch": "conv", "channels": [64, 64, 128, 256, 512], "latent": 2048}
DEFAULT_CONFIGS = {
    "conv": {"arch": "conv", "channels": [64, 64, 128, 128, 128], "latent": 128, "linear_path": True},
    "mlp": {"arch": "mlp", "hidden": [512, 256], "latent": 64},
    "gru": {"arch": "gru", "hidden": 128, "latent": 64},
    "single_frame": {"arch": "single_frame", "hidden": [128, 64], "latent": 16},
    "gmm": {"arch": "gmm", "components": 8, "pca": 64},
}


# --------------------------------------------------------------------------------- representations

def prior_frames(kind, global_windows=None, cam_to_world=None):
    """The world-from-prior-frame transforms (R (B, 3, 3), t (B, 3)) of windows of a global kind.

    ``global_first_camera`` needs ``cam_to_world`` (B, T, 4, 4); ``global_gravity`` needs the
    world poses ``global_windows`` (B, T, 15, 3).
    """
    if kind == "global_first_camera":
        first = torch.as_tensor(cam_to_world)[:, 0]
        return first[:, :3, :3], first[:, :3, 3]
    if kind == "global_gravity":
        first = torch.as_tensor(global_windows)[:, 0]
        left = (first[:, JOINT_INDEX["L_shoulder"]] - first[:, JOINT_INDEX["R_shoulder"]]).detach().cpu().numpy()
        return torch.as_tensor(heading_frame(left), dtype=first.dtype), first[:, JOINT_INDEX["Neck"]]
    raise ValueError(f"prior kind '{kind}' has no world frame (expected one of {KINDS[1:]})")


def to_prior_frame(world_windows, rotation, translation):
    """World poses (B, T, 15, 3) -> the prior's frame, given its world pose (R, t)."""
    return torch.einsum("bji,btkj->btki", rotation, world_windows - translation[:, None, None, :])


def from_prior_frame(windows, rotation, translation):
    """Inverse of :func:`to_prior_frame`."""
    return torch.einsum("bij,btkj->btki", rotation, windows) + translation[:, None, None, :]


# --------------------------------------------------------------------------------- networks

def _conv_block(cin, cout, transpose=False):
    conv = nn.ConvTranspose1d if transpose else nn.Conv1d
    return nn.Sequential(conv(cin, cout, 3, stride=1, padding=1), nn.BatchNorm1d(cout), nn.LeakyReLU(0.01))


class ConvVAE(nn.Module):
    """The paper's sequential conv VAE over (B, T, 45) windows.

    With ``linear_path`` the encoder's mean and the decoder's output each add a linear map of the
    flattened window / of the latent, initialised by :meth:`init_linear_path` to principal
    component analysis of the training windows (whitened, so the latents start N(0, I)-like), and
    the convolutional parts start at zero. The network then begins as probabilistic PCA and learns
    the non-linear rest. With the few minutes of mocap available here this generalises to unseen
    motions far better than the convolutions alone (README: validation figures).
    """

    def __init__(self, channels, latent, frames=WINDOW, features=FEATURES, linear_path=False):
        super().__init__()
        widths = [features] + list(channels)
        self.encoder = nn.Sequential(*[_conv_block(a, b) for a, b in zip(widths[:-1], widths[1:])])
        flat = channels[-1] * frames
        self.to_mean = nn.Linear(flat, latent)
        self.to_logvar = nn.Linear(flat, latent)
        self.from_latent = nn.Linear(latent, flat)
        back = list(reversed(channels))  # e.g. 512, 256, 128, 64, 64
        blocks = [_conv_block(a, b, transpose=True) for a, b in zip(back[:-1], back[1:])]
        blocks.append(_conv_block(back[-1], back[-1], transpose=True))
        self.decoder = nn.Sequential(*blocks, nn.Conv1d(back[-1], features, 3, padding=1))
        self.frames, self.top, self.features = frames, channels[-1], features
        self.linear_path = linear_path
        if linear_path:
            self.encode_linear = nn.Parameter(torch.zeros(frames * features, latent))
            self.decode_linear = nn.Parameter(torch.zeros(latent, frames * features))

    def init_linear_path(self, x):
        """Start as whitened PCA of normalised windows ``x`` (N, T, 45); the convolutions at zero."""
        # About zero, not the mean: the linear path has no bias, and the normalised windows are
        # zero-mean per coordinate already (only up to small per-frame offsets).
        flat = x.flatten(1).double()
        _, singular, vt = torch.linalg.svd(flat, full_matrices=False)
        latent = self.encode_linear.shape[1]
        scale = (singular[:latent] / math.sqrt(len(flat))).clamp(min=1e-6)   # std along each component
        with torch.no_grad():
            self.encode_linear.copy_((vt[:latent].T / scale).float())
            self.decode_linear.copy_((vt[:latent] * scale[:, None]).float())
            for layer in (self.to_mean, self.decoder[-1]):
                layer.weight.zero_()
                layer.bias.zero_()
            self.to_logvar.bias.fill_(-4.0)  # a narrow posterior from the start, as PCA's is exact

    def encode(self, x):
        h = self.encoder(x.transpose(1, 2)).flatten(1)
        mean = self.to_mean(h)
        if self.linear_path:
            mean = mean + x.flatten(1) @ self.encode_linear
        return mean, self.to_logvar(h)

    def decode(self, z):
        h = self.from_latent(z).view(-1, self.top, self.frames)
        out = self.decoder(h).transpose(1, 2)
        if self.linear_path:
            out = out + (z @ self.decode_linear).view(-1, self.frames, self.features)
        return out


def _mlp(sizes, last_activation=True):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(sizes) - 2:
            layers.append(nn.LeakyReLU(0.01))
    return nn.Sequential(*layers)


class MlpVAE(nn.Module):
    """A VAE on the flattened window."""

    def __init__(self, hidden, latent, frames=WINDOW, features=FEATURES):
        super().__init__()
        flat = frames * features
        self.encoder = _mlp([flat] + list(hidden))
        self.to_mean = nn.Linear(hidden[-1], latent)
        self.to_logvar = nn.Linear(hidden[-1], latent)
        self.decoder = _mlp([latent] + list(reversed(hidden)) + [flat], last_activation=False)
        self.frames, self.features = frames, features

    def encode(self, x):
        h = self.encoder(x.flatten(1))
        return self.to_mean(h), self.to_logvar(h)

    def decode(self, z):
        return self.decoder(z).view(-1, self.frames, self.features)


class GruVAE(nn.Module):
    """A recurrent sequence VAE: bidirectional GRU encoder, GRU decoder driven by the latent."""

    def __init__(self, hidden, latent, frames=WINDOW, features=FEATURES):
        super().__init__()
        self.encoder = nn.GRU(features, hidden, batch_first=True, bidirectional=True)
        self.to_mean = nn.Linear(2 * hidden, latent)
        self.to_logvar = nn.Linear(2 * hidden, latent)
        self.to_state = nn.Linear(latent, hidden)
        self.decoder = nn.GRU(latent, hidden, batch_first=True)
        self.to_pose = nn.Linear(hidden, features)
        self.frames = frames

    def encode(self, x):
        _, last = self.encoder(x)  # (2, B, hidden): final states of both directions
        h = torch.cat([last[0], last[1]], dim=-1)
        return self.to_mean(h), self.to_logvar(h)

    def decode(self, z):
        state = torch.tanh(self.to_state(z))[None]
        steps, _ = self.decoder(z[:, None, :].expand(-1, self.frames, -1).contiguous(), state)
        return self.to_pose(steps)


class SingleFrameVAE(nn.Module):
    """A VAE of one pose; a window's latent is the per-frame latents, concatenated."""

    def __init__(self, hidden, latent, frames=WINDOW, features=FEATURES):
        super().__init__()
        self.encoder = _mlp([features] + list(hidden))
        self.to_mean = nn.Linear(hidden[-1], latent)
        self.to_logvar = nn.Linear(hidden[-1], latent)
        self.decoder = _mlp([latent] + list(reversed(hidden)) + [features], last_activation=False)
        self.frames, self.latent = frames, latent

    def encode(self, x):
        h = self.encoder(x)  # (B, T, hidden)
        return self.to_mean(h).flatten(1), self.to_logvar(h).flatten(1)

    def decode(self, z):
        return self.decoder(z.view(-1, self.frames, self.latent))


NETWORKS = {"conv": (ConvVAE, "channels"), "mlp": (MlpVAE, "hidden"), "gru": (GruVAE, "hidden"),
            "single_frame": (SingleFrameVAE, "hidden")}


def build_network(config):
    arch = config.get("arch")
    if arch not in NETWORKS:
        raise ValueError(f"prior architecture '{arch}' is not a VAE (expected one of {', '.join(NETWORKS)})")
    cls, size_key = NETWORKS[arch]
    missing = [key for key in (size_key, "latent") if key not in config]
    if missing:
        raise ValueError(f"prior config of a {arch} VAE lacks {', '.join(missing)}")
    if arch == "conv":
        return cls(config[size_key], config["latent"], linear_path=config.get("linear_path", False))
    return cls(config[size_key], config["latent"])


class GaussianMixturePrior(nn.Module):
    """A Gaussian mixture on normalised flattened windows, in a PCA subspace of ``pca`` dimensions
    (450 dimensions with ~10k windows would make full covariances ill-conditioned)."""

    def __init__(self, components, pca, features=WINDOW * FEATURES):
        super().__init__()
        self.register_buffer("basis", torch.zeros(features, pca))
        self.register_buffer("weights", torch.full((components,), 1.0 / components))
        self.register_buffer("means", torch.zeros(components, pca))
        self.register_buffer("precision_cholesky", torch.eye(pca).repeat(components, 1, 1))
        self.register_buffer("residual_variance", torch.ones(()))

    def project(self, x):
        """Normalised windows (B, T, 45) -> their closest point in the PCA subspace."""
        flat = x.flatten(1)
        return (flat @ self.basis @ self.basis.T).view_as(x)

    def negative_log_likelihood(self, x):
        """Per window, in nats (the residual outside the subspace as isotropic noise)."""
        flat = x.flatten(1)
        coefficients = flat @ self.basis
        residual = flat - coefficients @ self.basis.T
        dims = self.basis.shape[1]
        centred = coefficients[:, None, :] - self.means[None]                            # (B, K, d)
        whitened = torch.einsum("bkd,kde->bke", centred, self.precision_cholesky)
        log_det = torch.log(torch.diagonal(self.precision_cholesky, dim1=-2, dim2=-1)).sum(-1)
        component = (torch.log(self.weights) + log_det - 0.5 * (whitened ** 2).sum(-1)
                     - 0.5 * dims * math.log(2 * math.pi))
        outside = residual.shape[1] - dims
        residual_term = (0.5 * (residual ** 2).sum(-1) / self.residual_variance
                         + 0.5 * outside * torch.log(2 * math.pi * self.residual_variance))
        return -torch.logsumexp(component, dim=-1) + residual_term

    def fit(self, x, iterations=100, seed=0):
        """EM on normalised windows (N, T, 45); deterministic for a seed."""
        flat = x.flatten(1).double()
        _, _, vt = torch.linalg.svd(flat - flat.mean(0), full_matrices=False)
        basis = vt[: self.basis.shape[1]].T
        coefficients = flat @ basis
        residual = flat - coefficients @ basis.T
        k, d = self.means.shape
        generator = torch.Generator().manual_seed(seed)
        means = coefficients[torch.randperm(len(flat), generator=generator)[:k]].clone()
        covariances = torch.eye(d, dtype=torch.float64).repeat(k, 1, 1) * coefficients.var(0).mean()
        weights = torch.full((k,), 1.0 / k, dtype=torch.float64)
        ridge = 1e-4 * torch.eye(d, dtype=torch.float64)
        for _ in range(iterations):
            chol = torch.linalg.cholesky(covariances)
            centred = coefficients.T[None] - means[:, :, None]                              # (K, d, N)
            solved = torch.linalg.solve_triangular(chol, centred, upper=False)
            log_prob = (torch.log(weights) - torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
                        - 0.5 * (solved ** 2).sum(1).T)                                       # (N, K)
            responsibility = torch.softmax(log_prob, dim=1)                                # (N, K)
            mass = responsibility.sum(0) + 1e-9
            weights = mass / mass.sum()
            means = responsibility.T @ coefficients / mass[:, None]
            centred = coefficients[:, None, :] - means[None]
            covariances = torch.einsum("nk,nkd,nke->kde", responsibility, centred, centred) / mass[:, None, None]
            covariances = covariances + ridge
        precision = torch.linalg.inv(covariances)
        self.basis.copy_(basis.float())
        self.weights.copy_(weights.float())
        self.means.copy_(means.float())
        self.precision_cholesky.copy_(torch.linalg.cholesky(precision).float())
        self.residual_variance.copy_(residual.var().float().clamp(min=1e-8))
        return self


# --------------------------------------------------------------------------------- the prior

class MotionPrior(nn.Module):
    """A trained prior with its normalisation: everything in metres, (B, T, 15, 3) windows.

    For the VAEs, :meth:`encode` gives the posterior mean (deterministic, as the optimiser's
    initial latent) and :meth:`decode` the window of a latent; :meth:`reconstruct` is both.
    """

    def __init__(self, kind, config, mean=None, std=None, metadata=None):
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"prior kind '{kind}' is unknown (expected one of {', '.join(KINDS)})")
        self.kind, self.config, self.metadata = kind, dict(config), dict(metadata or {})
        if config.get("arch") == "gmm":
            missing = [key for key in ("components", "pca") if key not in config]
            if missing:
                raise ValueError(f"prior config of a gmm lacks {', '.join(missing)}")
            self.network = GaussianMixturePrior(config["components"], config["pca"])
        else:
            self.network = build_network(config)
        self.register_buffer("mean", torch.zeros(FEATURES) if mean is None else torch.as_tensor(mean).float())
        self.register_buffer("std", torch.ones(FEATURES) if std is None else torch.as_tensor(std).float())

    @property
    def is_vae(self):
        return self.config["arch"] != "gmm"

    @property
    def latent_size(self):
        latent = self.config["latent"]
        return latent * WINDOW if self.config["arch"] == "single_frame" else latent

    def normalise(self, windows):
        return (windows.reshape(*windows.shape[:2], FEATURES) - self.mean) / self.std

    def denormalise(self, x):
        return (x * self.std + self.mean).reshape(*x.shape[:2], NUM_JOINTS, 3)

    def encode(self, windows):
        mean, _ = self.network.encode(self.normalise(windows))
        return mean

    def decode(self, z):
        return self.denormalise(self.network.decode(z))

    def reconstruct(self, windows):
        if self.is_vae:
            return self.decode(self.encode(windows))
        return self.denormalise(self.network.project(self.normalise(windows)))

    def save(self, path):
        torch.save({"format": "egomocap-motion-prior-1", "kind": self.kind, "config": self.config,
                    "metadata": self.metadata, "state_dict": self.state_dict()}, path)


def load_motion_prior(name, stage):
    """The prior a node parameter names for the ``stage`` (local or global): "shipped" (the
    packaged one) or a prior file of that stage."""
    path = SHIPPED_PRIORS / f"{stage}_prior.pt" if name == "shipped" else Path(name)
    prior = load_prior(path)
    if (prior.kind == "local") != (stage == "local"):
        raise ValueError(f"motion prior {path}: a {prior.kind} prior, not one for the {stage} stage")
    return prior


def load_prior(path):
    """A :class:`MotionPrior` from a file written by :meth:`MotionPrior.save` (weights_only)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError) as err:
        raise ValueError(f"motion prior {path}: cannot load ({err})") from None
    if not isinstance(data, dict) or data.get("format") != "egomocap-motion-prior-1":
        raise ValueError(f"motion prior {path}: not a motion prior file of this project")
    prior = MotionPrior(data["kind"], data["config"], metadata=data["metadata"])
    prior.load_state_dict(data["state_dict"])
    return prior.eval()


def parameter_count(module):
    """Numbers learned from data: parameters and buffers (a GMM's are all buffers)."""
    return sum(p.numel() for p in module.parameters()) + sum(b.numel() for b in module.buffers())
