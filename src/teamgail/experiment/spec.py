"""Experiment specs (TOML) expanded into validated trials with deterministic run directories.

A spec (``studies/fig2.toml``) is parsed with ``tomllib`` (never evaluated)::

    name = "fig2"                 # results/<name>/... (default: the file's stem)
    kind = "train"                # or "expert": evaluate the expert heuristics (Table 2)
    description = "..."
    seeds = [0, 1, 2]
    reuse = []                    # e.g. ["fig2"] in fig4.toml: a trial whose config equals a run
                                  # of those specs stands on it instead of training (experiment.shared)
    [base]                        # TrainConfig overrides shared by every trial (dotted keys or tables)
    iterations = 500
    imitation.bc = "none"
    [grid]                        # cartesian product of these values
    env = ["pp-5x5", "pcp-5x5", "fc-5x5"]
    [[variants]]                  # named override sets (one line per variant in the figures)
    name = "rl"
    method = "rl"
    comm_channel = "discrete"

Trials are variant × grid point × seed (base < variant < grid point); each is validated into a
TrainConfig by ``from_dict`` + ``resolve`` while the spec loads, so a bad key or value fails at once
with one TeamGailError naming the file and the trial. Run dir:
``<results>/<name>/<variant>/<key=value,...>/seed<k>``; it also gets ``trial.json`` (variant, grid
point, seed: what the figures group by) and, when the trial fails, ``error.txt`` (the traceback).
Without ``[[variants]]`` there is one variant, ``base``. An ``expert`` spec sets the fields of
``ExpertTrialConfig`` (env, episodes, num_envs) instead of TrainConfig's.
"""

from __future__ import annotations

import itertools
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig, from_dict, resolve
from teamgail.experiment.shared import data_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser as a package
    import tomli as tomllib

Kind = Literal["train", "expert"]
TOP_KEYS = ("name", "kind", "description", "seeds", "base", "grid", "variants", "reuse")
_SAFE = re.compile(r"^[A-Za-z0-9_.,=+-]+$")


@dataclass(frozen=True)
class ExpertTrialConfig:
    """One expert evaluation (thesis Appendix B, Table 2): mean ± std episode length of the heuristic."""

    env: str = "pp-5x5"
    """Environment id."""
    episodes: int = 2000
    """Episodes to evaluate (ENVS.md §5.1 used 2,000)."""
    num_envs: int = 64
    """Copies stepped together."""
    seed: int = 0
    """Seed of the environments and the expert."""


@dataclass(frozen=True)
class Trial:
    """One (variant, grid point, seed) of a spec, with its config and absolute run directory."""

    spec: str
    """The spec's name."""
    kind: Kind
    """train or expert."""
    variant: str
    """Variant name ("base" when the spec lists none)."""
    point: tuple[tuple[str, Any], ...]
    """The grid values of this trial, in the spec's key order."""
    seed: int
    """The run's seed."""
    config: TrainConfig | ExpertTrialConfig
    """The trial's config (seed included), validated."""
    run_dir: Path
    """Absolute run directory (a Ray worker's cwd differs from the driver's)."""
    reuse: tuple[Path, ...] = ()
    """Absolute results dirs of the specs whose identical runs this trial may stand on (``reuse``)."""

    @property
    def label(self) -> str:
        """``variant key=value ... seedK``, for messages."""
        return " ".join([self.variant, *(f"{k}={_fmt(v)}" for k, v in self.point), f"seed{self.seed}"])

    def status(self) -> str:
        """done (summary.json), interrupted (config.json only) or new; a shared trial has its run's."""
        d = data_dir(self.run_dir)
        if (d / "summary.json").exists():
            return "done"
        return "interrupted" if (d / "config.json").exists() else "new"


@dataclass(frozen=True)
class SweepSpec:
    """A parsed spec: its trials in a deterministic order and where they write."""

    name: str
    """Spec name (the results subdirectory)."""
    kind: Kind
    """train or expert."""
    description: str
    """Free text from the spec."""
    root: Path
    """Absolute ``<results>/<name>`` directory."""
    trials: tuple[Trial, ...]
    """variant-major, then grid point, then seed."""


