"""The ``mocap`` command line. Only this module turns errors into exit codes.

Exit status: 0 when every input succeeded, 1 when some input failed (a bad file, a reader that
crashed), 2 for usage and config errors, 3 for infrastructure errors a farm should retry (a Dask
scheduler out of reach, a full disk), 4 for an internal error (a bug: please report it). Errors
are one line on stderr; ``--debug`` adds tracebacks. A closed output pipe (``mocap inspect F |
head``) ends the command quietly.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
import traceback
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from . import __version__
from .errors import MocapError, UsageError
from .memory import keep_freed_memory

_EPILOG = """\
exit status:
  0 every input succeeded   1 some input failed   2 usage or config error
  3 infrastructure error worth a retry (scheduler unreachable, disk full)   4 internal error (a bug: report it)

examples:
  mocap demo -o out/                          import, map, track, export on the built-in walk
  mocap run takes/ -o out/ --preview          and render each clip: frames, contact sheet, GIF, plots in report.html
  mocap run takes/ -o out/ -j 4               every .bvh .fbx .glb .gltf .vrm under takes/, 4 worker processes
  mocap run a.fbx -o out/ --set stages.export.skeleton=source   the simulated motion on a.fbx's skeleton
  mocap run a.bvh -o out/ --set 'pipeline.stages=["import","map","export"]'   mapped, not simulated
  mocap run takes/ -o out/ --target hero.fbx  the simulated motion on your character, with its mesh
  mocap retarget takes/ -o out/ --target hero.glb --in-place   mapped onto it, no physics, travel on its root bone
  mocap stage import walk.bvh -o walk.mcb     one stage; its output is an intermediate file
  mocap stage map walk.mcb -o mapped.mcb
  mocap inspect walk.bvh --json               skeleton, frames, units and the detected rig mapping
  mocap cache info
  mocap run takes/ -o out/ --executor dask -j 8      a local Dask cluster (--scheduler tcp://HOST:PORT: an existing one)
  mocap farm openjd takes/ -o job/ --tasks 16        an Open Job Description job, one task per shard
"""


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", action="append", default=[], type=Path, metavar="CONFIG.toml",
                        help="config file layered over configs/default.toml (repeatable; later files win)")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                        help="override one setting, TOML value syntax: stages.export.formats=[\"bvh\"] (repeatable, applied last)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")


def _preview_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preview", action="store_true",
                        help="add the preview stage: rendered frames, contact sheet and GIF per clip, plots in report.html")


def _with_preview(args: argparse.Namespace) -> None:
    """``--preview``: the configured stages with ``preview`` appended, as one more override (so
    workers, farm tasks and the cache see the same pipeline)."""
    if not getattr(args, "preview", False):
        return
    from .config import load_settings

    stages = list(load_settings(args.config, args.overrides).pipeline.stages)
    if "preview" not in stages:
        args.overrides = [*args.overrides, "pipeline.stages=" + json.dumps([*stages, "preview"])]


def _batch_options(parser: argparse.ArgumentParser) -> None:
    """What ``run`` and ``retarget`` take: the inputs, the output folder, and how the batch runs."""
    parser.add_argument("inputs", nargs="+", metavar="INPUT", help="files or folders")
    parser.add_argument("-o", "--out", type=Path, required=True, metavar="OUT", help="output folder")
    parser.add_argument("-j", "--jobs", type=int, default=0, metavar="N", help="worker processes (default 0: one per core)")
    parser.add_argument("--shard", metavar="I/N", help="process only the I-th of N deterministic shards of the inputs (farm task arrays)")
    parser.add_argument("--executor", choices=["local", "dask"], default="local",
                        help="local: a pool of -j worker processes (default); dask: a Dask cluster")
    parser.add_argument("--log-json", type=Path, metavar="FILE", help="also write one JSON line per finished clip (and a last summary line) to FILE")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                        help="with --executor dask: an existing scheduler (default: start a local cluster of -j workers)")
    _timeout_option(parser)
    _verbose_option(parser)


def _verbose_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="also print every warning and every file written (both are always in OUT/summary.json and each report.json)")


def _target_options(parser: argparse.ArgumentParser, *, required: bool = False) -> None:
    parser.add_argument("--target", type=Path, required=required, metavar="CHARACTER",
                        help="put the motion on this character (FBX, GLB/glTF/VRM, BVH; with or without mesh and animation), "
                             "and draw it in the preview: stages.export.skeleton and stages.preview.body = \"target\"")
    parser.add_argument("--in-place", action="store_true",
                        help="take the horizontal travel off the hips (onto the character's root bone where it has one)")


def _with_target(args: argparse.Namespace) -> None:
    """``--target`` and ``--in-place`` as overrides of ``[stages.export]`` (the path made absolute, so
    workers and farm tasks see the same file)."""
    if getattr(args, "target", None) is not None:
        target = json.dumps(str(args.target.absolute()))  # as the user names it (a link is not resolved), from anywhere
        args.overrides = [*args.overrides, 'stages.export.skeleton="target"', f"stages.export.target={target}",
                          'stages.preview.body="target"', f"stages.preview.target={target}"]
    if getattr(args, "in_place", False):
        args.overrides = [*args.overrides, 'stages.export.root_motion="in_place"']


def _timeout_option(parser: argparse.ArgumentParser) -> None:
    from .batch import DEFAULT_CLIP_TIMEOUT_S

    parser.add_argument("--clip-timeout", type=float, default=DEFAULT_CLIP_TIMEOUT_S, metavar="SECONDS",
                        help=f"stop a clip that runs longer and fail it alone (default {DEFAULT_CLIP_TIMEOUT_S:g}; 0: no limit)")


def _cache_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache-dir", type=Path, metavar="DIR",
                        help="cache folder (default: pipeline.cache_dir, $MOCAP_CACHE_DIR or ~/.cache/mocap)")
    parser.add_argument("--no-cache", action="store_true", help="compute every stage, store nothing")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mocap",
        description="Motion-capture pipeline: read BVH, FBX and glTF, map any humanoid onto the 18-bone rig "
                    "(map), re-simulate it in MuJoCo (track) and write BVH, FBX, glTF and USD, with plug-in stages and a "
                    "content-addressed cache.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"mocap {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser("demo", help="run the default pipeline on the built-in walk (no input needed)")
    demo.add_argument("-o", "--out", type=Path, required=True, metavar="OUT", help="output folder")
    _timeout_option(demo)
    _verbose_option(demo)
    _preview_option(demo)
    _common(demo)
    _cache_options(demo)

    run = sub.add_parser("run", help="run the pipeline on files and folders",
                         description="Run the pipeline on files and folders (searched recursively for readable formats). "
                                     "Writes OUT/<clip>/<clip>.<ext>, OUT/<clip>/report.json and report.html, OUT/summary.json "
                                     "and index.html.")
    _batch_options(run)
    _preview_option(run)
    _target_options(run)
    _common(run)
    _cache_options(run)

    retarget = sub.add_parser("retarget", help="the motion of files and folders on your character, mapped, not simulated",
                              description="Import, map and export onto the character of --target (no physics): the rig's motion "
                                          "on the character's skeleton, with its mesh, feet planted at its proportions. Writes the "
                                          "same layout as `run`.")
    _batch_options(retarget)
    _preview_option(retarget)
    _target_options(retarget, required=True)
    _common(retarget)
    _cache_options(retarget)

    farm = sub.add_parser("farm", help="render-farm jobs (Open Job Description, Deadline) and their summary",
                          description="Write a farm job that runs `mocap run --shard I/N` as a task array, or merge "
                                      "the shards' summaries into OUT/summary.json.")
    farm_sub = farm.add_subparsers(dest="farm_command", metavar="KIND", required=True)
    for kind, text in (("openjd", "an Open Job Description job template (JOB_DIR/template.json)"),
                       ("deadline", "Deadline 10 job files for the CommandLine plug-in (JOB_DIR/job_info.job, plugin_info.job)")):
        job = farm_sub.add_parser(kind, help=text, description=f"Write {text}.")
        job.add_argument("inputs", nargs="+", metavar="INPUT", help="files or folders, as the farm's workers see them")
        job.add_argument("-o", "--job-dir", type=Path, required=True, metavar="JOB_DIR", help="where the job files go")
        job.add_argument("--out", type=Path, metavar="DIR", help="where the results go (default JOB_DIR/out)")
        job.add_argument("--tasks", type=int, default=0, metavar="N", help="shards, one task each (default: one per input, at most 64)")
        job.add_argument("-j", "--jobs", type=int, default=1, metavar="N", help="worker processes per task")
        _preview_option(job)
        _common(job)
        _cache_options(job)
    merge = farm_sub.add_parser("merge", help="OUT/summary.json from the shards' summaries")
    merge.add_argument("out", type=Path, metavar="OUT")
    merge.add_argument("--shards", type=int, required=True, metavar="N")

    stage = sub.add_parser("stage", help="run one stage on a file or an intermediate",
                           description="Run one stage. The first stage (import) reads a data file; the others read an "
                                       "intermediate (.mcb) written by a previous `mocap stage`. OUTPUT is an "
                                       "intermediate file (.mcb); files a stage exports go into OUTPUT as a folder.")
    stage.add_argument("name", metavar="NAME", help="stage name (see `mocap plugins`)")
    stage.add_argument("input", type=Path, metavar="INPUT")
    stage.add_argument("-o", "--out", type=Path, required=True, metavar="OUTPUT")
    stage.add_argument("--clip", help="clip to use when the intermediate holds several")
    _common(stage)

    inspect = sub.add_parser("inspect", help="skeleton tree, frames, fps, units and rig mapping of a file or intermediate")
    inspect.add_argument("path", type=Path, metavar="PATH")
    inspect.add_argument("--json", action="store_true", help="machine-readable output")
    inspect.add_argument("--save-mapping", type=Path, metavar="FILE",
                         help="write the detected rig mapping as a preset TOML to edit (stages.map.mapping_file)")
    _common(inspect)

    cache = sub.add_parser("cache", help="cache info, clear, gc")
    cache.add_argument("action", choices=["info", "clear", "gc"])
    cache.add_argument("--max-size", metavar="SIZE", help="gc: trim least-recently-used entries to SIZE (e.g. 500M, 2G)")
    _cache_options(cache)
    _common(cache)

    plugins = sub.add_parser("plugins", help="installed stages and formats")
    plugins.add_argument("--json", action="store_true")
    plugins.add_argument("--debug", action="store_true")
    return parser


def _parse_size(text: str) -> int:
    units = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
    value = text.strip().upper().removesuffix("B")
    suffix = value[-1:] if value[-1:] in units else ""
    try:
        number = float(value[: len(value) - len(suffix)] if suffix else value)
    except ValueError:
        raise UsageError(f"--max-size: expected a size such as 500M or 2G, got {text!r}") from None
    if number < 0:
        raise UsageError(f"--max-size: expected a positive size, got {text!r}")
    return int(number * units[suffix])


def _cache_for(args: argparse.Namespace, settings: Any) -> Any:
    from .cache import Cache, default_cache_dir

    if getattr(args, "no_cache", False):
        return Cache(None)
    if getattr(args, "cache_dir", None):
        return Cache(args.cache_dir)
    if settings is not None and settings.pipeline.cache_dir:
        return Cache(Path(settings.pipeline.cache_dir))
    return Cache(default_cache_dir())


class _PlainConsole:
    """What a log gets instead of rich's console: lines as they are, markup taken out (rich renders
    each line through its layout engine, 1.5 ms a line, which a cached batch's warnings add up)."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream

    def print(self, text: Any = "", markup: bool = True, highlight: bool = False) -> None:
        if not isinstance(text, str):  # a table or another renderable: rich draws it
            from rich.console import Console

            Console(file=self.stream, highlight=False, soft_wrap=True, width=200).print(text)
            return
        if markup and "[" in text:
            from rich.markup import render

            text = render(text).plain
        self.stream.write(text + "\n")
        self.stream.flush()


def _labelled(console: Any, style: str, label: str, text: str) -> None:
    """One line: a coloured label, then ``text`` as it is (never read as markup)."""
    if isinstance(console, _PlainConsole):
        console.print(f"{label} {text}", markup=False)
    else:
        from rich.markup import escape

        console.print(f"[{style}]{label}[/{style}] {escape(text)}", markup=True, highlight=False)


def _console(stderr: bool = False) -> Any:
    stream = sys.stderr if stderr else sys.stdout
    if not stream.isatty():
        return _PlainConsole(stream)
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True)


