# Reallusion Character Creator / iClone rig (CC_Base_*), as in the iClone CMU conversions.
# Measured, not taken from the notes: the offsets and the motion are Y up (head minus ankles lies
# along +Y; the data's SOURCE.md says Z up) and in cm, so unit and up axis are left to detection.
rig: character_creator
# The root's position channels are relative to its OFFSET: with them added the lowest foot point
# sits at the floor (z ~ 0); replacing the OFFSET would put the floor at z = -1.05 m.
position_channels: relative
# Every CC joint frame has y along its bone, so the all-zero pose is not a bind pose (legs and
# spine point the same way) and cannot give the head frame. The head's own frame does: y runs on
# along the neck (up), and the eyes sit at local (+-3.3, 8.2, 8.2) cm, so x is left and z forward:
# eyes 8 cm up and 8 cm forward of the head joint, as in the T-pose of the cgspeed rig. Measured
# with this frame, the head is pitched down by 8-17 degrees on average in the walks of subject 007,
# by 42 and 29 degrees in the walks 005_01 and 006_01 (whose neck chain itself leans 20 degrees
# forward, against 5-7 for 007), 17-60 in the dance and basketball clips.
head_axes:
  forward: [0, 0, 1]
  left: [1, 0, 0]
  up: [0, 1, 0]
joints:
  Neck: CC_Base_NeckTwist01   # base of the neck, on Spine02 between the clavicles
  R_shoulder: CC_Base_R_Upperarm
  R_elbow: CC_Base_R_Forearm
  R_wrist: CC_Base_R_Hand
  L_shoulder: CC_Base_L_Upperarm
  L_elbow: CC_Base_L_Forearm
  L_wrist: CC_Base_L_Hand
  R_hip: CC_Base_R_Thigh
  R_knee: CC_Base_R_Calf
  R_ankle: CC_Base_R_Foot
  R_foot: CC_Base_R_ToeBase   # ball of the foot (toe base), as for the other rigs
  L_hip: CC_Base_L_Thigh
  L_knee: CC_Base_L_Calf
  L_ankle: CC_Base_L_Foot
  L_foot: CC_Base_L_ToeBase
  head: CC_Base_Head          # base of the skull, top of NeckTwist01/02
