"""Where the real third-party data lies: ../shared/data beside the repository (never copied in),
or wherever EGOMOCAP_SHARED_DATA points."""

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("EGOMOCAP_SHARED_DATA", REPO.parent / "shared" / "data"))
CALIBRATIONS = {
    "mo2cap2": SHARED_DATA / "calibration" / "mo2cap2_rig_fisheye.json",
    "egowholemocap": SHARED_DATA / "calibration" / "egowholemocap_rig_01_12_fisheye.json",
}