def _parse_shard(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard: expected I/N such as 2/8, got {text!r}") from None
    if not 1 <= index <= count:
        raise UsageError(f"--shard: expected 1 <= I <= N, got {text!r}")
    return index, count


def _run_inputs(args: argparse.Namespace, inputs: list[Path]) -> int:
    from .batch import run_batch
    from .config import load_settings

    _with_target(args)
    _with_preview(args)
    settings = load_settings(args.config, args.overrides)
    cache = _cache_for(args, settings)
    requested = getattr(args, "jobs", 1)
    if requested < 0:
        raise UsageError(f"-j: expected 0 (one per core) or a positive number of workers, got {requested}")
    if not args.clip_timeout >= 0:
        raise UsageError(f"--clip-timeout: expected 0 (no limit) or a positive number of seconds, got {args.clip_timeout:g}")
    jobs = requested if requested > 0 else (os.cpu_count() or 1)
    shard = _parse_shard(getattr(args, "shard", None))
    if getattr(args, "scheduler", None) and getattr(args, "executor", "local") != "dask":
        raise UsageError("--scheduler: only with --executor dask")
    err = _console(stderr=True)
    out = _console()
    interactive = sys.stdout.isatty()
    progress = None
    task = None
    from .batch import shard_inputs

    total = len(shard_inputs(inputs, shard)[0])
    stage_tasks: dict[str, Any] = {}
    if interactive and total > 1:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                            TextColumn("{task.fields[note]}"), console=out)
        progress.start()
        task = progress.add_task("clips", total=total, note="")
        for name in settings.pipeline.stages:  # a bar per stage: its runs done, computed or from the cache
            stage_tasks[name] = progress.add_task(f"  {name}", total=total, note="")
    from .registry import get_stage

    pipeline_stages = [get_stage(name)() for name in settings.pipeline.stages]
    done_inputs: set[str] = set()
    started = time.perf_counter()
    tally = {"cached": 0, "failed": 0}
    per_stage: dict[str, list[int]] = {name: [0, 0] for name in stage_tasks}  # [computed, cached]
    log_json = open(args.log_json, "w", encoding="utf-8") if getattr(args, "log_json", None) else None  # noqa: SIM115
    finished = 0

    def on_result(result: Any) -> None:
        nonlocal finished
        if result.status != "ok":
            reason = result.reason if result.reason.startswith(f"{result.stage}: ") else f"{result.stage}: {result.reason}"
            _labelled(err, "red", "FAILED", f"{result.input}: {reason}")
            if args.debug and result.traceback:
                err.print(result.traceback, markup=False)
        if args.verbose:
            for line in result.warnings:
                _labelled(err, "yellow", "warning", f"{result.clip}: {line}")
        if log_json is not None:
            log_json.write(json.dumps({"event": "clip", **result.to_json()}) + "\n")
            log_json.flush()
        tally["cached"] += sum(1 for stage in result.stages if stage.cached)
        tally["failed"] += result.status != "ok"
        if progress is not None:
            for stage in result.stages:
                if stage.name in stage_tasks:
                    per_stage[stage.name][int(stage.cached)] += 1
                    progress.update(stage_tasks[stage.name], advance=1, note=f"{per_stage[stage.name][1]} cached")
        if not interactive:  # a log: a line per clip as it finishes (a terminal gets the table at the end)
            out.print(clip_line(result, pipeline_stages), markup=False)
        if result.input not in done_inputs:
            done_inputs.add(result.input)
            finished += 1
            if progress is not None and task is not None:
                rate = 60.0 * finished / max(time.perf_counter() - started, 1e-9)
                progress.update(task, advance=1, note=f"{rate:.0f} files/min, {tally['cached']} stage runs cached, {tally['failed']} failed")
            elif not interactive:  # for farm log parsers
                print(f"PROGRESS: {100 * finished // max(1, total)}%", flush=True)

    try:
        batch = run_batch(inputs, settings, cache, args.out, jobs=jobs, config_files=args.config,
                          overrides=args.overrides, debug=args.debug, on_result=on_result, shard=shard,
                          executor=getattr(args, "executor", "local"), scheduler=getattr(args, "scheduler", None),
                          clip_timeout_s=args.clip_timeout or None)
    finally:
        if progress is not None:
            progress.stop()
        if log_json is not None:
            log_json.close()
    if getattr(args, "log_json", None):
        with open(args.log_json, "a", encoding="utf-8") as handle:
            handle.write(json.dumps({"event": "summary", **batch.summary()}) + "\n")
    _print_summary(out, batch, args.out, shard, as_table=interactive, files=args.verbose)
    return batch.exit_status


