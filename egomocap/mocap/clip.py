"""A mocap clip reduced to what the egocentric stage needs, in the project's world convention.

World: z up, metres, right-handed (ROS REP-103). Joints in the Mo2Cap2 order of
:mod:`ego_msgs_py.skeleton`.
"""

from dataclasses import dataclass

import numpy as np


class MocapError(ValueError):
    """A mocap file that cannot be read or mapped; the message names the file and the problem."""


@dataclass
class Clip:
    name: str                    # unique, file-name safe: "<set>_<subject>_<trial>", e.g. "cmu_asfamc_02_01"
    subject: str                 # performer id, used for the train/val/test split
    source_set: str              # folder of the set the file belongs to: "cmu_asfamc", "hdm05_cuts", ...
    source: str                  # path of the source file (the AMC for ASF/AMC)
    rig: str                     # joint map used: "cmu_asf", "character_creator", "daz_cgspeed", "amp_humanoid", or a map file
    source_fps: float            # frame rate read from the file
    fps: float                   # frame rate of the arrays below (25 after resampling)
    joints: np.ndarray           # (T, 15, 3) world positions
    head_position: np.ndarray    # (T, 3) the head joint: base of the skull (top of the neck)
    head_rotation: np.ndarray    # (T, 3, 3) columns: the head's forward, left and up axes in world

    def __post_init__(self):
        frames = len(self.joints)
        if frames == 0:
            raise MocapError(f"{self.source}: clip has no frames")
        expected = {"joints": (frames, 15, 3), "head_position": (frames, 3), "head_rotation": (frames, 3, 3)}
        for field, shape in expected.items():
            if getattr(self, field).shape != shape:
                raise MocapError(f"{self.source}: {field} has shape {getattr(self, field).shape}, expected {shape}")

    @property
    def frames(self):
        return len(self.joints)

    @property
    def duration(self):
        return self.frames / self.fps
