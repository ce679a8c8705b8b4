# CMU Acclaim (ASF/AMC) skeleton. Each bone gives a joint at its start point (named after the bone)
# and one at its end point ("<bone>_end"); a child bone starts where its parent ends.
# Units (1/0.45 inch), Y up and 120 fps come from the format (see asfamc.py).
rig: cmu_asf
joints:
  # Neck: a point fixed to the thorax 0.09 m above its end (in the thorax's frame, Y up at rest),
  # where lowerneck ends at rest (0.089 m for subject 02), 4 cm above the shoulder joints like the
  # base of the neck of the other rigs (Character Creator 6 cm, cgspeed 5 cm). The start of
  # lowerneck (end of thorax, where the clavicles start) lies 5 cm below the shoulder joints, and
  # the end of lowerneck would sway with the neck's own bending.
  Neck: {joint: thorax_end, offset: [0.0, 0.09, 0.0]}
  R_shoulder: rhumerus   # start of the upper arm = end of the clavicle: the humerus head
  R_elbow: rradius       # start of the forearm
  R_wrist: rwrist        # start of rwrist = end of the forearm (rradius)
  L_shoulder: lhumerus
  L_elbow: lradius
  L_wrist: lwrist
  R_hip: rfemur          # start of the femur = end of rhipjoint: the femur head
  R_knee: rtibia
  R_ankle: rfoot         # start of rfoot = end of the tibia
  R_foot: rtoes          # start of rtoes = end of rfoot: the ball of the foot (toe base), 0.126 m
                         # from the ankle for subject 02, close to Mo2Cap2's 0.155 m ankle-foot bone
                         # (the toe tip, rtoes_end, would give 0.189 m)
  L_hip: lfemur
  L_knee: ltibia
  L_ankle: lfoot
  L_foot: ltoes
  head: head             # start of the head bone = end of upperneck: base of the skull
