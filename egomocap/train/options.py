"""What `egomocap train-estimator` trains with, besides its data, cache and output folders: one
dataclass, read from a recipe file (``--recipe``, YAML of these keys) and the command line, saved
whole in the checkpoint and in estimator.json (``training.options``)."""

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from egomocap.render.sequences import DEFAULT_RENDERER, RENDERERS
from egomocap.train.renders import IMAGE_FORMATS

PRECISIONS = ("auto", "bfloat16", "float32")


@dataclass(frozen=True)
class TrainingOptions:
    steps: int = 10000
    batch: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 300                # steps of linear warm-up before the cosine decay
    distance_weight: float = 20.0    # of the mean absolute distance error (m) in the loss
    joint_weight: float = 0.0        # of the 3D error (m) of the joints the mean decoding places; 0: off
    looks: int = 2                   # renders of each training frame, with other bodies and scenes
    max_roll_deg: float = 12.0
    max_zoom: float = 0.08
    max_shift_px: float = 0.0        # the principal point moved by up to this many fisheye pixels
    partial_crops: float = 0.1       # share of the images cut by a straight edge through the circle
    occluders: float = 0.0           # share of the images with a piece of another laid over them
    pose_mix: float = 0.0            # share of the chunks with poses composed from other clips' limbs
    val_every: int = 1000
    val_stride: int = 2              # every n-th val render is validated on
    checkpoint_every: int = 500
    seed: int = 0
    threads: int = 2
    jobs: int = 2                    # render processes
    config: dict | None = None       # the network's (ego_pose_estimator.network.DEFAULT_CONFIG's keys)
    renderer: str = DEFAULT_RENDERER
    precision: str = "auto"          # bfloat16 autocast where the CPU has it natively, else float32
    train_images: str = "jpeg"       # how the train renders are cached (renders.IMAGE_FORMATS)
    init_from: str | None = None     # an estimator.pt of an earlier run to fine-tune
    environments: str | None = None  # a folder of photographed panoramas; None: the procedural rooms

    def __post_init__(self):
        for name in ("steps", "batch", "looks", "val_every", "val_stride", "checkpoint_every", "threads", "jobs"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1 (got {getattr(self, name)!r})")
        for name in ("partial_crops", "occluders", "pose_mix"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be between 0 and 1 (got {getattr(self, name)!r})")
        for name in ("joint_weight", "distance_weight", "max_shift_px"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must not be negative (got {getattr(self, name)!r})")
        if not 0.0 <= self.max_zoom < 1.0:
            raise ValueError(f"max_zoom must be in [0, 1) (got {self.max_zoom!r})")
        if self.config is not None and not isinstance(self.config, dict):
            raise ValueError(f"config must be a mapping of network settings (got {self.config!r})")
        for name, allowed in (("renderer", RENDERERS), ("precision", PRECISIONS), ("train_images", IMAGE_FORMATS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)} (got {getattr(self, name)!r})")

    @classmethod
    def from_recipe(cls, path, **overrides):
        """The options of a recipe file (YAML mapping of these fields; paths in it relative to the
        folder the command runs in), with ``overrides`` (not None) on top; ValueError naming the
        file and the key for anything else."""
        try:
            values = yaml.safe_load(Path(path).read_text()) or {}
        except OSError as err:
            raise ValueError(f"recipe {path}: {err.strerror}") from None
        except yaml.YAMLError as err:
            raise ValueError(f"recipe {path}: not YAML ({str(err).splitlines()[0]})") from None
        if not isinstance(values, dict):
            raise ValueError(f"recipe {path}: expected a mapping of training options")
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"recipe {path}: unknown option {unknown[0]!r} (known: {', '.join(sorted(known))})")
        try:
            return cls(**{**values, **{k: v for k, v in overrides.items() if v is not None}})
        except (TypeError, ValueError) as err:
            raise ValueError(f"recipe {path}: {err}") from None

    def record(self):
        """The options as JSON-ready values (a tuple of the config as a list)."""
        values = dataclasses.asdict(self)
        if values["config"] is not None:
            values["config"] = {k: list(v) if isinstance(v, tuple) else v for k, v in values["config"].items()}
        return values
