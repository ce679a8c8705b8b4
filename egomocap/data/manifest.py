"""The data set's manifest, ``sources.json``: every file with the public repository, commit and
path it comes from, unchanged, and its sha256; and whether a fetch of it has finished."""

import hashlib
import json
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path

MANIFEST = Path(__file__).with_name("sources.json")
RECORD = "FETCHED.json"
DEFAULT_MIRROR = "https://raw.githubusercontent.com"  # serves owner/name/commit/path


class FetchError(ValueError):
    """A download that cannot go on: one line naming the file and what went wrong."""


@dataclass(frozen=True)
class SourceFile:
    path: str           # where it lands, relative to the data folder
    sha256: str
    size: int
    url: str = ""       # empty for a notice
    notice: str = ""    # licence text kept in the manifest (no upstream repository holds it)


def load_manifest(path=MANIFEST):
    return json.loads(Path(path).read_text())


def set_names(manifest):
    return [s["name"] for s in manifest["sets"]]


def source_files(manifest, sets=None, mirror=DEFAULT_MIRROR):
    """The files of the chosen sets (all by default), each with its download URL."""
    known = set_names(manifest)
    unknown = sorted(set(sets or ()) - set(known))
    if unknown:
        raise FetchError(f"unknown data set {', '.join(unknown)} (the sets are: {', '.join(known)})")
    files = []
    for entry in manifest["sets"]:
        if sets and entry["name"] not in sets:
            continue
        for item in entry["files"]:
            url = ""
            if "source" in item:
                url = "/".join([mirror.rstrip("/"), entry["repository"], entry["commit"],
                                urllib.parse.quote(item["source"])])
            files.append(SourceFile(item["path"], item["sha256"], item["size"], url, item.get("notice", "")))
    return files


def sha256_of(path):
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def fetched_everything(folder, manifest_path=MANIFEST):
    """Whether a fetch of every set has finished in ``folder``."""
    try:
        record = json.loads((Path(folder) / RECORD).read_text())
    except (OSError, ValueError):
        return False
    return set(record.get("sets", ())) >= set(set_names(load_manifest(manifest_path)))
