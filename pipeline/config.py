"""Pipeline configuration: ``configs/default.toml``, layered with user files and ``--set`` overrides.

Layering: the packaged default, then each ``-c FILE`` in order (a file states only what it changes;
tables merge key by key, any other value replaces), then every ``--set dotted.key=value`` (TOML value
syntax; a bare word is taken as a string). The result is validated in full: unknown tables or keys
are errors that list the valid ones, and each ``[stages.NAME]`` table is checked against that
stage's typed config. Nothing in a config is executed.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .assets import digests
from .errors import ConfigError
from .registry import get_stage
from .schema import build_config, canonical

__all__ = ["PipelineConfig", "Settings", "load_settings", "default_config_text", "parse_override"]


@dataclass(frozen=True, kw_only=True)
class PipelineConfig:
    """The ``[pipeline]`` table.

    Attributes:
        stages: stage names in order; the first reads the input file.
        cache_dir: cache folder ('' = ``$MOCAP_CACHE_DIR`` or ``~/.cache/mocap``).
        seed: seed of every stage's random generator.
    """

    stages: tuple[str, ...] = ("import", "export")
    cache_dir: str = ""
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.stages:
            raise ConfigError("pipeline.stages: expected at least one stage, got an empty list")
        if len(set(self.stages)) != len(self.stages):
            raise ConfigError(f"pipeline.stages: a stage is listed twice in {list(self.stages)}")


@dataclass(frozen=True)
class Settings:
    """A validated configuration: the pipeline table and each listed stage's config."""

    pipeline: PipelineConfig
    stage_configs: Mapping[str, Any]
    raw: Mapping[str, Any]

    def config_of(self, stage: str) -> Any:
        return self.stage_configs[stage]

    def canonical_config(self, stage: str) -> Any:
        return canonical(self.stage_configs[stage])


def default_config_text() -> str:
    return resources.files("mocap.configs").joinpath("default.toml").read_text(encoding="utf-8")


def _load_toml(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: invalid TOML: {exc}") from None


def _merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)
    return base


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"stages.track.kp_scale=1.5"`` -> (["stages", "track", "kp_scale"], 1.5)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected dotted.key=value")
    key, _, value = text.partition("=")
    parts = [p.strip() for p in key.strip().split(".")]
    if not all(parts):
        raise ConfigError(f"--set {text!r}: expected dotted.key=value, got an empty key part")
    value = value.strip()
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        if value and all(c.isalnum() or c in "_-./:" for c in value):
            parsed = value  # a bare word: a string
        else:
            raise ConfigError(f"--set {text!r}: {value!r} is not a TOML value (quote strings: key=\"text\")") from None
    return parts, parsed


def _apply_override(tree: dict[str, Any], parts: list[str], value: Any, text: str) -> None:
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {text!r}: {'.'.join(parts[:-1])} is not a table")
        node = child
    node[parts[-1]] = value


def load_settings(config_files: Sequence[Path] = (), overrides: Sequence[str] = ()) -> Settings:
    """Layer the default config, ``config_files`` and ``overrides``, then validate everything."""
    tree = _load_toml(default_config_text(), "configs/default.toml")
    for path in config_files:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read config ({exc.strerror or exc})") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{path}: config is not UTF-8 text") from None
        _merge(tree, _load_toml(text, str(path)))
    for text in overrides:
        parts, value = parse_override(text)
        _apply_override(tree, parts, value, text)
    return validate(tree)


def _order_problem(stages: Sequence[str], configs: Mapping[str, Any]) -> tuple[str, str, str] | None:
    """The first (consumer, artifact, later producer) where a stage reads an artifact that only a
    later stage makes, or a ConfigError for a stage that nothing before it can feed."""
    available = {"file"}
    classes = [get_stage(name) for name in stages]
    for index, (name, cls) in enumerate(zip(stages, classes)):
        for artifact in cls.consumes:
            if artifact in available:
                continue
            later = [other for other, c in zip(stages[index + 1 :], classes[index + 1 :]) if artifact in c.produces]
            if later:
                return name, artifact, later[0]
        if cls.consumes and not cls().inputs_for(configs[name], dict.fromkeys(available)):
            raise ConfigError(f"pipeline.stages: stage {name!r} reads one of {list(cls.consumes)}, which no stage before it "
                              f"produces (they give {sorted(available - {'file'})}); stages: {list(stages)}")
        available |= set(cls.produces)
        if "clips" in cls.produces:  # the runner splits the import stage's clips into one source each
            available = (available - {"clips", "file"}) | {"source"}
    return None


def check_order(stages: Sequence[str], configs: Mapping[str, Any]) -> None:
    """A ConfigError when a stage reads an artifact that only a later stage produces (its work would
    be lost, or done on the wrong input), naming both stages and an order that works."""
    problem = _order_problem(stages, configs)
    if problem is None:
        return
    consumer, artifact, producer = problem
    order = [s for s in stages if s != producer]
    order.insert(order.index(consumer), producer)
    hint = f"put {producer!r} before {consumer!r}: {order}"
    try:
        if _order_problem(order, configs) is not None:
            hint = f"put {producer!r} before {consumer!r}"
    except ConfigError:
        hint = f"put {producer!r} before {consumer!r}"
    raise ConfigError(f"pipeline.stages: {consumer!r} reads {artifact!r}, which {producer!r} produces, but {producer!r} "
                      f"comes after it in {list(stages)}; {hint}")


def validate(tree: Mapping[str, Any]) -> Settings:
    unknown = sorted(set(tree) - {"pipeline", "stages"})
    if unknown:
        raise ConfigError(f"config: unknown table {', '.join(repr(k) for k in unknown)}. Valid tables: ['pipeline', 'stages']")
    pipeline = build_config(PipelineConfig, tree.get("pipeline", {}), "pipeline")
    stage_tables = tree.get("stages", {})
    if not isinstance(stage_tables, Mapping):
        raise ConfigError(f"stages: expected a table of stage tables, got {stage_tables!r}")
    configs: dict[str, Any] = {}
    for name in pipeline.stages:
        try:
            cls = get_stage(name)
        except Exception as exc:
            raise ConfigError(f"pipeline.stages: {exc}") from None
        configs[name] = build_config(cls.Config, stage_tables.get(name, {}), f"stages.{name}")
    check_order(pipeline.stages, configs)
    for name in pipeline.stages:  # every file a setting names must be there and readable
        digests(get_stage(name)().assets(configs[name]).items())
    for name, table in stage_tables.items():
        if name in configs:
            continue
        # Settings for a stage that is installed but not in this pipeline are checked and kept aside.
        try:
            cls = get_stage(name)
        except Exception as exc:
            raise ConfigError(f"stages.{name}: {exc}") from None
        build_config(cls.Config, table, f"stages.{name}")
    return Settings(pipeline=pipeline, stage_configs=configs, raw=copy.deepcopy(dict(tree)))
