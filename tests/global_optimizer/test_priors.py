from pathlib import Path

import numpy as np
import pytest
import torch

import ego_global_optimizer
from ego_global_optimizer.priors import (
    ARCHITECTURES,
    DEFAULT_CONFIGS,
    PAPER_CONV,
    GaussianMixturePrior,
    MotionPrior,
    from_prior_frame,
    load_prior,
    parameter_count,
    prior_frames,
    to_prior_frame,
)
from ego_msgs_py.skeleton import JOINT_INDEX, PARENTS
from egomocap.synth.dataset import build_dataset
from egomocap.train.prior import clip_windows, mirror_windows, train_prior
from egomocap.train.prior_tools import interpolation_picture, latent_of, reconstruction_errors_mm

from data_files import REPO_MOCAP

MODELS = Path(ego_global_optimizer.__file__).parent / "models"
MOCAP = REPO_MOCAP
TINY_CONV = {"arch": "conv", "channels": [16, 16, 16, 16, 16], "latent": 8, "linear_path": True}


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    """One train clip (007_01) and one val clip (005_01) through the real dataset pipeline."""
    out = tmp_path_factory.mktemp("prior_data")
    build_dataset([MOCAP / "cmu_bvh_iclone/subjects/007/007_01.bvh", MOCAP / "cmu_bvh_iclone/subjects/005/005_01.bvh"],
                  out, progress=lambda line: None)
    return out


def random_windows(n=6, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).normal(0, 0.3, (n, 10, 15, 3))).float()


@pytest.mark.parametrize("arch", [a for a in ARCHITECTURES if a != "gmm"])
def test_vae_shapes(arch):
    prior = MotionPrior("local", DEFAULT_CONFIGS[arch]).eval()
    windows = random_windows()
    z = prior.encode(windows)
    assert z.shape == (6, prior.latent_size)
    assert prior.decode(z).shape == (6, 10, 15, 3)
    assert prior.reconstruct(windows).shape == windows.shape


def test_paper_configuration_has_the_released_size():
    assert parameter_count(MotionPrior("local", PAPER_CONV)) == pytest.approx(32.6e6, rel=0.01)
    assert parameter_count(MotionPrior("local", DEFAULT_CONFIGS["conv"])) < 2e6


def test_linear_path_starts_as_pca():
    """With the convolutions at zero, a latent as large as the data's rank reconstructs it exactly
    (rank 8, plus 1 for the per-coordinate mean that normalisation subtracts)."""
    rng = np.random.default_rng(1)
    windows = (rng.normal(size=(200, 8)) @ rng.normal(size=(8, 450))).reshape(200, 10, 15, 3) * 0.05
    config = {**TINY_CONV, "latent": 9}
    prior = MotionPrior("local", config, windows.reshape(-1, 45).mean(0), windows.reshape(-1, 45).std(0))
    x = torch.from_numpy(windows).float()
    prior.network.init_linear_path(prior.normalise(x))
    prior.eval()
    assert (prior.reconstruct(x) - x).abs().max() < 1e-3


def test_prior_frames_round_trip_and_conventions():
    rng = np.random.default_rng(2)
    world = torch.from_numpy(rng.normal(0, 0.3, (4, 10, 15, 3)) + [1.0, 2.0, 1.0])
    rotation, translation = prior_frames("global_gravity", world)
    local = to_prior_frame(world, rotation, translation)
    torch.testing.assert_close(from_prior_frame(local, rotation, translation), world)
    assert local[:, 0, JOINT_INDEX["Neck"]].abs().max() < 1e-12                       # first neck at the origin
    torch.testing.assert_close(rotation[:, :, 2], torch.tensor([[0.0, 0.0, 1.0]] * 4, dtype=world.dtype))  # z up
    shoulders = local[:, 0, JOINT_INDEX["L_shoulder"]] - local[:, 0, JOINT_INDEX["R_shoulder"]]
    assert (shoulders[:, 1] > 0).all() and shoulders[:, 0].abs().max() < 1e-12         # left along +y

    cameras = torch.eye(4, dtype=torch.float64).repeat(4, 10, 1, 1)
    cameras[:, :, :3, 3] = torch.tensor([0.5, -1.0, 1.6], dtype=torch.float64)
    rotation, translation = prior_frames("global_first_camera", cam_to_world=cameras)
    torch.testing.assert_close(to_prior_frame(world, rotation, translation), world - cameras[0, 0, :3, 3])
    with pytest.raises(ValueError, match=r"prior kind 'local' has no world frame"):
        prior_frames("local", world)


def test_mirroring_is_an_involution_that_keeps_bone_lengths():
    windows = random_windows(3).numpy()
    for kind in ("local", "global_gravity"):
        mirrored = mirror_windows(windows, kind)
        np.testing.assert_allclose(mirror_windows(mirrored, kind), windows)
        bones = lambda w: np.linalg.norm(w - w[:, :, list(PARENTS)], axis=-1)  # noqa: E731
        np.testing.assert_allclose(np.sort(bones(mirrored), -1), np.sort(bones(windows), -1), atol=1e-6)


