"""Fisheye images -> 15 joint heatmaps and a local 3D pose (the first stage of the pipeline)."""
