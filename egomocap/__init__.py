"""Command-line tools of the egocentric motion-capture system (`egomocap ...`), and the library
under them: ``cli`` (the commands), ``runs`` (demo, soak, bench: the node graph live), ``bags``,
``camera`` (calibration), ``eval`` (the offline benchmark), ``train``, ``render``, ``synth``
(egocentric sequences from mocap, simulated SLAM), ``mocap`` (readers) and ``data`` (where the
data is). docs/reference.md lists what is public."""

import sys

from egomocap.runs import ros_env

# `egomocap.ros_env`, the name docs/usage.md gave before the subpackages, keeps working.
sys.modules[f"{__name__}.ros_env"] = ros_env
