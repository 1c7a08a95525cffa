"""A sweep grid file: its schema and its expansion into named cells.

A grid is a base scenario, named axes whose values are config overrides (deep-merged
dicts, in axis order), a ``seed`` axis, rules that patch the cells they match, and real
logs with their configs. ``expand`` turns it into :class:`CellSpec` s, the product of the
axes then the logs, each named by its labels (``go1-trot-0.2-seed0``). Paths in the file
are relative to it; ``{data}`` in a log path is the shared data folder. ``extends: OTHER.yaml``
deep-merges the file over another grid (lists replaced whole), whose own paths stay relative
to that grid. See docs/sweep.md.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, ValidationError, field_validator

from fgquad.config import deep_merge, include_robot_file
from fgquad.config_base import ConfigModel
from fgquad.errors import ConfigError

SEED_AXIS = "seed"
_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+]*$")


class GridError(ConfigError):
    """A grid file that cannot be read or expanded (unknown key, clashing names, bad rule)."""


class RuleConfig(ConfigModel):
    """``set`` deep-merged into every cell whose labels match ``when`` (a label or a list of labels per axis)."""

    when: dict[str, str | list[str]]
    set: dict[str, Any]


class LogCellConfig(ConfigModel):
    """A real log scored as one cell: its config (a scenario or log YAML) and optional overrides."""

    name: str
    log: str
    config: str | None = None
    overrides: dict[str, Any] = Field(default_factory=dict)
    labels: dict[str, str] = Field(default_factory=dict)  # its entries in the table's axis columns (robot: go1)


class DurationConfig(ConfigModel):
    """How a simulated cell's ``sim.duration_s`` is found when the cell does not set it."""

    auto: bool = True
    tail_s: float = Field(2.0, ge=0.0)  # standing still after the last steps [s]


class GridConfig(ConfigModel):
    """The grid file (docs/sweep.md); its ``extends`` key is read, and merged, before this model."""

    base: str | None = None  # scenario YAML under every simulated cell; None: the code defaults
    estimators: list[str] = Field(default_factory=lambda: ["ekf", "graph"])
    overrides: dict[str, Any] = Field(default_factory=dict)  # under every cell, before the axes
    axes: dict[str, dict[str, dict[str, Any]]] = Field(default_factory=dict)
    seed: list[int] = Field(default_factory=list)  # empty: the scenario's own seed
    rules: list[RuleConfig] = Field(default_factory=list)
    logs: list[LogCellConfig] = Field(default_factory=list)
    duration: DurationConfig = Field(default_factory=DurationConfig)
    keep_logs: bool = False

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: dict[str, dict[str, dict[str, Any]]]) -> dict[str, dict[str, dict[str, Any]]]:
        for axis, values in axes.items():
            if axis == SEED_AXIS:
                raise ValueError("the seed axis is the top-level 'seed: [0, 1, ...]'")
            if not values:
                raise ValueError(f"axis '{axis}' has no values")
            for label in values:
                if not _LABEL.match(label):
                    raise ValueError(f"axis '{axis}': label '{label}' (letters, digits, '.', '_', '+' only)")
        return axes


@dataclass(frozen=True)
class CellSpec:
    """One cell: where its config comes from and what it overrides; picklable, no config built yet.

    Attributes:
        name: unique, folder-safe (``go1-trot-0.2-seed0``, or a log's name).
        labels: axis -> label (``seed`` included); a log cell's own, if any.
        scenario: the YAML under the overrides (absolute from ``load_grid``), or None for the code defaults.
        overrides: nested dict deep-merged over it, ``robot_file`` already read into ``robot``.
        log: a real log to score (absolute from ``load_grid``); None: simulate.
        auto_duration: find ``sim.duration_s`` from the path (the cell does not set it).
    """

    name: str
    labels: dict[str, str] = field(default_factory=dict)
    scenario: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    log: str | None = None
    auto_duration: bool = False


@dataclass(frozen=True)
class Grid:
    """A loaded grid: its settings, the axis names (table columns) and the cells."""

    path: Path
    config: GridConfig
    axis_names: list[str]
    cells: list[CellSpec]


def load_grid(path: str | Path) -> Grid:
    """Read and expand a grid file, merged over the grids it ``extends``.

    Raises:
        GridError: unreadable file, unknown key, clashing cell names, a rule naming an unknown axis,
            an ``extends`` cycle or a base grid that cannot be read (each naming the file).
    """
    path = Path(path)
    config = _validate(_read_grid(path, ()), path)
    axis_names = [*config.axes, *([SEED_AXIS] if config.seed else [])]
    cells = expand(config)
    return Grid(path, config, axis_names, cells)


def _read_grid(path: Path, extended_by: tuple[Path, ...]) -> dict[str, Any]:
    """The file's settings, validated, its paths absolute, deep-merged over the grid it extends.

    Args:
        path: the grid file.
        extended_by: the files that extend it, nearest last (empty for the grid being loaded).
    """
    by = f" (extended by {extended_by[-1]})" if extended_by else ""
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise GridError(f"grid file not found: {path}{by}") from None
    except yaml.YAMLError as exc:
        raise GridError(f"{path}: not valid YAML ({exc.__class__.__name__}){by}") from None
    if not isinstance(data, dict):
        raise GridError(f"{path}: top level must be a mapping{by}")
    if isinstance(data.get("seed"), int):
        data["seed"] = [data["seed"]]
    extends = data.pop("extends", None)
    _validate(data, path, by)
    _make_paths_absolute(data, path.parent)
    if extends is None:
        return data
    if not isinstance(extends, str):
        raise GridError(f"{path}: extends: the path of another grid file")
    base = (path.parent / extends).resolve()
    chain = (*extended_by, path)
    if base in {p.resolve() for p in chain}:
        files = " -> ".join(str(p) for p in (*chain, base))
        raise GridError(f"extends makes a cycle: {files}")
    return deep_merge(_read_grid(base, chain), data)


