"""`egomocap data fetch`: the full development data set from its public sources.

``sources.json`` (:mod:`egomocap.data.manifest`) lists every file of the set with the public
repository, commit and path it comes from, unchanged, and its sha256. Each file is downloaded into ``<into>/<path>.part``, then
checked and renamed into place, so an interrupted fetch resumes where it stopped: verified files
are kept, and a partial file continues with an HTTP range request. The set counts as complete
(``egomocap.data.paths.full_data``) once ``FETCHED.json`` is written, after the last file.

`egomocap data info` says where each data set is found.
"""

import hashlib
import http.client
import json
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from egomocap.data.manifest import (
    DEFAULT_MIRROR,
    MANIFEST,
    RECORD,
    FetchError,
    load_manifest,
    set_names,
    sha256_of,
    source_files,
)

CHUNK = 1 << 16
TIMEOUT_S = 30


class ProgressBar:
    """One line on a terminal, redrawn at most 10 times a second; a line per file elsewhere."""

    def __init__(self, total_bytes, files, stream=sys.stderr):
        self.total, self.files, self.stream = total_bytes, files, stream
        self.done_bytes, self.done_files, self._drawn = 0, 0, 0.0
        self.tty = stream.isatty()
        self.began = time.monotonic()

    def advance(self, nbytes):
        self.done_bytes += nbytes
        now = time.monotonic()
        if self.tty and now - self._drawn > 0.1:
            self._drawn = now
            self._draw()

    def file_done(self, path, how):
        self.done_files += 1
        if self.tty:
            self._draw()
        else:
            self.stream.write(f"  [{self.done_files}/{self.files}] {path} ({how})\n")

    def _draw(self):
        fraction = self.done_bytes / self.total if self.total else 1.0
        bar = "#" * int(30 * fraction)
        rate = self.done_bytes / max(time.monotonic() - self.began, 1e-3) / 1e6
        self.stream.write(f"\r  [{bar:<30}] {100 * fraction:5.1f} %  {self.done_bytes / 1e6:7.1f} of "
                          f"{self.total / 1e6:.1f} MB  {self.done_files}/{self.files} files  {rate:5.1f} MB/s")
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")


def _download(item, target, bar):
    """``item`` into ``target`` by way of ``target.part``, resuming a partial file."""
    part = target.with_name(target.name + ".part")
    offset = part.stat().st_size if part.exists() else 0
    if offset > item.size:
        part.unlink()
        offset = 0
    if offset < item.size or not item.size:
        _receive(item, part, offset, bar)
    else:
        bar.advance(offset)
    got = sha256_of(part)
    if got != item.sha256:
        part.unlink()
        raise FetchError(f"{item.path}: downloaded from {item.url} but its sha256 is {got}, not the listed "
                         f"{item.sha256}; the file was not kept")
    part.replace(target)


def _receive(item, part, offset, bar):
    """Append the bytes of ``item`` from ``offset`` on to ``part`` (all of them if the server
    ignores the range)."""
    request = urllib.request.Request(item.url, headers={"User-Agent": "egomocap-data-fetch"})
    if offset:
        request.add_header("Range", f"bytes={offset}-")
    host = urllib.parse.urlsplit(item.url).netloc
    try:
        with urllib.request.urlopen(request, timeout=TIMEOUT_S) as response:
            if offset and response.status != 206:
                offset = 0
            bar.advance(offset)
            received = 0
            with open(part, "ab" if offset else "wb") as out:
                while block := response.read(CHUNK):
                    out.write(block)
                    received += len(block)
                    bar.advance(len(block))
            if offset + received < item.size:  # http.client ends a cut response quietly
                raise ConnectionError(f"the connection closed after {offset + received} of {item.size} bytes")
    except urllib.error.HTTPError as err:
        raise FetchError(f"{item.path}: {item.url} answered HTTP {err.code} {err.reason}") from None
    # Network failures, a connection cut mid-file included; a local write error stays an OSError of its own.
    except (urllib.error.URLError, http.client.HTTPException, ConnectionError, TimeoutError) as err:
        reason = getattr(err, "reason", None) or err
        raise FetchError(f"could not download {item.path} from {host} ({reason}); run the fetch again to resume "
                         "where it stopped") from None


def fetch(into, sets=None, mirror=DEFAULT_MIRROR, manifest_path=MANIFEST, stream=sys.stderr):
    """Download the chosen sets (all by default) into ``into``; returns (downloaded, kept) counts."""
    into = Path(into)
    manifest = load_manifest(manifest_path)
    files = source_files(manifest, sets, mirror)
    into.mkdir(parents=True, exist_ok=True)
    bar = ProgressBar(sum(f.size for f in files), len(files), stream)
    downloaded = kept = 0
    try:
        for item in files:
            target = into / item.path
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.is_file() and target.stat().st_size == item.size and sha256_of(target) == item.sha256:
                kept += 1
                bar.advance(item.size)
                bar.file_done(item.path, "already here")
                continue
            if item.notice:
                text = manifest["notices"][item.notice].encode()
                if hashlib.sha256(text).hexdigest() != item.sha256:
                    raise FetchError(f"{manifest_path}: notice {item.notice} does not match the sha256 listed "
                                     f"for {item.path}")
                target.write_bytes(text)
                bar.advance(item.size)
            else:
                _download(item, target, bar)
            downloaded += 1
            bar.file_done(item.path, "downloaded")
    finally:
        bar.close()
    record = {"sets": sets or set_names(manifest), "files": len(files), "mirror": mirror,
              "manifest_sha256": sha256_of(manifest_path), "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    (into / RECORD).write_text(json.dumps(record, indent=2) + "\n")
    return downloaded, kept
