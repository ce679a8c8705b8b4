"""Where the shared third-party data lives: ``$EGOMOCAP_SHARED_DATA``, else ``../shared/data``
beside the repository (README: data). Nothing of it is copied into the repository."""

import os
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parent.parent


def shared_data():
    return Path(os.environ.get("EGOMOCAP_SHARED_DATA", REPOSITORY.parent / "shared" / "data"))


def default_calibration(must_exist=True):
    """The Mo2Cap2 rig's calibration in the shared data."""
    path = shared_data() / "calibration" / "mo2cap2_rig_fisheye.json"
    if must_exist and not path.is_file():
        raise ValueError(f"no calibration given and the default {path} does not exist "
                         "(pass --calibration or set EGOMOCAP_SHARED_DATA)")
    return path
