"""`egomocap data fetch | info`: the full development data set, and where each set is found
(:mod:`egomocap.data.fetch`)."""

from pathlib import Path

from egomocap.data.fetch import fetch
from egomocap.data.manifest import DEFAULT_MIRROR, load_manifest
from egomocap.data.paths import REPOSITORY_DATA, full_data, full_data_candidates, user_data_folder


def add_data_commands(commands):
    parser = commands.add_parser("data", help="the data sets: where they are, and download the full one")
    data = parser.add_subparsers(dest="data_command", required=True, metavar="SUBCOMMAND")
    get = data.add_parser("fetch", help="download the full development data set from its public sources (sha256-checked, "
                                        "resumable)")
    get.add_argument("--into", default=None, help=f"folder to fill (default: {user_data_folder()})")
    get.add_argument("--sets", nargs="+", metavar="SET", help="only these sets (default: all; `egomocap data info` "
                                                              "lists them)")
    get.add_argument("--mirror", default=DEFAULT_MIRROR,
                     help="base URL of a server laid out as OWNER/NAME/COMMIT/PATH (default: %(default)s)")
    get.set_defaults(run=_run_fetch)
    info = data.add_parser("info", help="where the repository's data and the full data set are found, and the sets")
    info.set_defaults(run=_run_info)


def _run_fetch(args):
    into = Path(args.into) if args.into else user_data_folder()
    downloaded, kept = fetch(into, args.sets, args.mirror)
    print(f"data fetch: {into}: {downloaded} files downloaded, {kept} already there, all sha256-checked")
    if into.resolve() not in [p.resolve() for p in full_data_candidates()]:
        print(f"data fetch: egomocap looks elsewhere first; to use this folder: export EGOMOCAP_SHARED_DATA={into}")


def _run_info(args):
    print(f"repository data: {REPOSITORY_DATA} (data/README.md)")
    found = full_data(must_exist=False)
    searched = ", ".join(map(str, full_data_candidates()))
    print(f"full data set:   {found if found else 'not found'} (searched {searched})")
    manifest = load_manifest()
    for entry in manifest["sets"]:
        size = sum(f["size"] for f in entry["files"]) / 1e6
        print(f"  {entry['name']:26s} {len(entry['files']):4d} files {size:6.1f} MB  {entry['licence']}  "
              f"({entry['repository']} @ {entry['commit'][:8]})")
