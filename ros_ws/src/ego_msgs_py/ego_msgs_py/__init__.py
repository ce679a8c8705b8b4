"""Shared vocabulary of the egocentric motion-capture graph: skeleton, fisheye camera, messages."""
