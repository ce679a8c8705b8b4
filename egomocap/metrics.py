"""Alignment and error measures shared by the dataset report and the benchmark (metres in, metres out)."""

import numpy as np


def similarity_transform(source, target, with_scale=True):
    """Umeyama's least-squares similarity (s, R, t) with target ~ s R source + t; points (N, 3)."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    covariance = xt.T @ xs / len(source)
    u, singular, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0  # a rotation, never a reflection
    rotation = u @ sign @ vt
    variance = (xs * xs).sum() / len(source)
    scale = float(np.trace(np.diag(singular) @ sign) / variance) if with_scale and variance > 0 else 1.0
    return scale, rotation, mu_t - scale * rotation @ mu_s


def align(source, target, with_scale=True):
    """``source`` points (..., 3) moved by the similarity that best fits them onto ``target``."""
    source = np.asarray(source, dtype=np.float64)
    scale, rotation, translation = similarity_transform(source.reshape(-1, 3), np.reshape(target, (-1, 3)), with_scale)
    return scale * source @ rotation.T + translation
