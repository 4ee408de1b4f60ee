"""`hjepa artifacts`: what the stages of a run wrote (datasets, checkpoints, evaluation media), and
downloads of them.

    hjepa artifacts 12                               # the artifacts of run 12
    hjepa artifacts --files 7                        # the files of artifact 7 (a directory's)
    hjepa artifacts --download 7 --out here/         # every file of artifact 7, under here/
    hjepa artifacts --download 7 --file final.pt     # one file of it
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from service.cli.pages import add_page_arguments, print_page
from service.client import ApiError, Client


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", nargs="?", type=int, help="list this run's artifacts")
    parser.add_argument("--job", type=int, help="list this job's artifacts")
    parser.add_argument("--files", type=int, metavar="ARTIFACT", help="list the files of this artifact")
    parser.add_argument("--download", type=int, metavar="ARTIFACT", help="download this artifact's files")
    parser.add_argument("--file", help="with --download: only this file (a path from --files)")
    parser.add_argument("--out", type=Path, default=Path("."), help="with --download: write under this directory")
    add_page_arguments(parser)


def table(items: list[dict]) -> str:
    header = f"{'artifact':>8} {'job':>6} {'kind':<12} {'name':<16} {'bytes':>12}  uri"
    rows = [f"{a['id']:>8} {a['job_id']:>6} {a['kind']:<12} {a['name']:<16} {a['size_bytes']:>12,}  {a['uri']}"
            for a in items]
    return "\n".join([header, *rows])


def files_table(items: list[dict]) -> str:
    return "\n".join([f"{'bytes':>12}  path", *(f"{f['size_bytes']:>12,}  {f['path']}" for f in items)])


def inside(root: Path, relative: str) -> Path:
    """`root / relative`, refusing a path the server named that would land outside `root`."""
    target = (root / relative).resolve()
    if not target.is_relative_to(root.resolve()):
        raise ValueError(f"refusing to write {relative!r} outside {root}")
    return target


def download(client: Client, artifact: int, file: str | None, out: Path) -> list[Path]:
    names = [file] if file else [f["path"] for f in client.artifact_files(artifact)["items"]]
    written = []
    for name in names:
        target = inside(out, name)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(client.download_artifact(artifact, name))
        written.append(target)
    return written


def run(args: argparse.Namespace, client: Client | None = None) -> int:
    client = client or Client.from_settings(api_url=args.api_url)
    if args.download is not None:
        try:
            written = download(client, args.download, args.file, args.out)
        except (ApiError, ValueError) as error:
            print(f"hjepa artifacts: {error}", file=sys.stderr)
            return 1
        for path in written:
            print(path)
        return 0
    if args.files is not None:
        return print_page("artifacts", args, lambda: client.artifact_files(args.files), files_table, "files")
    if args.run is None and args.job is None:
        print("hjepa artifacts: give RUN, --job JOB, --files ARTIFACT or --download ARTIFACT", file=sys.stderr)
        return 2
    return print_page("artifacts", args, lambda: client.artifacts(run_id=args.run, job_id=args.job, limit=args.limit,
                                                                  offset=args.offset), table, "artifacts")
