"""Run fuzz cases through the real pipeline (``import`` then ``map``, as ``mocap run`` runs them) in
child processes, and tell how each one ended.

Each child takes a share of the cases and runs them one after another; a case that kills its
child (a crash in native code) or runs past the time limit is recorded as such and the child's
other cases go on in a new child. A child may use at most :data:`MEMORY_LIMIT` bytes of address
space, so a reader that believes a huge count and allocates for it fails as the case it is
(``ran out of memory``) instead of swapping the machine.
"""

from __future__ import annotations

import resource
import shutil
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap.pipeline.cache import Cache
from mocap.pipeline.config import load_settings
from mocap.pipeline.isolation import ChildPool
from mocap.pipeline.runner import run_input

from .mutations import Case, CaseRef, case

__all__ = ["Outcome", "Report", "run_cases", "MEMORY_LIMIT"]

MEMORY_LIMIT = 8 << 30
PIPELINE = 'pipeline.stages=["import","map"]'


@dataclass(frozen=True)
class Outcome:
    """How one case ended: ``kind`` is ``mapped``, ``refused`` (one-line reasons, as wanted) or a
    problem: ``traceback`` (an internal error), ``long-reason``, ``unnamed-file``, ``crash``,
    ``hang``, ``python-warning`` (numpy or Python printed a warning on the console)."""

    case: str
    kind: str
    detail: str = ""


@dataclass
class Report:
    outcomes: list[Outcome] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def problems(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.kind not in ("mapped", "refused")]

    def counts(self) -> Counter[str]:
        return Counter(o.kind for o in self.outcomes)


def _judge(case: Case, path: Path, results: list[dict[str, Any]]) -> Outcome:
    for result in results:
        if result["status"] == "ok":
            continue
        reason = str(result.get("reason") or "")
        if result.get("kind") != "input":
            return Outcome(case.name, "traceback" if result.get("kind") == "internal" else str(result.get("kind")), f"{result['stage']}: {reason}")
        if "\n" in reason or len(reason) > 400:
            return Outcome(case.name, "long-reason", reason[:400])
        if result["stage"] == "import" and path.name not in reason:
            return Outcome(case.name, "unnamed-file", reason)
    if any(r["status"] != "ok" for r in results):
        return Outcome(case.name, "refused", next(str(r["reason"]) for r in results if r["status"] != "ok"))
    return Outcome(case.name, "mapped")


def _work(cases: list[CaseRef], indices: list[int], root: Path):  # type: ignore[no-untyped-def]
    def work(send):  # type: ignore[no-untyped-def]
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
        settings = load_settings([], [PIPELINE])
        cache = Cache(None)
        for index in indices:
            made = case(cases[index])
            folder = root / f"case{index:05d}"
            folder.mkdir(parents=True, exist_ok=True)
            for companion in made.companions:
                shutil.copyfile(companion, folder / companion.name)
            path = folder / f"take{made.suffix}"
            path.write_bytes(made.data)
            send({"start": index, "name": made.name})
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                results = [r.to_json() for r in run_input(path, settings, cache, folder / "out", "take")]
            outcome = _judge(made, path, results)
            if caught and outcome.kind in ("mapped", "refused"):  # a warning printed on the console is not one line of ours
                first = caught[0]
                outcome = Outcome(made.name, "python-warning", f"{Path(first.filename).name}:{first.lineno}: {first.category.__name__}: {first.message}")
            send({"done": index, "name": made.name, "kind": outcome.kind, "detail": outcome.detail})
            shutil.rmtree(folder, ignore_errors=True)

    return work


def run_cases(cases: list[CaseRef], root: Path, *, workers: int = 2, timeout_s: float = 60.0) -> Report:
    """Every case through import and map; the outcome of each (see :class:`Outcome`)."""
    started = time.perf_counter()
    outcomes: dict[int, Outcome] = {}
    pending = list(range(len(cases)))
    shares = [pending[k::workers] for k in range(workers)]
    pool = ChildPool(workers)
    running: dict[int, dict[str, Any]] = {}

    def start(indices: list[int]) -> None:
        if indices:
            child = pool.start(_work(cases, indices, root), timeout_s=timeout_s, tag={"left": list(indices), "current": None, "name": ""})
            running[id(child)] = child.tag

    for share in shares:
        start(share)
    while pool.running:
        for child, message in pool.events():
            state = child.tag
            if message is None:
                current = state["current"]
                if current is not None and current not in outcomes:
                    death = child.death
                    kind = "hang" if death is not None and death.timed_out else "crash"
                    outcomes[current] = Outcome(state["name"], kind, death.describe() if death else "the child stopped")
                start([i for i in state["left"] if i not in outcomes and i != current])
            elif "start" in message:
                state["current"], state["name"] = message["start"], message["name"]
                child.restart_clock()
            elif "done" in message:
                index = message["done"]
                outcomes[index] = Outcome(message["name"], message["kind"], message["detail"])
                state["left"].remove(index)
                state["current"] = None
            elif message.get("kind") == "error":
                current = state["current"]
                if current is not None:
                    outcomes[current] = Outcome(state["name"], "traceback", message["error"])
    return Report([outcomes[i] for i in sorted(outcomes)], time.perf_counter() - started)
