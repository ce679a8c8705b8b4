"""A virtual fisheye camera rigidly mounted on the head of a mocap performer.

The real rig is a cap with a fisheye lens in front of the forehead, looking down along the body.
Here the camera is fixed in the head frame of :class:`egomocap.mocap.clip.Clip` (origin at the
base of the skull; axes forward F, left L, up U):

- position: ``forward_m`` along F, ``up_m`` along U, ``right_m`` along -L;
- optical axis z_c = cos(pitch) F - sin(pitch) U: pitch 90 deg looks straight down the head's
  up axis, larger values tilt it back toward the body;
- image-down axis y_c = -(sin(pitch) F + cos(pitch) U) (at pitch 90 deg: backward, so the chin
  and neck appear at the bottom of the image), and x_c = y_c x z_c is the wearer's right, so the
  wearer's right side is on the image's right.

The defaults were fitted to the mean egocentric pose of the released data (docs/cameras.md, "What
the real rig sees") over the walking clips of the train and val subjects of the shared CMU data
(005_01, 006_01, 007_01-12 and the AMP walk; no test clip): a grid search over the offsets and the
pitch for the best match of the mean pose, with the neck's distance (0.29 m) and off-axis angle
(53 deg) weighted in. Result: the lens 0.20 m ahead of and 0.12 m above the skull base (a cap's
brim in front of the forehead), its axis 80 deg down from the head's forward axis. On those walks
the neck then lies 0.27 m from the camera, 55 deg off-axis toward the image bottom, the feet
6-11 deg off-axis. The mean pose still differs from the release's by 0.15 m per joint on average:
the release's mean includes sitting and bending poses (its hips and knees come forward), and the
iClone performers walk with their heads pitched 30-40 deg down. `tests/tools/test_headcam.py` checks
these figures on the real clips.
"""

from dataclasses import dataclass

import numpy as np

from ego_msgs_py.transforms import apply_transform, invert_transform, make_transform


@dataclass(frozen=True)
class HeadCamera:
    forward_m: float = 0.20
    up_m: float = 0.12
    right_m: float = 0.0
    pitch_deg: float = 80.0

    def camera_from_head(self):
        """The head frame in camera coordinates (4, 4): constant for the rig."""
        return invert_transform(self.head_from_camera())

    def head_from_camera(self):
        """The camera in head coordinates (4, 4): columns x_c, y_c, z_c and the camera position."""
        pitch = np.radians(self.pitch_deg)
        forward, left, up = np.eye(3)
        z_c = np.cos(pitch) * forward - np.sin(pitch) * up
        y_c = -(np.sin(pitch) * forward + np.cos(pitch) * up)
        x_c = np.cross(y_c, z_c)
        position = self.forward_m * forward + self.up_m * up - self.right_m * left
        return make_transform(np.stack([x_c, y_c, z_c], axis=1), position)

    def world_from_camera(self, head_position, head_rotation):
        """Camera-to-world poses (T, 4, 4) from the head's world positions (T, 3) and axes (T, 3, 3)."""
        world_from_head = make_transform(head_rotation, head_position)
        return world_from_head @ self.head_from_camera()


def egocentric_views(clip, camera=HeadCamera()):
    """The clip as the head-mounted camera sees it.

    Returns (local, cam_to_world): local (T, 15, 3) joints in the camera frame and the camera's
    world poses (T, 4, 4). The global pose is ``clip.joints``.
    """
    cam_to_world = camera.world_from_camera(clip.head_position, clip.head_rotation)
    local = apply_transform(invert_transform(cam_to_world), clip.joints)
    return local, cam_to_world