def _validate(data: dict[str, Any], path: Path, by: str = "") -> GridConfig:
    try:
        return GridConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "<root>"
        what = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        raise GridError(f"{path}: {where}: {what}{by}") from None


def _path_fields(data: dict[str, Any]) -> Iterator[tuple[dict[str, Any], str]]:
    """Every place a validated grid dict names a file, as (the dict holding it, its key): the one list of them."""
    yield data, "base"
    axis_values = [value for values in data.get("axes", {}).values() for value in values.values()]
    logs = data.get("logs", [])
    for overrides in (data.get("overrides", {}), *axis_values, *(rule["set"] for rule in data.get("rules", [])),
                      *(entry.get("overrides", {}) for entry in logs)):
        yield overrides, "robot_file"
    for value in axis_values:
        yield value, "scenario"
    for entry in logs:
        yield entry, "log"
        yield entry, "config"


def _make_paths_absolute(data: dict[str, Any], folder: Path) -> None:
    """A validated grid's relative paths resolved against its folder, in place, so that they keep
    their meaning when the grid is merged under a file elsewhere. ``{data}`` log paths are left as
    they are (the shared data folder is nobody's relative path; ``expand`` fills it in)."""
    for holder, key in _path_fields(data):
        path = holder.get(key)
        if path is not None and not (key == "log" and "{data}" in path):
            holder[key] = str((folder / str(path)).resolve())


def expand(grid: GridConfig) -> list[CellSpec]:
    """The product of the axes (in their order, then the seeds), then the logs, as named cells.

    The grid's paths are used as they are (``load_grid`` has made a grid file's paths absolute);
    in a grid built in memory, a relative path is relative to the current working directory.

    Args:
        grid: the grid's settings.

    Raises:
        GridError: a rule naming an unknown axis value, clashing cell names, a bad log name or an
            unreadable ``robot_file``.
    """
    axes = {name: dict(values) for name, values in grid.axes.items()}
    for rule in grid.rules:
        for axis, labels in rule.when.items():
            known = set(axes.get(axis, {})) | ({str(s) for s in grid.seed} if axis == SEED_AXIS else set())
            wanted = [labels] if isinstance(labels, str) else labels
            unknown = [w for w in wanted if w not in known]
            if unknown:
                raise GridError(f"rule when {rule.when}: axis '{axis}' has no value '{unknown[0]}'")
    cells: list[CellSpec] = []
    if axes or grid.seed or grid.base is not None:
        seeds: list[int | None] = list(grid.seed) or [None]
        for combo in itertools.product(*[list(v.items()) for v in axes.values()]):
            for seed in seeds:
                cells.append(_sim_cell(grid, dict(zip(axes, combo)), seed))
    cells += [_log_cell(entry) for entry in grid.logs]
    names = [c.name for c in cells]
    clash = sorted({n for n in names if names.count(n) > 1})
    if clash:
        raise GridError(f"two cells are named '{clash[0]}' (labels and log names must be unique)")
    return cells


def _sim_cell(grid: GridConfig, picks: dict[str, tuple[str, dict[str, Any]]], seed: int | None) -> CellSpec:
    labels = {axis: label for axis, (label, _) in picks.items()}
    if seed is not None:
        labels[SEED_AXIS] = str(seed)
    scenario = grid.base
    overrides = _with_robot(grid.overrides)
    for _label, values in picks.values():
        values = dict(values)
        if "scenario" in values:  # this axis value brings its own base scenario
            scenario = values.pop("scenario")
        overrides = deep_merge(overrides, _with_robot(values))
    for rule in grid.rules:
        if all(labels.get(axis) in ([w] if isinstance(w, str) else w) for axis, w in rule.when.items()):
            overrides = deep_merge(overrides, _with_robot(rule.set))
    if seed is not None:
        overrides = deep_merge(overrides, {"sim": {"seed": seed}})
    sets_duration = "duration_s" in (overrides.get("sim") or {})
    name = "-".join([*(labels[a] for a in picks), *([f"seed{seed}"] if seed is not None else [])]) or "base"
    return CellSpec(name, labels, scenario, overrides, None, grid.duration.auto and not sets_duration)


def _log_cell(entry: LogCellConfig) -> CellSpec:
    if not _LABEL.match(entry.name):
        raise GridError(f"log '{entry.name}': the name is a folder name (letters, digits, '.', '_', '+' only)")
    log = entry.log
    if "{data}" in log:
        from fgquad.datasets import shared_data_dir

        log = str(Path(log.replace("{data}", str(shared_data_dir()))).resolve())
    return CellSpec(entry.name, dict(entry.labels), entry.config, _with_robot(entry.overrides), log, False)


def _with_robot(overrides: dict[str, Any]) -> dict[str, Any]:
    """``robot_file: PATH`` read into ``robot:``, as a scenario's include is (a relative path: the working directory's)."""
    try:
        return include_robot_file(overrides, Path.cwd())
    except ConfigError as exc:
        raise GridError(f"robot_file: {exc}") from None
