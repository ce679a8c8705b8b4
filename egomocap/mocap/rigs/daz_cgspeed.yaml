# "DAZ-friendly" cgspeed-style BVH rig of the CMU conversions (acRNN salsa / Indian dance;
# hierarchy hip, abdomen, chest, neck, head, r/lCollar, r/lShldr, r/lForeArm, r/lHand,
# r/lButtock, r/lThigh, r/lShin, r/lFoot). Its all-zero pose is the T-pose bind pose.
# Measured: Y up; the figure is ~1.4 m from head joint to ankle in cm (the data README's
# "inch-scale" would make it 3.6 m), so unit and up axis are left to detection.
rig: daz_cgspeed
joints:
  Neck: neck             # base of the neck, on the chest
  R_shoulder: rShldr
  R_elbow: rForeArm
  R_wrist: rHand
  L_shoulder: lShldr
  L_elbow: lForeArm
  L_wrist: lHand
  R_hip: rThigh          # the hip joint (rButtock is a pelvis helper above it)
  R_knee: rShin
  R_ankle: rFoot
  R_foot: rFoot_end      # rFoot's End Site: the toe, ~0.13 m forward of the ankle (no toe joint)
  L_hip: lThigh
  L_knee: lShin
  L_ankle: lFoot
  L_foot: lFoot_end
  head: head             # base of the skull (top of the neck)
