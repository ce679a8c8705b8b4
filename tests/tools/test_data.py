"""The repository's data set and `egomocap data fetch`.

The fetch is tested against an HTTP server of the test's own on 127.0.0.1 that serves a small
mirror laid out as the real one (owner/name/commit/path): there is no outside network here.
"""

import hashlib
import http.server
import io
import json
import os
import re
import socket
import subprocess
import sys
import threading
import urllib.parse
from pathlib import Path

import pytest

from egomocap.data import paths
from egomocap.data.fetch import fetch
from egomocap.data.manifest import MANIFEST, RECORD, FetchError, fetched_everything, load_manifest, set_names

from data_files import FULL_DATA, REPO, needs_full_data

EGOMOCAP = Path(sys.executable).parent / "egomocap"
REPOSITORY_DATA_LIMIT_BYTES = 15_000_000
COMMIT = "0123456789abcdef0123456789abcdef01234567"


def sha256(data):
    return hashlib.sha256(data).hexdigest()


class MirrorHandler(http.server.BaseHTTPRequestHandler):
    """GET with byte ranges; a path in ``server.cut_once`` gets half its bytes once, then the
    connection is closed (a download interrupted mid-file)."""

    def do_GET(self):
        self.server.requests.append((self.path, self.headers.get("Range")))
        path = self.server.root / urllib.parse.unquote(self.path.lstrip("/"))
        if not path.is_file():
            self.send_error(404)
            return
        data = path.read_bytes()
        start = 0
        if self.headers.get("Range"):
            start = int(re.fullmatch(r"bytes=(\d+)-", self.headers["Range"]).group(1))
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        else:
            self.send_response(200)
        body = data[start:]
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.path in self.server.cut_once:
            self.server.cut_once.discard(self.path)
            body = body[:len(body) // 2]
            self.close_connection = True
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture
def mirror(tmp_path):
    """A mirror of two small sets on 127.0.0.1 and their manifest: (server, manifest path)."""
    root = tmp_path / "mirror"
    files = {("someone/mocap-data", "clips/walk one.bvh"): os.urandom(300_000),  # a space in the upstream name
             ("someone/mocap-data", "clips/run.bvh"): b"HIERARCHY\n" * 100,
             ("lab/calibs", "fisheye.calibration.json"): b'{"size": [1280, 1024]}'}
    for (repository, source), data in files.items():
        path = root / repository / COMMIT / source
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    notice = "Terms of the mocap data.\n"
    manifest = {"sets": [
        {"name": "mocap/small", "repository": "someone/mocap-data", "commit": COMMIT, "licence": "terms",
         "files": [{"path": "mocap/small/LICENSE.txt", "notice": "LICENSE.txt", "sha256": sha256(notice.encode()),
                    "size": len(notice)},
                   {"path": "mocap/small/run.bvh", "source": "clips/run.bvh",
                    "sha256": sha256(files["someone/mocap-data", "clips/run.bvh"]), "size": 1000},
                   {"path": "mocap/small/walk_one.bvh", "source": "clips/walk one.bvh",
                    "sha256": sha256(files["someone/mocap-data", "clips/walk one.bvh"]), "size": 300_000}]},
        {"name": "calibration", "repository": "lab/calibs", "commit": COMMIT, "licence": "Apache-2.0",
         "files": [{"path": "calibration/rig.json", "source": "fisheye.calibration.json",
                    "sha256": sha256(files["lab/calibs", "fisheye.calibration.json"]), "size": 22}]}],
        "notices": {"LICENSE.txt": notice}}
    manifest_path = tmp_path / "sources.json"
    manifest_path.write_text(json.dumps(manifest))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), MirrorHandler)
    server.root, server.requests, server.cut_once = root, [], set()
    server.url = f"http://127.0.0.1:{server.server_address[1]}"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server, manifest_path
    server.shutdown()
    server.server_close()
    thread.join(10)