def test_gmm_scores_its_own_data_above_outliers():
    rng = np.random.default_rng(3)
    centres = rng.normal(0, 1, (3, 450))
    data = torch.from_numpy(centres[rng.integers(0, 3, 600)] + 0.1 * rng.normal(size=(600, 450))).float()
    gmm = GaussianMixturePrior(components=3, pca=10).fit(data.view(600, 10, 45), seed=0)
    inside = gmm.negative_log_likelihood(data[:50].view(50, 10, 45))
    outside = gmm.negative_log_likelihood(torch.from_numpy(rng.normal(0, 1, (50, 10, 45))).float())
    assert inside.max() < outside.min()
    again = GaussianMixturePrior(components=3, pca=10).fit(data.view(600, 10, 45), seed=0)
    torch.testing.assert_close(again.means, gmm.means)


def test_training_is_seeded_and_resumes_exactly(small_dataset, tmp_path):
    first = train_prior(small_dataset, "local", "conv", tmp_path / "a.pt", epochs=2, config=TINY_CONV, seed=4,
                        log=lambda line: None)
    assert (tmp_path / "a.json").exists() and (tmp_path / "a.pt.ckpt").exists()
    assert first["data"]["train_clips"] == ["cmu_bvh_iclone_007_01"] and first["data"]["val_clips"] == ["cmu_bvh_iclone_005_01"]

    def stop_after_first_epoch(line):
        if line.startswith("  epoch 2:"):
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        train_prior(small_dataset, "local", "conv", tmp_path / "b.pt", epochs=2, config=TINY_CONV, seed=4,
                    log=stop_after_first_epoch)
    resumed = train_prior(small_dataset, "local", "conv", tmp_path / "b.pt", epochs=2, config=TINY_CONV, seed=4,
                          resume=True, log=lambda line: None)
    a, b = load_prior(tmp_path / "a.pt").state_dict(), load_prior(tmp_path / "b.pt").state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], msg=key)
    assert resumed["validation"] == first["validation"]


def test_gmm_and_global_priors_train(small_dataset, tmp_path):
    gmm = train_prior(small_dataset, "global_gravity", "gmm", tmp_path / "g.pt", config={"arch": "gmm", "components": 2, "pca": 8},
                      log=lambda line: None)
    assert np.isfinite(gmm["validation"]["negative_log_likelihood_per_window"])
    assert load_prior(tmp_path / "g.pt").reconstruct(torch.zeros(1, 10, 15, 3)).shape == (1, 10, 15, 3)


def test_shipped_priors_load_safely_and_reconstruct_val_windows(small_dataset, tmp_path):
    # Measured when shipped: val MPJPE 16.8 mm (local) and 12.5 mm (global) over all val windows,
    # 6.3 and 4.1 mm on the val walk 005_01 (clips range 6-33 mm: ballet jumps are the hardest).
    # The limits allow about twice the walk's figure and a fifth more than the val figure.
    for name, kind, walk_mm, val_mm in (("local_prior.pt", "local", 12.0, 20.0),
                                        ("global_prior.pt", "global_gravity", 10.0, 15.0)):
        path = MODELS / name
        assert path.stat().st_size < 20e6
        torch.load(path, weights_only=True)  # no pickled code
        prior = load_prior(path)
        assert prior.kind == kind and prior.config["arch"] == "conv"
        metadata = prior.metadata
        assert metadata["validation"]["reconstruction_mpjpe_mm"] < val_mm
        assert "cmu_bvh_iclone_005_01" in metadata["data"]["val_clips"]
        assert not set(metadata["data"]["train_clips"]) & set(metadata["data"]["val_clips"])
        windows = clip_windows(small_dataset / "cmu_bvh_iclone_005_01.npz", kind)   # val subject 005
        assert reconstruction_errors_mm(prior, windows).mean() < walk_mm
    local = load_prior(MODELS / "local_prior.pt")
    start = latent_of(local, f"{small_dataset / 'cmu_bvh_iclone_005_01.npz'}:0")
    interpolation_picture(local, start, latent_of(local, "random:3"), tmp_path / "mix.png")
    with pytest.raises(ValueError, match=r"the clip has windows starting at 0\.\.\d+ only"):
        latent_of(local, f"{small_dataset / 'cmu_bvh_iclone_005_01.npz'}:9999")
    assert (tmp_path / "mix.png").stat().st_size > 1000


def test_not_a_prior_file(tmp_path):
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"other\.pt: not a motion prior file of this project"):
        load_prior(tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"missing\.pt: cannot load"):
        load_prior(tmp_path / "missing.pt")


@pytest.mark.slow
def test_train_prior_command_errors_are_one_line(small_dataset, tmp_path):
    import subprocess
    import sys

    egomocap = str(Path(sys.executable).parent / "egomocap")
    cases = [
        (["--data", str(tmp_path / "none"), "--kind", "local"], "cannot read manifest.json"),
        (["--data", str(small_dataset), "--kind", "local", "--config", '{"arch": "conv"}'],
         "prior config of a conv VAE lacks channels, latent"),
        (["--data", str(small_dataset), "--kind", "local", "--config", "{arch"], "--config is not valid JSON"),
        (["--data", str(small_dataset), "--kind", "local", "--arch", "gru", "--paper-size"],
         "--paper-size is the paper's conv VAE"),
    ]
    for arguments, message in cases:
        result = subprocess.run([egomocap, "train-prior", *arguments, "--out", str(tmp_path / "p.pt")],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and message in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
