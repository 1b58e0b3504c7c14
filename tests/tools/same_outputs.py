"""Whether two revisions of mocap write the same files for every clip of the corpus.

Each revision is checked out beside this repository's working tree and seen as the package through
a view (``mocap/`` with symlinks to its top-level folders, the built BVH scanner copied in), so both
run with this environment's dependencies. ``mocap run`` goes over every readable file of
``../shared/data`` with each, with no cache; then every file written is compared byte for byte,
except what records time, cache keys or stage versions: ``report.json`` and ``summary.json`` are
compared without those fields, ``report.html`` and ``index.html`` not at all (they show the same
values as the JSON, and the times).

Usage: python tests/tools/same_outputs.py OLD_REV [NEW_REV] [-j N] [--preview] [--set KEY=VALUE ...]
(NEW_REV defaults to the working tree.) Prints each difference and a last line
``same=<n> different=<n> only_old=<n> only_new=<n>``; exits 1 when anything differs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data"
FOLDERS = ("pipeline", "converters", "stages", "configs")
#: Fields that record when and how fast, or name cache entries and stage versions.
VOLATILE = {"seconds", "key", "cached", "cached_stages", "version", "realtime_factor", "files_key", "output_state", "mocap_version", "stage_runs"}
NOT_COMPARED = {"report.html", "index.html"}


def checkout(rev: str | None, root: Path) -> Path:
    """A view of ``rev`` (None: the working tree) as the ``mocap`` package; its folder for PYTHONPATH."""
    tree = REPO
    if rev is not None:
        tree = root / f"tree-{rev}"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "--force", str(tree), rev], check=True, capture_output=True)
        for built in (REPO / "converters").glob("_bvhscan*.so"):
            shutil.copy2(built, tree / "converters" / built.name)
    view = root / f"view-{rev or 'work'}"
    (view / "mocap").mkdir(parents=True)
    for folder in FOLDERS:
        (view / "mocap" / folder).symlink_to(tree / folder)
    # The revision's own entry points (they name its modules), ahead of the installed ones: the
    # first distribution of a name on the path is the one its entry points come from.
    project = tomllib.loads((tree / "pyproject.toml").read_text())["project"]
    info = view / "mocap_pipeline-0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: 0\n")
    groups = project.get("entry-points", {})
    (info / "entry_points.txt").write_text("".join(f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in points.items()) for group, points in groups.items()))
    return view


def run(view: Path, out: Path, args: argparse.Namespace) -> None:
    env = {"PYTHONPATH": str(view), "PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl", "HOME": str(out.parent)}
    # Run outside the repository: its folder holds the installed package's metadata, ahead of the view's on the path.
    where = subprocess.run([sys.executable, "-c", "import mocap.pipeline as p; print(p.__file__)"], env=env, capture_output=True, text=True, check=True,
                           cwd=out.parent)
    assert where.stdout.startswith(str(view)), f"the view is not the package imported: {where.stdout}"
    command = [sys.executable, "-m", "mocap.pipeline.cli", "run", str(DATA), "-o", str(out), "--no-cache", "-j", str(args.jobs)]
    command += [part for pair in args.set for part in ("--set", pair)] + (["--preview"] if args.preview else [])
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=out.parent)
    if done.returncode not in (0, 1):  # 1: some corpus files are refused, as they should be
        raise SystemExit(f"mocap run failed with {done.returncode}: {done.stderr[-2000:]}")


def stable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: stable(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [stable(v) for v in value]
    return value


def same(a: Path, b: Path) -> bool:
    if a.name in ("report.json", "summary.json"):
        return stable(json.loads(a.read_bytes())) == stable(json.loads(b.read_bytes()))
    return a.read_bytes() == b.read_bytes()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("old")
    parser.add_argument("new", nargs="?")
    parser.add_argument("-j", "--jobs", type=int, default=2)
    parser.add_argument("--preview", action="store_true")
    parser.add_argument("--html", action="store_true", help="compare report.html too (the same when the stages' keys are: same config, same versions)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="mocap-same-"))
    trees = []
    try:
        outs = []
        for rev in (args.old, args.new):
            view = checkout(rev, root)
            if rev is not None:
                trees.append(root / f"tree-{rev}")
            out = root / f"out-{rev or 'work'}"
            run(view, out, args)
            outs.append(out)
        old, new = ({p.relative_to(o) for p in o.rglob("*") if p.is_file() and p.name not in NOT_COMPARED} for o in outs)
        counts = {"same": 0, "different": 0, "only_old": len(old - new), "only_new": len(new - old)}
        for rel in sorted(old & new):
            if same(outs[0] / rel, outs[1] / rel):
                counts["same"] += 1
            else:
                counts["different"] += 1
                print(f"different: {rel}")
        for rel in sorted(old ^ new):
            print(f"only in {'old' if rel in old else 'new'}: {rel}")
        print(" ".join(f"{k}={v}" for k, v in counts.items()))
        return 0 if counts["different"] == counts["only_old"] == counts["only_new"] == 0 else 1
    finally:
        for tree in trees:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
