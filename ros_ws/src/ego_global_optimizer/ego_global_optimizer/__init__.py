"""Local poses + heatmaps + camera odometry -> optimised global poses over 10-frame segments."""
