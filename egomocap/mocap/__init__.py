"""Real mocap (BVH, ASF/AMC, AMP humanoid npy) -> 15-joint world-frame clips at 25 fps."""