def test_fetch_checks_every_file_and_resumes_an_interrupted_download(mirror, tmp_path):
    server, manifest_path = mirror
    into = tmp_path / "data"
    big = f"/someone/mocap-data/{COMMIT}/clips/walk%20one.bvh"
    server.cut_once.add(big)
    with pytest.raises(FetchError) as error:
        fetch(into, mirror=server.url, manifest_path=manifest_path, stream=io.StringIO())
    assert str(error.value).startswith(f"could not download mocap/small/walk_one.bvh from 127.0.0.1:"
                                       f"{server.server_address[1]} (the connection closed after 150000 of 300000 bytes)")
    partial = into / "mocap/small/walk_one.bvh.part"
    assert partial.stat().st_size == 150_000
    assert (into / "mocap/small/LICENSE.txt").read_text() == "Terms of the mocap data.\n"
    assert (into / "mocap/small/run.bvh").is_file()
    assert not (into / RECORD).exists() and not fetched_everything(into, manifest_path)

    server.requests.clear()
    log = io.StringIO()
    downloaded, kept = fetch(into, mirror=server.url, manifest_path=manifest_path, stream=log)
    assert (downloaded, kept) == (2, 2)  # the notice and run.bvh were already there
    assert (big, "bytes=150000-") in server.requests
    assert not partial.exists()
    manifest = json.loads(manifest_path.read_text())
    for entry in manifest["sets"]:
        for item in entry["files"]:
            assert sha256((into / item["path"]).read_bytes()) == item["sha256"]
    assert fetched_everything(into, manifest_path)
    assert "[4/4] calibration/rig.json (downloaded)" in log.getvalue()

    server.requests.clear()
    assert fetch(into, mirror=server.url, manifest_path=manifest_path, stream=io.StringIO()) == (0, 4)
    assert server.requests == []


def test_fetch_refuses_a_file_whose_bytes_differ_from_the_listed_sha256(mirror, tmp_path):
    server, manifest_path = mirror
    (server.root / "lab/calibs" / COMMIT / "fisheye.calibration.json").write_bytes(b'{"size": [640, 480]}  ')
    into = tmp_path / "data"
    with pytest.raises(FetchError, match=r"^calibration/rig.json: downloaded from http://127.0.0.1:\d+/lab/calibs/"
                                         r"[0-9a-f]{40}/fisheye.calibration.json but its sha256 is [0-9a-f]{64}, "
                                         r"not the listed [0-9a-f]{64}; the file was not kept$"):
        fetch(into, sets=["calibration"], mirror=server.url, manifest_path=manifest_path, stream=io.StringIO())
    assert list((into / "calibration").iterdir()) == []


def test_fetch_names_unknown_sets_and_missing_files(mirror, tmp_path):
    server, manifest_path = mirror
    with pytest.raises(FetchError, match=r"^unknown data set mocap/big \(the sets are: mocap/small, calibration\)$"):
        fetch(tmp_path, sets=["mocap/big"], mirror=server.url, manifest_path=manifest_path)
    (server.root / "lab/calibs" / COMMIT / "fisheye.calibration.json").unlink()
    with pytest.raises(FetchError, match=r"^calibration/rig.json: http://127.0.0.1:\d+/lab/calibs/[0-9a-f]{40}/"
                                         r"fisheye.calibration.json answered HTTP 404 Not Found$"):
        fetch(tmp_path, sets=["calibration"], mirror=server.url, manifest_path=manifest_path, stream=io.StringIO())


