"""Render-farm jobs: an Open Job Description template, or Deadline 10 job files, that run
``mocap run --shard I/N`` as a task array, and the merge of the shards' summaries.

The job runs this machine's Python (``sys.executable -m mocap.pipeline.cli``), so the farm's
workers must have mocap installed there. In the OpenJD job every path is a PATH job parameter
(the inputs as given, the output folder, the cache and config files), which farms map between
machines. OpenJD accepts a PATH parameter's default only relative to the template's folder and
inside it, so a path there (``-o job --out job/out``) is a default and the job runs as it stands;
any other path has no default and is given when the job runs, as ``-p NAME=VALUE``. The values the
user gave are written beside the template in ``parameter_values.json``, as Deadline Cloud job
bundles have them; :func:`openjd_command` is the exact ``openjd run`` command for the bundle.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .batch import index_name, summary_name
from .bundle import atomic_write_bytes
from .errors import UsageError
from .registry import stages as registered_stages
from .report_html import index_page
from .reporting import columns_of
from .runner import readable_json

__all__ = ["JobPaths", "openjd_bundle", "openjd_command", "deadline_files", "merge_summaries"]


@dataclass(frozen=True, kw_only=True)
class JobPaths:
    """The paths a job reads and writes, as the user gave them.

    Attributes:
        inputs: files and folders of takes.
        out: where the results go.
        configs: ``-c`` config files.
        cache_dir: ``--cache-dir``, if one was given.
    """

    inputs: Sequence[Path]
    out: Path
    configs: Sequence[Path] = ()
    cache_dir: Path | None = None


def _run_arguments(inputs: Sequence[str], out: str, shard: str, options: Sequence[str]) -> list[str]:
    return ["-m", "mocap.pipeline.cli", "run", *inputs, "-o", out, "--shard", shard, *options]


def _inside(path: Path, folder: Path) -> str | None:
    """``path`` relative to ``folder`` when it lies inside it, else ``None``."""
    relative = os.path.relpath(path.resolve(), folder.resolve())
    return None if relative == ".." or relative.startswith(".." + os.sep) or os.path.isabs(relative) else relative


def _path_parameter(name: str, path: Path, job_dir: Path, *, kind: str, flow: str, description: str) -> dict[str, Any]:
    parameter = {"name": name, "type": "PATH", "objectType": kind, "dataFlow": flow, "description": description}
    default = _inside(path, job_dir)
    if default is not None:
        parameter["default"] = default
    return parameter


def openjd_bundle(paths: JobPaths, tasks: int, options: Sequence[str], name: str, job_dir: Path) -> dict[str, str]:
    """A job bundle: ``template.json`` (an OpenJD ``jobtemplate-2023-09``: step ``Process``, one task
    per shard, then ``Summary``) and ``parameter_values.json`` (every parameter's value)."""
    parameters: list[dict[str, Any]] = []
    values: dict[str, str] = {}
    run_options: list[str] = []

    def add(name: str, path: Path, **kind: str) -> str:
        parameters.append(_path_parameter(name, path, job_dir, **kind))
        values[name] = str(path.resolve())
        return f"{{{{Param.{name}}}}}"

    inputs = [add(f"Input{k}", p, kind="DIRECTORY" if p.is_dir() else "FILE", flow="IN", description=f"input {k}: a take or a folder of takes")
              for k, p in enumerate(paths.inputs, 1)]
    out = add("OutDir", paths.out, kind="DIRECTORY", flow="OUT", description="where the clips' outputs, reports and the summary go")
    for k, config in enumerate(paths.configs, 1):
        run_options += ["-c", add(f"Config{k}", config, kind="FILE", flow="IN", description=f"config file {k}")]
    if paths.cache_dir is not None:
        run_options += ["--cache-dir", add("CacheDir", paths.cache_dir, kind="DIRECTORY", flow="INOUT", description="the shared stage cache")]
    parameters.append({"name": "Python", "type": "STRING", "default": sys.executable, "description": "the Python that has mocap installed"})
    values["Python"] = sys.executable
    template = {
        "specificationVersion": "jobtemplate-2023-09",
        "name": name,
        "description": f"mocap run on {len(paths.inputs)} input(s) in {tasks} shard(s)",
        "parameterDefinitions": parameters,
        "steps": [
            {
                "name": "Process",
                "parameterSpace": {"taskParameterDefinitions": [{"name": "Shard", "type": "INT", "range": f"1-{tasks}"}]},
                "script": {"actions": {"onRun": {
                    "command": "{{Param.Python}}",
                    "args": _run_arguments(inputs, out, f"{{{{Task.Param.Shard}}}}/{tasks}", [*run_options, *options]),
                }}},
            },
            {
                "name": "Summary",
                "dependencies": [{"dependsOn": "Process"}],
                "script": {"actions": {"onRun": {
                    "command": "{{Param.Python}}",
                    "args": ["-m", "mocap.pipeline.cli", "farm", "merge", out, "--shards", str(tasks)],
                }}},
            },
        ],
    }
    parameter_values = {"parameterValues": [{"name": k, "value": v} for k, v in values.items()]}
    return {"template.json": json.dumps(template, indent=2) + "\n", "parameter_values.json": json.dumps(parameter_values, indent=2) + "\n"}


def openjd_command(job_dir: Path, files: dict[str, str]) -> list[str]:
    """``openjd run`` of the whole bundle, with ``-p NAME=VALUE`` for each parameter that has no
    default (OpenJD requires those)."""
    template = json.loads(files["template.json"])
    values = {v["name"]: v["value"] for v in json.loads(files["parameter_values.json"])["parameterValues"]}
    command = ["openjd", "run", str(job_dir / "template.json"), "--step", "Summary", "--run-dependencies"]
    for parameter in template["parameterDefinitions"]:
        if "default" not in parameter:
            command += ["-p", f"{parameter['name']}={values[parameter['name']]}"]
    return command


def deadline_files(inputs: Sequence[Path], out: Path, tasks: int, options: Sequence[str], name: str) -> dict[str, str]:
    """Deadline 10 ``job_info.job`` and ``plugin_info.job`` for its CommandLine plug-in: one frame
    per shard (the frame number is the shard), the arguments quoted for POSIX shells."""
    arguments = _run_arguments([str(p.resolve()) for p in inputs], str(out.resolve()), f"<STARTFRAME>/{tasks}", options)
    quoted = shlex.join(arguments)  # POSIX quoting (Linux workers)
    job = "\n".join([
        "Plugin=CommandLine",
        f"Name={name}",
        f"Frames=1-{tasks}",
        "ChunkSize=1",
        f"OutputDirectory0={out.resolve()}",
        "",
    ])
    plugin = "\n".join([f"Executable={sys.executable}", f"Arguments={quoted}", "Shell=default", "ShellExecute=False", ""])
    return {"job_info.job": job, "plugin_info.job": plugin}


def merge_summaries(out: Path, shards: int) -> dict[str, Any]:
    """OUT/summary.json (and index.html) from OUT/summary-shard-I-of-N.json, I = 1..N; every shard
    must be there."""
    parts = []
    for index in range(1, shards + 1):
        path = out / summary_name((index, shards))
        if not path.is_file():
            raise UsageError(f"{path}: missing; shard {index} of {shards} has not finished")
        parts.append(json.loads(path.read_text(encoding="utf-8")))
    merged: dict[str, Any] = {"mocap_version": parts[0]["mocap_version"], "shards": shards}
    for key in ("inputs", "clips", "succeeded", "failed", "seconds"):
        merged[key] = round(sum(p[key] for p in parts), 6) if key == "seconds" else sum(p[key] for p in parts)
    merged["stage_runs"] = {k: sum(p["stage_runs"][k] for p in parts) for k in ("cached", "computed")}
    merged["failures"] = [f for p in parts for f in p["failures"]]
    merged["results"] = sorted((r for p in parts for r in p["results"]), key=lambda r: r["clip"])
    atomic_write_bytes(out / summary_name(None), readable_json(merged).encode("utf-8"), durable=False)
    stages = [stage() for stage in registered_stages().values()]  # the shards ran some of them: their columns with values are shown
    atomic_write_bytes(out / index_name(None), index_page(merged, columns_of(stages)).encode("utf-8"), durable=False)
    return merged