def clip_line(result: Any, stages: Sequence[Any] = ()) -> str:
    """One line for a finished clip: its name, status, frames, stages, time, the ``stages``'
    headline figures (:mod:`.reporting`) and how many warnings it had."""
    from .reporting import headline_of

    status = "ok" if result.status == "ok" else f"FAILED at {result.stage}"
    cached = sum(s.cached for s in result.stages)
    parts = [result.clip, status]
    if result.motion.get("frames"):
        parts.append(f"{result.motion['frames']} frames")
    parts += [f"{len(result.stages)} stages ({cached} cached)", f"{result.seconds:.2f} s"]
    parts += headline_of(stages, result.reports)[1]
    if result.warnings:
        parts.append(f"{len(result.warnings)} warning{'s' if len(result.warnings) > 1 else ''}")
    return "  ".join(parts)


def _print_summary(console: Any, batch: Any, out_dir: Path, shard: tuple[int, int] | None = None, *, as_table: bool = True, files: bool = False) -> None:
    """The batch's end: the files written (``files``), a table of the clips on a terminal
    (``as_table``; a log has had a line per clip), and a last line saying where the results are."""
    from .batch import summary_name

    ok = len(batch.clips) - len(batch.failed)
    if files:
        for clip in batch.clips:
            for name in clip.outputs:
                console.print(f"  {out_dir / clip.clip / name}", markup=False)
    if as_table:
        from rich.table import Table

        columns = ("clip", "status", "frames", "fps", "stages", "seconds", "warnings")
        right = {"frames", "fps", "seconds", "warnings"}
        table = Table(title=None, show_edge=False, pad_edge=False)
        for column in columns:
            table.add_column(column, justify="right" if column in right else "left")
        for clip in batch.clips:
            cached = sum(s.cached for s in clip.stages)
            stages = f"{len(clip.stages)} ({cached} cached)" if clip.stages else "-"
            status = "ok" if clip.status == "ok" else f"FAILED at {clip.stage}"
            frames = str(clip.motion.get("frames", "")) if clip.motion else ""
            fps = f"{clip.motion['fps']:.6g}" if clip.motion.get("fps") else ""
            table.add_row(clip.clip, status, frames, fps, stages, f"{clip.seconds:.3f}", str(len(clip.warnings)) if clip.warnings else "")
        console.print(table)
    console.print(f"{ok} of {len(batch.clips)} clips done in {batch.seconds:.2f} s; results in {out_dir}/ ({summary_name(shard)})")


