# Estimator v3 (issue 41): EfficientNet-Lite0 from its ImageNet weights, on renders 70 % set in the
# shared panoramas (the default --environments) and 30 % in the procedural rooms.
#   egomocap train-estimator --recipe training/estimator_v3.yaml --data data/ego --out data/estimator_v3 \
#       --cache data/estimator_cache_v3 --checkpoint training/estimator_v3_checkpoint.pt --resume
config: {backbone: efficientnet_lite0, backbone_blocks: 11, encoder_size: 192, decoder: [64, 32]}
steps: 12000
lr: 1.0e-3
looks: 2
pose_mix: 1.0
joint_weight: 20.0
max_zoom: 0.1
max_shift_px: 50.0
occluders: 0.1
