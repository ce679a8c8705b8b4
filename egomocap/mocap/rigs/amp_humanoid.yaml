# The 15-body AMP humanoid of IsaacGymEnvs (amp_humanoid.xml), Z up, metres, facing +x with its
# left along +y; the all-zero pose is its T-pose. Its joints are body origins: pelvis, torso,
# head, upper/lower arm, hand, thigh, shin, foot. There is no toe and no skull-base joint, so two
# targets are a joint plus a fixed offset in that joint's frame (metres), from the body geometry:
rig: amp_humanoid
joints:
  # Neck: fixed to the torso, 0.28 m above its origin: 0.056 m above the head joint (the neck pivot,
  # 0.224 m) and 0.036 m above the shoulder line (upper arms at 0.244 m), where the other rigs put
  # the base of the neck (4-6 cm above the shoulder joints).
  Neck: {joint: torso, offset: [0.0, 0.0, 0.28]}
  R_shoulder: right_upper_arm
  R_elbow: right_lower_arm
  R_wrist: right_hand
  L_shoulder: left_upper_arm
  L_elbow: left_lower_arm
  L_wrist: left_hand
  R_hip: right_thigh
  R_knee: right_shin
  R_ankle: right_foot
  # The foot is a box 0.177 m long (x from -0.044 to 0.134), its sole 0.05 m below the ankle:
  # the toe is the front of the sole, 0.139 m from the ankle (Mo2Cap2's ankle-foot bone: 0.155 m).
  R_foot: {joint: right_foot, offset: [0.13, 0.0, -0.05]}
  L_hip: left_thigh
  L_knee: left_shin
  L_ankle: left_foot
  L_foot: {joint: left_foot, offset: [0.13, 0.0, -0.05]}
  # head, the base of the skull: 0.14 m above the head joint, 0.035 m below the centre of the head
  # sphere (radius 0.095 m, centre 0.175 m up) and 0.12 m above the shoulder line, as in the
  # other rigs (11-14 cm).
  head: {joint: head, offset: [0.0, 0.0, 0.14]}
