"""The default pipeline on every humanoid clip of the corpus, judged from the files it writes.

Every readable clip of ../shared/data that the map stage maps (the refused ones are listed with
their reason) goes through ``mocap run`` with the default pipeline (import, map, track, export;
BVH in meters, +Y up) in one batch. Each written BVH is then read back and put through forward
kinematics, and compared frame by frame with the mapped reference (the map stage's rig motion,
made again here with the same defaults):

- success: the clip finished, no fall was reported, the body was not thrown (its hip never more
  than 0.25 m above the reference's highest) and the mean joint error stayed under 0.5 m on every
  frame (PHC's definition);
- G-MPJPE: mean global joint error over the 18 joints and the frames; MPJPE: root-relative;
- assist: the root assist's force as a fraction of body weight, mean and peak (report.json);
- stance ankle speed, tracked / reference: the mean horizontal speed of each ankle over the frames
  the reference's ankle is planted (``mocap.pipeline.contact``), the same measure on both;
- penetration: the deepest sole contact (report.json); real-time factor of the track stage;
- reference needs: the least force at the pelvis, as a fraction of body weight on the mean, that
  lets a body with the rig's masses on its soles move exactly as the reference does (its
  zero-moment point outside its soles: report.json's ``reference_balance``); an assist that
  follows the reference exactly gives at least that.

Ends with the distribution (how many succeed, the median and the worst) and a last line
``success=<n>/<m> gmpjpe_median_mm=<x> assist_mean_median=<x> stance_speed_ratio_median=<x> thrown=<n>``.

Usage: python benchmarks/track_corpus.py [--only SUBSTRING] [-j N] [--set KEY=VALUE ...]
(``--set`` goes to ``mocap run``: ``--set stages.track.root_assist=0`` for the pure controller).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mocap.converters.bvh import read_bvh
from mocap.pipeline import StageContext
from mocap.pipeline.contact import planted
from mocap.pipeline.errors import MocapError
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.motion import Motion
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
READABLE = (".bvh", ".fbx", ".glb", ".gltf")
THROWN_M = 0.25  # hip above the reference's highest
SUCCESS_ERROR_M = 0.5


def humanoid_clips(only: str) -> tuple[dict[tuple[str, str], Motion], list[str]]:
    """The mapped reference of every clip that maps, by (input path, take); and the refusals."""
    stage = MapStage()
    mapped: dict[tuple[str, str], Motion] = {}
    refused = []
    for path in sorted(p for p in DATA.rglob("*") if p.suffix.lower() in READABLE and only in p.name):
        try:
            clips = reader_for(path)(path, ReadOptions(), lambda _: None)
        except MocapError as exc:
            refused.append(f"{path.name}: unreadable: {exc}")
            continue
        for clip in clips:
            try:
                out = stage.run({"source": clip}, MapConfig(), StageContext(clip=clip.name, input_path=path, warn=lambda _: None))
            except MocapError as exc:
                refused.append(f"{clip.name}: {' '.join(str(exc).split())[:100]}")
                continue
            mapped[(str(path), clip.name)] = out["rig"]
    return mapped, refused


def stance_speed(points: np.ndarray, frame_time_s: float, stance: np.ndarray) -> float:
    """Mean horizontal speed (m/s) of ``points`` ``(F, 3)`` over the frames in ``stance``."""
    speed = np.zeros(len(points))
    speed[1:] = np.linalg.norm(np.diff(points[:, [0, 2]], axis=0), axis=1) / frame_time_s
    return float(speed[stance].mean()) if stance.any() else float("nan")


def judge(reference: Motion, written: Path, report: dict[str, Any]) -> dict[str, Any]:
    (tracked,) = read_bvh(written)
    ref, _ = forward_kinematics(reference)
    sim, _ = forward_kinematics(tracked)
    frames = min(len(ref), len(sim))
    ref, sim = ref[:frames], sim[:frames]
    error = np.linalg.norm(sim - ref, axis=-1).mean(axis=1)  # (F,) mean over joints
    relative = np.linalg.norm((sim - sim[:, :1]) - (ref - ref[:, :1]), axis=-1).mean()
    thrown = float(sim[:, 0, 1].max() - ref[:, 0, 1].max())
    names = reference.skeleton.names
    dt = float(reference.frame_time_s)
    ratios = []
    for foot in ("left_foot", "right_foot"):
        j = names.index(foot)
        stance = planted(ref[:, j], dt)
        ratios.append(stance_speed(sim[:, j], dt, stance) / max(stance_speed(ref[:, j], dt, stance), 1e-3))
    tracking = report.get("tracking") or {}
    assist = tracking.get("root_assist") or {}
    fall = tracking.get("fall")
    return {
        "gmpjpe": float(error.mean()),
        "worst_frame": float(error.max()),
        "mpjpe": float(relative),
        "thrown": thrown > THROWN_M,
        "rise": thrown,
        "fall": fall["t"] if fall else None,
        "success": fall is None and thrown <= THROWN_M and float(error.max()) < SUCCESS_ERROR_M,
        "assist_mean": assist.get("mean_fraction_of_weight"),
        "assist_peak": assist.get("peak_fraction_of_weight"),
        "stance_ratio": float(np.nanmean(ratios)),
        "penetration_mm": 1000.0 * tracking.get("max_penetration_m", float("nan")),
        "rtf": tracking.get("realtime_factor"),
        "needs": (tracking.get("reference_balance") or {}).get("implied_force_mean_fraction_of_weight"),
    }


def _mocap() -> str:
    """The ``mocap`` command of this interpreter's environment."""
    beside = Path(sys.executable).with_name("mocap")
    return str(beside) if beside.exists() else "mocap"


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", default="", help="only files whose name contains this")
    parser.add_argument("-j", "--jobs", type=int, default=2)
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args()
    mapped, refused = humanoid_clips(args.only)
    for line in refused:
        print(f"not humanoid or unreadable: {line}")
    inputs = sorted({path for path, _ in mapped})
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "out"
        command = [_mocap(), "run", *inputs, "-o", str(out), "--no-cache", "-j", str(args.jobs),
                   "--set", 'stages.export.formats=["bvh"]', "--set", 'stages.export.units="m"', "--set", 'stages.export.up_axis="y"',
                   "--set", 'stages.export.skeleton="rig"']
        for override in args.overrides:
            command += ["--set", override]
        subprocess.run(command, check=False, stdout=subprocess.DEVNULL)
        summary = json.loads((out / "summary.json").read_text())
        rows = []
        for result in summary["results"]:
            clip_key = (result["input"], result["take"])
            if clip_key not in mapped:
                continue
            name = result["clip"]
            if result["status"] != "ok":
                print(f"{name[:40]:40s} FAILED   {result.get('stage')}: {str(result.get('reason'))[:100]}")
                rows.append({"clip": name, "success": False, "thrown": "thrown" in str(result.get("reason"))})
                continue
            report = json.loads((out / name / "report.json").read_text())
            row = {"clip": name, **judge(mapped[clip_key], out / name / f"{name}.bvh", report)}
            rows.append(row)
            fell = "" if row["fall"] is None else f"  fell at {row['fall']:.2f} s"
            print(f"{name[:40]:40s} {'ok  ' if row['success'] else 'FAIL'} G-MPJPE {1000 * row['gmpjpe']:6.1f} mm (worst frame {1000 * row['worst_frame']:6.0f})"
                  f"  MPJPE {1000 * row['mpjpe']:5.1f} mm  assist mean {_fmt(row['assist_mean'], '.2f')} peak {_fmt(row['assist_peak'], '.2f')}"
                  f"  stance speed x{row['stance_ratio']:.2f}  penetration {row['penetration_mm']:4.1f} mm  reference needs {_fmt(row['needs'], '.2f')}"
                  f"  rt {_fmt(row['rtf'], '5.1f')}x"
                  f"{'  THROWN' if row['thrown'] else ''}{fell}")
    judged = [r for r in rows if "gmpjpe" in r]
    ok = [r for r in judged if r["success"]]
    thrown = sum(1 for r in rows if r["thrown"])
    if not rows:
        return
    print(f"{len(ok)}/{len(rows)} succeed; thrown: {thrown}")

    def spread(key: str, among: list[dict[str, Any]], scale: float = 1.0) -> tuple[float, float]:
        values = [scale * r[key] for r in among if r.get(key) is not None and r[key] == r[key]]
        return (statistics.median(values), max(values)) if values else (float("nan"), float("nan"))

    for key, label, scale, among in (("gmpjpe", "G-MPJPE mm (successes)", 1000.0, ok), ("mpjpe", "MPJPE mm (successes)", 1000.0, ok),
                                     ("assist_mean", "assist mean x weight", 1.0, judged), ("assist_peak", "assist peak x weight", 1.0, judged),
                                     ("needs", "reference's least force x weight", 1.0, judged),
                                     ("stance_ratio", "stance ankle speed tracked/reference", 1.0, judged),
                                     ("penetration_mm", "penetration mm", 1.0, judged), ("rtf", "real-time factor", 1.0, judged)):
        median, worst = spread(key, among, scale)
        print(f"  {label:40s} median {median:8.3f}  worst {worst:8.3f}" if key != "rtf" else f"  {label:40s} median {median:8.1f}")
    print(f"success={len(ok)}/{len(rows)} gmpjpe_median_mm={spread('gmpjpe', ok, 1000.0)[0]:.1f} "
          f"assist_mean_median={spread('assist_mean', judged)[0]:.3f} stance_speed_ratio_median={spread('stance_ratio', judged)[0]:.2f} thrown={thrown}")


if __name__ == "__main__":
    main()
