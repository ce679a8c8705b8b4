# The "Hips / LeftUpLeg / LeftArm" naming of Adobe Mixamo (names prefixed "mixamorig:", which
# detection ignores) and of the CMU BVH conversions by cgspeed (same names for these joints).
# The all-zero pose is the T-pose; units and up axis are left to detection.
rig: mixamo
joints:
  Neck: Neck             # base of the neck (CMU: end of Spine1, where the shoulders branch)
  R_shoulder: RightArm
  R_elbow: RightForeArm
  R_wrist: RightHand
  L_shoulder: LeftArm
  L_elbow: LeftForeArm
  L_wrist: LeftHand
  R_hip: RightUpLeg
  R_knee: RightLeg
  R_ankle: RightFoot
  R_foot: RightToeBase   # ball of the foot (toe base)
  L_hip: LeftUpLeg
  L_knee: LeftLeg
  L_ankle: LeftFoot
  L_foot: LeftToeBase
  head: Head             # base of the skull
