# Per-set corrections, keyed by the folders that end in the set (matched against the folders of
# the source file; the longest match wins). fps_override replaces the source rate of its files.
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
