# Per-set corrections, keyed by folders (or folders and a file name) that appear in a row in the
# source file's path; the longest key wins. Settings:
# - fps_override: replaces the source rate of its files;
# - lead_in_frames: frames at the start that are not motion capture, dropped before resampling;
# - exclude: why the files are no clips to train or test on; `egomocap dataset` leaves them out
#   and lists them with this reason.
cmu_bvh_acrnn/salsa:
  # The salsa BVH headers say Frame Time 0.00833333 (120 fps); the acRNN readme says 60, and
  # CMU's index (CMU_data.csv) lists subjects 60 and 61 (salsa) as captured at 60 fps. Measured
  # on the 4 clips (cm units, 120 vs 60 fps): the feet's dominant speed frequency is 2.0-2.2 Hz
  # per foot at 120 (about 4 steps/s, salsa at ~320 bpm) vs 1.0-1.1 Hz at 60 (2 steps/s: 6
  # steps per 8 beats at ~170 bpm, a usual salsa tempo); the 99th percentile ankle speed is
  # 5.5-7.5 m/s at 120, above the swing-foot peaks of running (5.4 m/s in cmu_asfamc 02_03),
  # vs 2.7-3.8 m/s at 60, like walking (3.8-4.9 m/s); the median hip speed of a couple
  # dancing in place is 0.75-1.3 m/s at 120, faster than walk 02_01 (1.17 m/s), vs 0.37-0.65
  # at 60. The Indian clips of the same set, 120 fps per the readme, stay plausible at 120.
  fps_override: 60
cmu_bvh_daz:
  # Every one of these cgspeed conversions opens with a T-pose frame (root rotation exactly 0 0 0,
  # the body elsewhere) and blends from it into the motion: measured on the 35 clips, a joint turns
  # 13-77 degrees a frame up to frame 4, against a median of 1-5 and at most 10 from there on.
  # (cmu_bvh_acrnn opens the same way; it is left as it is so that its val clips, the Indian
  # dance, keep their frames.)
  lead_in_frames: 5
cmu_bvh_daz/08/08_07.bvh:
  # its root also stays put through frame 6, then jumps 8 cm (9.3 m/s) to frame 7
  lead_in_frames: 7
cmu_bvh_daz/09/09_10.bvh:
  # CMU run 09_10 is broken past its lead-in: its hip runs 0.8 m lower than in the other runs of
  # subject 09 (at -0.12 to 0.24 m in the file, against 0.75-0.94 m) and bobs by 0.37 m, against
  # 0.10-0.15 m; its speed swings between 0.1 and 10.3 m/s within a stride (1.8-4.8 m/s in the
  # others), and joints turn up to 50 degrees a frame at 120 fps (at most 10 in the others).
  exclude: >-
    broken capture: the hip 0.8 m too low and bobbing 0.37 m, its speed swinging 0.1-10 m/s within
    a stride, joints turning up to 50 degrees a frame