def _cmd_demo(args: argparse.Namespace) -> int:
    walk = resources.files("mocap.configs").joinpath("motions/walk.bvh")
    with resources.as_file(walk) as path:
        return _run_inputs(args, [Path(path)])


def _cmd_run(args: argparse.Namespace) -> int:
    from .batch import collect_inputs

    inputs = collect_inputs(args.inputs)
    if not inputs:
        from .registry import readable_extensions

        raise UsageError(f"no readable files in {', '.join(args.inputs)} (looked for {', '.join(sorted(readable_extensions()))})")
    return _run_inputs(args, inputs)


def _cmd_retarget(args: argparse.Namespace) -> int:
    args.overrides = ['pipeline.stages=["import", "map", "export"]', *args.overrides]
    return _cmd_run(args)


def _load_intermediate(path: Path, clip: str | None) -> dict[str, Any]:
    from .artifacts import Clips, decode_artifacts
    from .bundle import DamagedBundle, read_bundle

    try:
        artifacts = decode_artifacts(read_bundle(path))
    except DamagedBundle as exc:
        raise UsageError(f"{exc}; expected an intermediate written by `mocap stage`") from None
    if "clips" in artifacts and "source" not in artifacts:
        clips: Clips = artifacts.pop("clips")
        if clip is None and len(clips.motions) > 1:
            raise UsageError(f"{path} holds {len(clips.motions)} clips: choose one with --clip. Valid clips: {list(clips.names)}")
        chosen = clips.motions[0] if clip is None else next((m for m in clips.motions if m.name == clip), None)
        if chosen is None:
            raise UsageError(f"Invalid clip {clip!r}. Valid clips: {list(clips.names)}")
        artifacts["source"] = chosen
    return artifacts