def test_fetch_offline_fails_in_one_line_naming_what_it_could_not_reach(tmp_path):
    with socket.socket() as probe:  # a port on which nothing listens
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    result = subprocess.run([str(EGOMOCAP), "data", "fetch", "--into", str(tmp_path / "d"), "--sets", "calibration",
                             "--mirror", f"http://127.0.0.1:{port}"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and result.stdout == ""
    assert re.fullmatch(rf"egomocap data: error: could not download calibration/\S+ from 127.0.0.1:{port} "
                        r"\(.*refused.*\); run the fetch again to resume where it stopped\n", result.stderr), result.stderr


def test_the_full_data_is_found_given_beside_or_fetched(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "REPOSITORY", tmp_path / "clone")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("EGOMOCAP_SHARED_DATA", raising=False)
    fetched = tmp_path / "cache/egomocap/data"
    assert paths.full_data_candidates() == [tmp_path / "shared/data", fetched]
    assert paths.full_data(must_exist=False) is None
    with pytest.raises(ValueError, match=r"the full development data set is not here \(searched .*shared/data, "
                                         r".*cache/egomocap/data\): set EGOMOCAP_SHARED_DATA, .*`egomocap data fetch`"):
        paths.full_data()
    (fetched / "mocap").mkdir(parents=True)
    assert paths.full_data(must_exist=False) is None  # a fetch that has not finished does not count
    (fetched / RECORD).write_text(json.dumps({"sets": set_names(load_manifest())}))
    assert paths.full_data() == fetched
    (tmp_path / "shared/data/mocap").mkdir(parents=True)
    assert paths.full_data() == tmp_path / "shared/data"
    monkeypatch.setenv("EGOMOCAP_SHARED_DATA", str(tmp_path / "elsewhere"))
    assert paths.full_data(must_exist=False) is None


def repository_data_files():
    """The files of data/ that the repository holds: in a git checkout what git tracks there (a
    developer's caches and renders beside them are ignored), else every file."""
    listed = subprocess.run(["git", "ls-files", "-z", "data"], cwd=paths.REPOSITORY, capture_output=True)
    if listed.returncode == 0 and listed.stdout:
        files = (paths.REPOSITORY / name for name in listed.stdout.decode().split("\0") if name)
    else:
        files = paths.REPOSITORY_DATA.rglob("*")
    return sorted(p for p in files if p.is_file() and p.name != "README.md")


def test_the_repository_data_is_small_listed_with_its_sha256_and_unchanged_from_upstream():
    files = repository_data_files()
    assert sum(p.stat().st_size for p in files) <= REPOSITORY_DATA_LIMIT_BYTES
    readme = (paths.REPOSITORY_DATA / "README.md").read_text()
    listed = dict(re.findall(r"^\| `([^`]+)` \| .* \| `([0-9a-f]{64})` \|$", readme, flags=re.M))
    assert listed == {str(p.relative_to(paths.REPOSITORY_DATA)): sha256(p.read_bytes()) for p in files}
    upstream = {item["path"]: item["sha256"] for entry in load_manifest()["sets"] for item in entry["files"]}
    for path in files:
        if path.name != "NOTICE":  # ours: the attribution the Apache licence asks for
            assert upstream[str(path.relative_to(paths.REPOSITORY_DATA))] == sha256(path.read_bytes()), path
    for path in files:  # each set's licence beside it: data/calibration/, data/mocap/<set>/
        relative = path.relative_to(paths.REPOSITORY_DATA)
        set_folder = paths.REPOSITORY_DATA.joinpath(*relative.parts[:1 if relative.parts[0] == "calibration" else 2])
        assert list(set_folder.glob("LICENSE*")), f"{path}: no licence in {set_folder}"


def test_egomocap_finds_the_repository_data_without_any_variable(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "EGOMOCAP_SHARED_DATA"}
    result = subprocess.run([str(EGOMOCAP), "data", "info"], capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[0] == f"repository data: {REPO / 'data'} (data/README.md)"
    assert all(f"  {name} " in result.stdout for name in set_names(load_manifest()))


@needs_full_data
def test_the_manifest_lists_every_file_of_the_full_data_set_with_its_sha256():
    manifest = load_manifest(MANIFEST)
    listed = {item["path"]: item for entry in manifest["sets"] for item in entry["files"]}
    for path, item in listed.items():
        data = (FULL_DATA / path).read_bytes()
        assert (len(data), sha256(data)) == (item["size"], item["sha256"]), path
    present = {str(p.relative_to(FULL_DATA)) for p in FULL_DATA.rglob("*") if p.is_file()}
    assert present - set(listed) <= {"README.md", "mocap_more/README.md", "environments/README.md", "mocap/cmu_amp_npy/SOURCE.md",
                                     "mocap/cmu_bvh_iclone/SOURCE.md", RECORD}
