"""The study's grid: every rung of the ladder x backbone x camera set x seed, as composed configs.

One place defines it; the pipeline, fit-laws, the report, ``train-evaluate study_run=i`` and the sweep
(``scripts/sweep_grid.py``) all take their runs from :func:`study_grid`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError

#: overrides a run of the grid sets itself (the user's own values of these do not apply to it)
RUN_OVERRIDE_PREFIXES = ("dataset=", "backbone=", "cameras=", "train.seed=", "seeds=", "fit_laws.")


@dataclass(frozen=True, eq=False)
class RunSpec:
    """One rung x backbone x camera set x seed: its composed config and the overrides that build it."""

    rung: str
    hours: float
    backbone: str
    cameras: str
    seed: int
    cfg: DictConfig
    overrides: tuple[str, ...]

    @property
    def label(self) -> str:
        return f"{self.rung} {self.backbone} {self.cameras} s{self.seed}"


@functools.lru_cache(maxsize=64)
def _group_option(path: Path, mtime_ns: int) -> DictConfig:
    """A group option's YAML, read once per process and version of the file (the grid merges it per run)."""
    return OmegaConf.load(path)


def run_config(
    cfg: DictConfig, rung: str, hours: float, backbone: str, cameras: str, seed: int
) -> DictConfig:
    """The composed config with another rung, backbone, camera set and seed, as `dataset=` etc. would give."""
    run = cfg.copy()
    for group, option in (("backbone", backbone), ("cameras", cameras)):
        path = CONFIG_DIR / group / f"{option}.yaml"
        if not path.is_file():
            raise UserError(
                f"fit_laws: unknown {group} '{option}' (configs/{group}/ has "
                f"{sorted(p.stem for p in path.parent.glob('*.yaml'))})"
            )
        run[group] = OmegaConf.merge(run[group], _group_option(path, path.stat().st_mtime_ns))
    run.dataset.name, run.dataset.hours = rung, float(hours)
    run.train.seed = int(seed)
    return run


def study_grid(cfg: DictConfig, overrides: Sequence[str] = ()) -> list[RunSpec]:
    """Every rung x backbone x camera set x seed of the study (fit_laws.backbones/camera_sets/seeds;
    ``fit_laws.max_hours_by_cameras`` caps a camera set's rungs, as the paper's 3 cameras stop at 1024 h;
    ``fit_laws.backbones_by_cameras`` names the backbones a camera set trains: the paper's 3 are RN18's)."""
    from e2e_scale.geo.ladder import ladder_sizes, rung_name

    f = cfg.fit_laws
    backbones = list(f.backbones) if f.backbones else [str(cfg.backbone.name)]
    camera_sets = list(f.camera_sets) if f.camera_sets else [str(cfg.cameras.name)]
    seeds = list(f.seeds) if f.seeds else [int(cfg.train.seed)]
    kept = [o for o in overrides if not o.startswith(RUN_OVERRIDE_PREFIXES)]
    caps = dict(f.max_hours_by_cameras or {})
    only = {str(k): [str(b) for b in v] for k, v in dict(f.get("backbones_by_cameras") or {}).items()}
    grid = []
    for hours in ladder_sizes(cfg.ladder.min_hours, cfg.ladder.max_hours):
        name = rung_name(hours)
        for backbone in backbones:
            for cameras in camera_sets:
                capped = hours > float(caps.get(cameras, math.inf))
                if capped or backbone not in only.get(cameras, [backbone]):
                    continue
                for seed in seeds:
                    extra = (
                        f"dataset={name}",
                        f"backbone={backbone}",
                        f"cameras={cameras}",
                        f"train.seed={seed}",
                    )
                    grid.append(
                        RunSpec(
                            rung=name,
                            hours=float(hours),
                            backbone=str(backbone),
                            cameras=str(cameras),
                            seed=int(seed),
                            cfg=run_config(cfg, name, hours, backbone, cameras, seed),
                            overrides=(*kept, *extra),
                        )
                    )
    return grid
