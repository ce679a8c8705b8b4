"""The options that several commands share, each declared here once with one help text:
``--calibration``, ``--model`` and ``--environments``."""

from pathlib import Path

from egomocap.data.paths import MO2CAP2_CALIBRATION, default_environments

CALIBRATION_FORMS = "any form of docs/cameras.md"
CALIBRATION_DEFAULTS = {
    "rig": f"default: the Mo2Cap2 rig's, {MO2CAP2_CALIBRATION.relative_to(MO2CAP2_CALIBRATION.parents[2])}",
    "camera_info": "default: the estimator takes it from CameraInfo on /ego/fisheye/camera_info",
    "rigs": "default: the Mo2Cap2 rig's and the EgoWholeMocap rig's, data/calibration/",
    "none": "default: none",
}


def add_calibration_option(parser, what="the fisheye camera's calibration", default="rig", required=False, many=False):
    """``--calibration FILE`` (``many``: one or more): ``default`` names what a run without it uses
    (a key of :data:`CALIBRATION_DEFAULTS`); the command resolves None to it."""
    note = "" if required else f"; {CALIBRATION_DEFAULTS[default]}"
    parser.add_argument("--calibration", required=required, metavar="FILE", nargs="+" if many else None,
                        help=f"{what}, {CALIBRATION_FORMS}{note}")


def add_model_option(parser, what="the estimator", exported=True):
    """``--model``: ``shipped`` (the network in the ego_pose_estimator package) or a model file;
    ``exported``: whether the YAML of an exported (ONNX, TorchScript) model will do too."""
    forms = "a .pt of train-estimator or the YAML of an exported model" if exported else "a .pt of train-estimator"
    parser.add_argument("--model", default="shipped", help=f"{what}: shipped (default) or {forms}")


def environments_option(value, renderer="mesh"):
    """An ``--environments`` value -> the folder, or None for ``none`` (the procedural rooms);
    the default (None given) is :func:`default_environments` for the mesh renderer, which draws
    them, and none for the others."""
    if value is None:
        return default_environments() if renderer == "mesh" else None
    if str(value).lower() == "none":
        return None
    return Path(value)


ENVIRONMENTS_HELP = ("folder of photographed 360-degree panoramas (.hdr) the renders are set in, beside the "
                     "procedural rooms; 'none' for the rooms alone (default: the shared data's environments/ "
                     "where it is found, else none)")


def add_environments_option(parser):
    """The ``--environments`` option, as every rendering command declares it."""
    parser.add_argument("--environments", metavar="DIR", help=ENVIRONMENTS_HELP)