def load_spec(path: Path, results: Path = Path("results"), iterations_override: int | None = None) -> SweepSpec:
    """Parse and validate a TOML spec into its trials (TeamGailError for any bad key or value).

    ``iterations_override`` (smoke tests) replaces every trial's iterations and moves the runs to
    ``<results>/<name>@itN``, so a smoke run is never mistaken for a finished real one.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise TeamGailError(f"cannot read spec {path}: {getattr(err, 'strerror', None) or err}.") from None
    except tomllib.TOMLDecodeError as err:
        raise TeamGailError(f"spec {path} is not valid TOML ({err}).") from None
    where = path.name
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise TeamGailError(f"{where} has unknown top-level key(s) {', '.join(unknown)}; known: {', '.join(TOP_KEYS)}.")
    name = _safe(data.get("name", path.stem), f"{where} name")
    kind = data.get("kind", "train")
    if kind not in ("train", "expert"):
        raise TeamGailError(f"{where} kind must be 'train' or 'expert', got {kind!r}.")
    seeds = data.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or any(type(s) is not int or s < 0 for s in seeds):
        raise TeamGailError(f"{where} seeds must be a non-empty list of non-negative integers, got {seeds!r}.")
    if len(set(seeds)) != len(seeds):
        raise TeamGailError(f"{where} seeds {seeds} has duplicates.")
    if iterations_override is not None:
        if kind == "expert":
            raise TeamGailError(f"{where} evaluates experts; --iterations-override applies to training specs only.")
        if iterations_override < 1:
            raise TeamGailError(f"--iterations-override must be a positive integer, got {iterations_override}.")
        name = f"{name}@it{iterations_override}"
    base = _flat_table(data.get("base", {}), f"{where} [base]")
    grid = _grid(data.get("grid", {}), f"{where} [grid]")
    variants = _variants(data.get("variants"), where)
    root = (Path(results) / name).resolve()
    reuse = _reuse(data.get("reuse", []), where, kind, iterations_override, results)
    trials = []
    for vname, vflat in variants:
        both = sorted(set(vflat) & set(grid))
        if both:
            raise TeamGailError(f"{where} variant {vname!r} and [grid] both set {', '.join(both)}; keep one.")
        for values in itertools.product(*grid.values()):
            point = tuple(zip(grid, values))
            for seed in seeds:
                flat = {**base, **vflat, **dict(point), "seed": seed}
                if iterations_override is not None:
                    flat["iterations"] = iterations_override
                cfg = _config(kind, flat, f"{where} [{vname} {_dirname(point)}]")
                run_dir = root / vname / _dirname(point) / f"seed{seed}"
                trials.append(Trial(name, kind, vname, point, seed, cfg, run_dir, reuse))
    return SweepSpec(name, kind, str(data.get("description", "")), root, tuple(trials))


def select(spec: SweepSpec, only: list[str] | tuple[str, ...]) -> set[str]:
    """Labels of the trials matching every ``KEY=VALUE`` of ``only`` (values of one key are OR-ed).

    KEY is ``variant``, ``seed`` or a grid key (``--only variant=ours --only env=pp-5x5 --only
    env=fc-5x5``); a key or value the spec does not have is a TeamGailError, so a typo never
    silently selects nothing.
    """
    return select_each([spec], only)[0]


def select_each(specs: list[SweepSpec] | tuple[SweepSpec, ...], only: list[str] | tuple[str, ...]) -> list[set[str]]:
    """``select`` over several specs at once: per spec, the labels of its matching trials.

    A KEY=VALUE need only exist in one of the specs (``--only variant=bc-online`` picks fig6's
    trials and none of fig5's); one that none of them has is still a TeamGailError.
    """
    wanted: dict[str, set[str]] = {}
    for item in only:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise TeamGailError(f"--only takes KEY=VALUE (e.g. variant=ours, seed=0, env=pp-5x5), got {item!r}.")
        wanted.setdefault(key.strip(), set()).add(value.strip())
    offered: dict[str, set[str]] = {"variant": set(), "seed": set()}
    for t in (t for spec in specs for t in spec.trials):
        for key, value in _keys(t).items():
            offered.setdefault(key, set()).add(value)
    names = ", ".join(spec.name for spec in specs)
    for key, values in wanted.items():
        if key not in offered:
            raise TeamGailError(f"--only key {key!r} is not in {names}; known: {', '.join(offered)}.")
        missing = sorted(values - offered[key])
        if missing:
            known = ", ".join(sorted(offered[key]))
            raise TeamGailError(f"--only {key}={missing[0]} matches no trial of {names}; {key} is one of {known}.")
    return [{t.label for t in spec.trials if all(_keys(t).get(k) in v for k, v in wanted.items())} for spec in specs]


def _reuse(names: Any, where: str, kind: Kind, iterations_override: int | None, results: Path) -> tuple[Path, ...]:
    """``reuse = ["fig2"]`` -> the absolute results dirs of those specs (their smoke-run dirs under an override)."""
    if not isinstance(names, list) or any(not isinstance(n, str) for n in names):
        raise TeamGailError(f'{where} reuse must be a list of spec names, e.g. ["fig2"], got {names!r}.')
    if names and kind == "expert":
        raise TeamGailError(f"{where} evaluates experts; reuse applies to training specs only.")
    suffix = "" if iterations_override is None else f"@it{iterations_override}"
    return tuple((Path(results) / f"{_safe(n, f'{where} reuse')}{suffix}").resolve() for n in names)


def _keys(trial: Trial) -> dict[str, str]:
    return {"variant": trial.variant, "seed": str(trial.seed), **{k: _fmt(v) for k, v in trial.point}}


def _config(kind: Kind, flat: dict[str, Any], where: str) -> TrainConfig | ExpertTrialConfig:
    """Nested overrides -> a validated config (TrainConfig: ``resolve`` checks every value)."""
    if kind == "expert":
        cfg = from_dict(ExpertTrialConfig, _nest(flat, where), where)
        from teamgail.envs.registry import check_env_id

        check_env_id(cfg.env)
        if cfg.episodes < 1 or cfg.num_envs < 1:
            raise TeamGailError(f"{where} episodes and num_envs must be positive integers.")
        return cfg
    cfg = from_dict(TrainConfig, _nest(flat, where), where)
    try:
        resolve(cfg)
    except TeamGailError as err:
        raise TeamGailError(f"{where}: {err}") from None
    return cfg


def _flat_table(table: Any, where: str, prefix: str = "") -> dict[str, Any]:
    """A (nested) TOML table as dotted keys -> leaf values."""
    if not isinstance(table, dict):
        raise TeamGailError(f"{where} must be a table, got {table!r}.")
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if dotted == "seed":
            raise TeamGailError(f"{where} sets seed; list the seeds in the top-level `seeds` instead.")
        if isinstance(value, dict):
            out.update(_flat_table(value, where, dotted + "."))
        else:
            out[dotted] = value
    return out


def _grid(table: Any, where: str) -> dict[str, list[Any]]:
    flat = _flat_table(table, where)
    for key, values in flat.items():
        if not isinstance(values, list) or not values:
            raise TeamGailError(f"{where} {key} must be a non-empty list of values, got {values!r}.")
        if len({json.dumps(v) for v in values}) != len(values):
            raise TeamGailError(f"{where} {key} lists a value twice.")
        for v in values:
            _safe(_fmt(v), f"{where} {key} value")
    return flat


def _variants(items: Any, where: str) -> list[tuple[str, dict[str, Any]]]:
    if items is None:
        return [("base", {})]
    if not isinstance(items, list) or not items or not all(isinstance(v, dict) for v in items):
        raise TeamGailError(f"{where} variants must be a non-empty array of tables ([[variants]]).")
    out: list[tuple[str, dict[str, Any]]] = []
    for k, item in enumerate(items):
        if "name" not in item:
            raise TeamGailError(f"{where} variant #{k + 1} has no name.")
        name = _safe(item["name"], f"{where} variant #{k + 1} name")
        if name in dict(out):
            raise TeamGailError(f"{where} has two variants named {name!r}.")
        out.append((name, _flat_table({key: v for key, v in item.items() if key != "name"}, f"{where} [{name}]")))
    return out


def _nest(flat: dict[str, Any], where: str) -> dict[str, Any]:
    """Dotted keys -> nested dicts (``imitation.bc`` -> {"imitation": {"bc": ...}})."""
    out: dict[str, Any] = {}
    for dotted, value in flat.items():
        *parents, leaf = dotted.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise TeamGailError(f"{where} sets both {p} and keys below it.")
        if isinstance(node.get(leaf), dict):
            raise TeamGailError(f"{where} sets both {dotted} and keys below it.")
        node[leaf] = value
    return out


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def _safe(text: Any, where: str) -> str:
    if not isinstance(text, str) or not _SAFE.match(text) or text in (".", ".."):
        raise TeamGailError(f"{where} {text!r} must be a plain name (letters, digits, _ . , = + -).")
    return text


def _dirname(point: tuple[tuple[str, Any], ...]) -> str:
    # A user env id ``pkg.mod:factory`` as a grid value: no ':' or '/' in directory names.
    text = ",".join(f"{k}={_fmt(v)}" for k, v in point) or "default"
    return text.replace(":", "_").replace("/", "_")