def _cmd_stage(args: argparse.Namespace) -> int:
    from .artifacts import FileSet, encode_artifacts
    from .bundle import atomic_write_bytes, write_bundle
    from .cache import file_digest
    from .config import load_settings
    from .registry import get_stage
    from .stage import InputFile, StageContext

    stage_cls = get_stage(args.name)
    settings = load_settings(args.config, [*args.overrides, f'pipeline.stages=["{args.name}"]'])
    config = settings.config_of(args.name)  # the stage is the pipeline here, so it is validated
    stage = stage_cls()
    if not args.input.exists():
        raise UsageError(f"{args.input}: no such file")
    if "file" in stage.consumes:
        available: dict[str, Any] = {"file": InputFile(args.input, file_digest(args.input))}
    else:
        available = _load_intermediate(args.input, args.clip)
    warnings: list[str] = []
    clip = args.clip or (available["source"].name if "source" in available else args.input.stem)
    context = StageContext(clip=clip, input_path=args.input, warn=warnings.append, seed=settings.pipeline.seed)
    names = stage.inputs_for(config, available)
    outputs = dict(stage.run({n: available[n] for n in names}, config, context))
    err = _console(stderr=True)
    for line in warnings:
        err.print(f"warning: {line}", markup=False)
    files = outputs.pop("files", None)
    state = {**{k: v for k, v in available.items() if k != "file"}, **outputs}
    if isinstance(files, FileSet):
        args.out.mkdir(parents=True, exist_ok=True)
        for name, data in files.files.items():
            atomic_write_bytes(args.out / name, data)
        written = sorted(files.files)
        listed = ", ".join(written) if len(written) <= 8 else f"{len(written)} files ({', '.join(n for n in written if '/' not in n)}, ...)"
        print(f"{args.name}: wrote {listed} to {args.out}/")
        return 0
    write_bundle(encode_artifacts(state), args.out)
    print(f"{args.name}: wrote {args.out} ({', '.join(sorted(state))})")
    return 0


