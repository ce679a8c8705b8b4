"""The data the tests read (docs/data.md).

The repository's own small set (``data/``) is always there: the calibrations and the clips the
core tests use. The full development set (every mocap clip, the foreign bags) is found as
``egomocap.data.paths.full_data`` finds it. Tests that need it carry the ``full_data`` mark: they are
skipped with one line when it is absent, and fail the run instead under
``EGOMOCAP_REQUIRE_FULL_DATA=1`` (what CI sets).
"""

import pytest

from egomocap.data.paths import (
    EGOWHOLEMOCAP_CALIBRATION,
    MO2CAP2_CALIBRATION,
    REPOSITORY_DATA,
    full_data,
    full_data_candidates,
)
from egomocap.data.paths import REPOSITORY as REPO

FULL_DATA_FOUND = full_data(must_exist=False)
# Where the full set's files would be; they exist only when FULL_DATA_FOUND.
FULL_DATA = FULL_DATA_FOUND or full_data_candidates()[0]

CALIBRATIONS = {"mo2cap2": MO2CAP2_CALIBRATION, "egowholemocap": EGOWHOLEMOCAP_CALIBRATION}
REPO_MOCAP = REPOSITORY_DATA / "mocap"
FULL_MOCAP = FULL_DATA / "mocap"
SUBJECT_02 = REPO_MOCAP / "cmu_asfamc" / "subjects" / "02"
WALK = SUBJECT_02 / "02_01.amc"   # 72 frames of a test-split walk
DEMO_CLIP = SUBJECT_02 / "02_10.amc"

needs_full_data = pytest.mark.full_data
# An estimator that never skips a frame: for tests of what the graph computes, which must not
# depend on whether a busy machine keeps up at 25 fps (`egomocap bench` measures that). Its
# reader history is longer than the default second too, for a machine slower still.
LOSSLESS_ESTIMATOR = {"backlog_frames": 100_000, "qos_depth": 250, "max_frame_age_ms": 0.0}


def full_data_files(files):
    """``files()`` of the full set for a parametrisation, or none when the set is absent."""
    return files() if FULL_DATA_FOUND else []
