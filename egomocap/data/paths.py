"""Where the data lives (docs/data.md).

Two sets, found without any variable:

- the repository's own small set, ``data/`` in the checkout: both fisheye calibrations and the
  few mocap clips that the demo, the benchmark and the core tests use (``data/README.md``);
- the full development set (all the mocap, the foreign bags), which stays outside the
  repository: ``$EGOMOCAP_SHARED_DATA``, else ``../shared/data`` beside the checkout, else what
  ``egomocap data fetch`` downloaded into the user data folder.
"""

import os
from pathlib import Path

from egomocap.data.manifest import fetched_everything

REPOSITORY = Path(__file__).resolve().parents[2]
REPOSITORY_DATA = REPOSITORY / "data"

MO2CAP2_CALIBRATION = REPOSITORY_DATA / "calibration" / "mo2cap2_rig_fisheye.json"
EGOWHOLEMOCAP_CALIBRATION = REPOSITORY_DATA / "calibration" / "egowholemocap_rig_01_12_fisheye.json"

FULL_DATA_HINT = ("set EGOMOCAP_SHARED_DATA, clone beside ../shared, or download it with `egomocap data fetch`")


def user_data_folder():
    """Where `egomocap data fetch` puts the full set by default: $XDG_CACHE_HOME/egomocap/data,
    else ~/.cache/egomocap/data."""
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "egomocap" / "data"


def full_data_candidates():
    """The places searched for the full set, in order."""
    if os.environ.get("EGOMOCAP_SHARED_DATA"):
        return [Path(os.environ["EGOMOCAP_SHARED_DATA"])]
    return [REPOSITORY.parent / "shared" / "data", user_data_folder()]


def _holds_full_data(folder):
    """A given or shared folder counts when it has the mocap; the user data folder only once a
    fetch of every set has finished there."""
    if folder == user_data_folder() and not os.environ.get("EGOMOCAP_SHARED_DATA"):
        return fetched_everything(folder)
    return (folder / "mocap").is_dir()


def full_data(must_exist=True):
    """The folder of the full development set, or None (``must_exist=False``) when there is none."""
    for folder in full_data_candidates():
        if _holds_full_data(folder):
            return folder
    if must_exist:
        searched = ", ".join(map(str, full_data_candidates()))
        raise ValueError(f"the full development data set is not here (searched {searched}): {FULL_DATA_HINT}")
    return None


def default_calibration(must_exist=True):
    """The Mo2Cap2 rig's calibration, shipped in the repository's data."""
    if must_exist and not MO2CAP2_CALIBRATION.is_file():
        raise ValueError(f"no calibration given and the default {MO2CAP2_CALIBRATION} is missing from this checkout "
                         "(pass --calibration)")
    return MO2CAP2_CALIBRATION


def default_environments():
    """The photographed panoramas of the full set (``environments/``), or None where there is no
    full set or it lacks them: the renders then use the procedural rooms alone."""
    folder = full_data(must_exist=False)
    folder = folder / "environments" if folder else None
    return folder if folder and folder.is_dir() and any(folder.glob("*.hdr")) else None


FASTDDS_PROFILE = REPOSITORY / "egomocap" / "config" / "fastdds_localhost_shm.xml"