def _describe(path: Path) -> tuple[Any, dict[str, Any]]:
    """What ``inspect`` shows of a file, and its first motion."""
    from .formats import BIND_POSE_TAKE
    from .motion import Motion

    if path.suffix.lower() == ".mcb":
        artifacts = _load_intermediate(path, None)
        motions = [v for k, v in artifacts.items() if isinstance(v, Motion)]
        kind = "intermediate"
    else:
        from .config import load_settings
        from .formats import ReadOptions
        from .registry import reader_for

        cfg = load_settings().config_of("import")
        motions = reader_for(path)(path, ReadOptions(units=cfg.units, up_axis=cfg.up_axis, bind_pose=True), lambda _: None)
        kind = motions[0].source.format
    if not motions:
        raise UsageError(f"{path}: holds no motion")
    m = motions[0]
    skel = m.skeleton
    return m, {
        "file": str(path),
        "format": kind,
        "clip": m.name,
        "clips": [x.name for x in motions],
        "animated": m.source.extras.get("take") != BIND_POSE_TAKE,
        "joints": list(skel.names),
        "parents": list(skel.parents),
        "end_sites": [skel.names[p] for p in skel.end_site_parents],
        "frames": m.num_frames,
        "fps": m.fps,
        "frame_time_s": str(m.frame_time_s),
        "duration_s": m.duration_s,
        "units": m.source.units,
        "meters_per_unit": m.source.meters_per_unit,
        "up_axis": m.source.up_axis,
        "rotation_orders": sorted(set(o for o in m.source.rotation_orders if o)),
        "mesh": None if m.mesh is None else {
            "name": m.mesh.name,
            "vertices": m.mesh.num_vertices,
            "polygons": len(m.mesh.face_sizes),
            "materials": list(m.mesh.materials),
            "skin_joints": list(m.mesh.skin_joints),
        },
    }


