"""Values of the Protocol table's rows for choices the paper states otherwise or leaves open.

Each function reads a composed config (or returns a choice made in code) for one row of
:data:`e2e_scale.protocol.PAPER`: the turn rule, the fitting objective and its bounds, the closed-loop
simulator and scenarios, the prediction module's parameter count and the grid's runs per seed.
"""

from __future__ import annotations

import math
from typing import Any

from omegaconf import DictConfig

#: the paper's value where it states none (a row then always shows what this run chose)
NOT_STATED = "not stated"


def never(a: Any, b: Any) -> bool:
    """A setting the paper leaves open: whatever this run chose is a choice of ours, shown as a row."""
    return False


def turn_rule(cfg: DictConfig) -> str:
    """``label.min_turn_deg < 0`` is the paper's rule; from 0 up, junction lanes and pockets also turn."""
    deg = float(cfg.label.min_turn_deg)
    if deg < 0:
        return "every fork, and only forks"
    return f"forks turning more than {deg:g}°, plus junction lanes and turn pockets turning that much"


def anchor_score(cfg: DictConfig) -> str:
    """The anchor-path match: the ego's 1 m buffer against the lanes' corridor, with a floor and a margin."""
    lab = cfg.label
    return (
        f"{lab.alpha:g}·IoU(ego ⊕ 1 m, lane corridor ⊕ 1 m) + {1 - lab.alpha:g}·share inside the corridor; "
        f"best path if ≥ {lab.min_score:g}, ahead by ≥ {lab.min_margin:g} and heading-consistent, "
        "else unlabelled"
    )


def objective(cfg: DictConfig) -> str:
    if str(cfg.fit_laws.objective) == "reference":
        return "log residual of each law's left-hand side; ε∞ ≤ min y − 0.001, ε0 ≥ max y + 0.001"
    return (
        "squared log residuals of y; bounds c ∈ [−5, −1e-6] (M3 [1e-6, 5]), ε∞ ∈ [0, max y], "
        "ε0 − ε∞ ∈ [1e-6, 10] × max y, α ∈ [0.01, 10], γ ∈ [1e-14, 1e4]"
    )


def simulator(cfg: DictConfig) -> str:
    name = str(cfg.closed_loop.sim.name)
    if name == "world":
        return "own renderer of the synthetic world + kinematic bicycle (`closed_loop/sim=world`)"
    return f"`closed_loop/sim={name}`"


def scenarios(cfg: DictConfig) -> list[str]:
    sim = cfg.closed_loop.sim
    return list(sim.scenarios) if "scenarios" in sim else list(cfg.closed_loop.scenarios)


#: the paper's prediction module (§6.1) [parameters]
PAPER_PREDICTION_PARAMS = 7.2e6


def prediction_params(cfg: DictConfig) -> int:
    """Parameters of this config's prediction module (action and kinematic MLPs, fusion, MLP_traj)."""
    from e2e_scale.model.network import Prediction, count_parameters
    from e2e_scale.training.runtime import model_spec

    return count_parameters(Prediction(model_spec(cfg)))


def params_text(v: float) -> str:
    if v == PAPER_PREDICTION_PARAMS:
        return "7.2 M"
    return f"{v:,.0f} ({100.0 * (v / PAPER_PREDICTION_PARAMS - 1.0):+.1f} % against 7.2 M)"


def grid_runs(cfg: DictConfig) -> int:
    """Runs of the study's grid per seed: rungs x backbones x camera sets, as ``stages.grid`` builds it."""
    from e2e_scale.geo.ladder import ladder_sizes

    f = cfg.fit_laws
    caps = dict(f.max_hours_by_cameras or {})
    only = {str(k): [str(b) for b in v] for k, v in dict(f.backbones_by_cameras or {}).items()}
    n = 0
    for hours in ladder_sizes(float(cfg.ladder.min_hours), float(cfg.ladder.max_hours)):
        for cams in _list(cfg.fit_laws.camera_sets, cfg.cameras.name):
            if hours > float(caps.get(cams, math.inf)):
                continue
            n += sum(b in only.get(cams, [b]) for b in _list(cfg.fit_laws.backbones, cfg.backbone.name))
    return n


def _list(option: Any, default: Any) -> list[str]:
    return [str(v) for v in option] if option else [str(default)]