def _cmd_inspect(args: argparse.Namespace) -> int:
    if not args.path.is_file():
        raise UsageError(f"{args.path}: no such file")
    from .registry import stages

    motion, info = _describe(args.path)
    found = [d for d in (stage().describe(motion, save_to=args.save_mapping) for stage in stages().values()) if d is not None]
    info.update((d.key, d.value) for d in found)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['file']}: {info['format']}, clip {info['clip']!r} ({len(info['clips'])} clip(s))")
    print(f"  {info['frames']} frames at {info['fps']:.6g} fps ({info['duration_s']:.3f} s), units {info['units']} "
          f"({info['meters_per_unit']:g} m), up {info['up_axis'].upper()}, rotation orders {', '.join(info['rotation_orders']) or '-'}")
    if not info["animated"]:
        print("  no animation: its bind pose only, a character to put motion on (--target)")
    children: dict[int, list[int]] = {}
    for i, p in enumerate(info["parents"]):
        children.setdefault(p, []).append(i)

    def show(i: int, depth: int) -> None:
        print("  " + "  " * depth + info["joints"][i])
        for c in children.get(i, []):
            show(c, depth + 1)

    show(0, 0)
    if info["mesh"]:
        mesh = info["mesh"]
        print(f"  mesh {mesh['name']!r}: {mesh['vertices']} vertices, {mesh['polygons']} polygons, skinned to "
              f"{len(mesh['skin_joints'])} joints, materials {', '.join(mesh['materials']) or '-'}")
    for description in found:
        for line in description.lines:
            print(f"  {line}")
    return 0


def _cmd_cache(args: argparse.Namespace) -> int:
    from .config import load_settings

    settings = load_settings(args.config, args.overrides)
    cache = _cache_for(args, settings)
    if not cache.enabled:
        raise UsageError("--no-cache: there is no cache to act on")
    if args.action == "info":
        info = cache.info()
        print(f"cache {info.root}: {info.entries} entries, {info.bytes / (1 << 20):.1f} MiB")
    elif args.action == "clear":
        print(f"cache {cache.root}: removed {cache.clear()} entries")
    else:
        max_bytes = _parse_size(args.max_size) if args.max_size else None
        removed, freed = cache.gc(max_bytes=max_bytes)
        print(f"cache {cache.root}: removed {removed} entries ({freed / (1 << 20):.1f} MiB)")
    return 0


def _cmd_plugins(args: argparse.Namespace) -> int:
    from .registry import formats, stages

    listing: dict[str, Any] = {
        "stages": {n: {"version": c.version, "consumes": list(c.consumes), "produces": list(c.produces), "module": c.__module__}
                   for n, c in stages().items()},
        "formats": {n: {"extensions": list(f.extensions), "read": f.read is not None, "write": f.write is not None,
                        "available": f.available, "missing": f.missing(), "description": f.description}
                    for n, f in formats().items()},
    }
    if args.json:
        print(json.dumps(listing, indent=2))
        return 0
    print("stages:")
    for n, s in listing["stages"].items():
        print(f"  {n:10s} v{s['version']:4s} {', '.join(s['consumes']) or '-'} -> {', '.join(s['produces']) or '-'}  ({s['module']})")
    print("formats:")
    for n, f in listing["formats"].items():
        rw = "+".join(x for x, ok in (("read", f["read"]), ("write", f["write"])) if ok)
        state = "" if f["available"] else f"  (needs {', '.join(f['missing'])})"
        print(f"  {n:10s} {' '.join(f['extensions']):12s} {rw:10s} {f['description']}{state}")
    return 0


def _cmd_farm(args: argparse.Namespace) -> int:
    from .batch import collect_inputs
    from .bundle import atomic_write_bytes
    from .farm import JobPaths, deadline_files, merge_summaries, openjd_bundle, openjd_command

    if args.farm_command == "merge":
        merged = merge_summaries(args.out, args.shards)
        print(f"{merged['succeeded']} of {merged['clips']} clips done over {args.shards} shard(s); {args.out / 'summary.json'}")
        return 0 if not merged["failed"] else 1
    inputs = collect_inputs(args.inputs)
    if not inputs:
        raise UsageError(f"no readable files in {', '.join(args.inputs)}")
    _with_preview(args)
    tasks = args.tasks or min(len(inputs), 64)
    if tasks < 1:
        raise UsageError(f"--tasks: expected a positive number of shards, got {args.tasks}")
    overrides = [a for o in args.overrides for a in ("--set", o)]
    out = args.out or args.job_dir / "out"
    name = f"mocap {inputs[0].stem}" + (f" and {len(inputs) - 1} more" if len(inputs) > 1 else "")
    args.job_dir.mkdir(parents=True, exist_ok=True)
    command = None
    if args.farm_command == "openjd":
        paths = JobPaths(inputs=[Path(p) for p in args.inputs], out=out, configs=args.config,
                         cache_dir=None if args.no_cache else args.cache_dir)
        options = [*overrides, "-j", str(args.jobs), *(["--no-cache"] if args.no_cache else [])]
        files = openjd_bundle(paths, tasks, options, name, args.job_dir)
        command = openjd_command(args.job_dir, files)
    else:
        options = [*(a for c in args.config for a in ("-c", str(Path(c).resolve()))), *overrides, "-j", str(args.jobs)]
        if args.no_cache:
            options.append("--no-cache")
        elif args.cache_dir is not None:
            options += ["--cache-dir", str(args.cache_dir.resolve())]
        files = deadline_files([Path(p) for p in args.inputs], out, tasks, options, name)
    for file_name, text in files.items():
        atomic_write_bytes(args.job_dir / file_name, text.encode("utf-8"), durable=False)
        print(args.job_dir / file_name)
    if command is not None:
        print(f"run it here with: {shlex.join(command)}")
    return 0


_COMMANDS = {"demo": _cmd_demo, "run": _cmd_run, "retarget": _cmd_retarget, "farm": _cmd_farm, "stage": _cmd_stage, "inspect": _cmd_inspect, "cache": _cmd_cache, "plugins": _cmd_plugins}


#: A closed output pipe (``mocap inspect F | head``): quiet, with the status of a program that
#: SIGPIPE ended (128 + 13).
EXIT_BROKEN_PIPE = 141
#: An unexpected exception: a bug.
EXIT_INTERNAL = 4


def main(argv: Sequence[str] | None = None) -> int:
    keep_freed_memory()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args.command in ("inspect", "stage"):
        return _isolated(args)
    return _dispatch(args)


def _dispatch(args: argparse.Namespace) -> int:
    """Run the command; every error becomes one line on stderr and an exit status."""
    try:
        return _COMMANDS[args.command](args)
    except MocapError as exc:
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"mocap: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("mocap: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:  # a bug: one line unless --debug
        if getattr(args, "debug", False):
            traceback.print_exc()
        else:
            print(f"mocap: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _isolated(args: argparse.Namespace) -> int:
    """A command that reads a data file (``inspect``, ``stage``), run in a child process: a reader
    that dies in native code is one line and exit status 1, as it is for a clip of a batch."""
    from .batch import reader_crash_reason
    from .isolation import run_child

    status = {"code": EXIT_INTERNAL}

    def work(send: Any) -> None:
        code = _dispatch(args)
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            _quiet_stdout()
            code = EXIT_BROKEN_PIPE
        send({"kind": "exit", "status": code})

    def on_message(child: Any, message: dict[str, Any]) -> None:
        if message.get("kind") == "exit":
            status["code"] = int(message["status"])

    try:
        child = run_child(work, on_message=on_message)
    except KeyboardInterrupt:
        print("mocap: interrupted", file=sys.stderr)
        return 130
    if child.death is None:
        return status["code"]
    path = args.path if args.command == "inspect" else args.input
    stage = "import" if args.command == "inspect" else args.name
    print(f"mocap: error: {path}: {stage}: {reader_crash_reason(path, stage, child.death)}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
