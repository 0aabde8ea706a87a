"""The demo sized to a time budget from a few-second probe of the machine.

Machines differ in scalar code (h3, pandas, shapely: the data stages) and in the model's training rate (AMX
or not), so one fixed demo takes very different times on two 2-core machines. Before the study starts,
``pipeline.budget_s`` (the demo: 900 s) predicts each stage's time from two probes, train's precision
probe (samples/s of the actual model at the actual size) and :func:`scalar_probe` (CPU seconds of a fixed
h3/pandas/numpy workload), against the same figures on the reference machine where the demo's stage times
were measured. It then fits the study to the budget by :func:`shrink`'s fixed order: first the seeds,
``pipeline.budget_seeds`` of them a rung where they fit and the study's own seeds where they do not (a seed
repeats train, evaluate and closed-loop); then, while the prediction still exceeds the budget, closed-loop
kilometres (down to :data:`MIN_KM`), every rung's steps (down to :data:`MIN_STEP_SHARE` of them), and the
world and the ladder's top rung halved. Each step is an override of the composed config, so it enters the
artifacts' keys and configs like any other; what was decided and why is logged and written to
``<paths.root>/.sizing/pipeline.json``, and the report states it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

#: stages whose time follows the model's training/inference rate; the rest follow scalar code
MODEL_STAGES = frozenset({"train", "evaluate"})
#: closed-loop renders (scalar), runs the model and the controller: half of each
MIXED_STAGES = frozenset({"closed-loop"})
#: stages run once per seed of the grid (RUN scope): a second seed repeats their time
SEED_STAGES = frozenset({"train", "evaluate", "closed-loop"})
MIN_KM = 0.25  # closed-loop distance per instance never goes below this [km]
MIN_STEP_SHARE = 0.5  # every rung keeps at least this share of its steps [fraction]
TOP_RUNG_SHARE = 0.5  # share of train's time the top rung takes (the ladder doubles) [fraction]


@dataclass(frozen=True)
class Reference:
    """What the demo cost on the machine its figures were measured on."""

    cpu_model: str
    train_samples_per_s: float  # train's precision probe, the chosen precision [samples/s]
    scalar_cpu_s: float  # scalar_probe() [CPU s]
    stage_s: dict[str, float]  # wall seconds of each stage of the demo there [s]


#: the demo (train.min_epochs=4, the encoder contiguous, fp32 chosen) on the reference machine, a 2-core
#: "Intel(R) Xeon(R) Processor" with AMX: each stage's wall time on a quiet machine (docs/benchmarks.md)
REFERENCE = Reference(
    cpu_model="Intel(R) Xeon(R) Processor",
    train_samples_per_s=175.3,
    scalar_cpu_s=0.157,  # measured on the same machine, quiet (process time; best of 3)
    stage_s={
        "generate": 65.0,
        "validate": 8.0,
        "label": 19.0,
        "split+make-splits+plan+fit-laws+report": 15.0,
        "held-out-frames": 20.0,
        "train": 445.0,
        "evaluate": 50.0,
        "closed-loop": 148.0,
    },
)


@dataclass
class Sizing:
    """The prediction, what was shrunk to meet the budget, and the prediction after it."""

    budget_s: float
    predicted_s: dict[str, float]
    overrides: dict[str, object] = field(default_factory=dict)
    after_s: float = 0.0
    steps: list[str] = field(default_factory=list)  # the rule's steps taken, in words
    holds: bool = True  # False: over budget even at every floor (said so, never hidden)
    probe: dict[str, object] = field(default_factory=dict)  # this machine's figures the prediction used

    @property
    def total_s(self) -> float:
        return float(sum(self.predicted_s.values()))


def scalar_probe(repeat: int = 3) -> float:
    """CPU seconds of a fixed workload like the data stages' (h3 cells, a pandas group-by, a Python loop):
    the best of ``repeat``, in process time, so a loaded machine measures less of its neighbours."""
    import h3
    import pandas as pd

    rng = np.random.default_rng(0)
    lat, lon = 52.5 + rng.normal(0, 0.05, 100_000), 13.4 + rng.normal(0, 0.05, 100_000)
    frame = pd.DataFrame({"k": rng.integers(0, 5_000, 1_000_000), "v": rng.normal(size=1_000_000)})
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        cells = [h3.latlng_to_cell(a, b, 11) for a, b in zip(lat, lon, strict=True)]
        frame.groupby("k")["v"].agg(["mean", "std", "size"])
        total = 0.0
        for i in range(1_000_000):
            total += i * 0.5
        best = min(best, time.process_time() - t0)
        del cells
    return best


def predict(ref: Reference, train_samples_per_s: float, scalar_cpu_s: float) -> dict[str, float]:
    """Each stage's predicted wall seconds on this machine: model stages scale with the training rate,
    scalar stages with the scalar probe, closed-loop with the mean of both."""
    model = ref.train_samples_per_s / max(train_samples_per_s, 1e-9)
    scalar = scalar_cpu_s / max(ref.scalar_cpu_s, 1e-9)
    out = {}
    for stage, seconds in ref.stage_s.items():
        factor = model if stage in MODEL_STAGES else (model + scalar) / 2 if stage in MIXED_STAGES else scalar
        out[stage] = seconds * factor
    return out


def with_seeds(predicted: dict[str, float], seeds: int) -> dict[str, float]:
    """``predicted`` (one seed) for ``seeds`` seeds a rung: the :data:`SEED_STAGES` repeat."""
    return {k: v * seeds if k in SEED_STAGES else v for k, v in predicted.items()}


def choose_seeds(predicted: dict[str, float], budget_s: float, seeds: list[int], wanted: int) -> list[int]:
    """The study's ``seeds`` grown to ``wanted`` (the next integers after the last) where ``predicted``
    (one seed) at that many seeds fits ``budget_s``, else to as many as fit, never fewer than given."""
    for count in range(max(wanted, len(seeds)), len(seeds), -1):
        if sum(with_seeds(predicted, count).values()) <= budget_s:
            return seeds + [seeds[-1] + i for i in range(1, count - len(seeds) + 1)]
    return list(seeds)


def shrink(predicted: dict[str, float], budget_s: float, settings: dict) -> Sizing:
    """The overrides that bring ``predicted`` (one seed) within ``budget_s``, by the module doc's order.

    ``settings``: the composed config's ``closed_loop.length_km``, ``train.base_epochs``,
    ``train.min_steps``, ``train.min_epochs`` (optional), ``world.hours``, ``ladder.max_hours``, and
    optionally ``seeds`` (the study's seeds, a list) and ``budget_seeds`` (how many a rung trains where
    they fit). Closed-loop time is taken as proportional to its kilometres, train's to its steps, and
    halving the world halves the scalar stages and drops the top rung (:data:`TOP_RUNG_SHARE` of train).
    """
    seeds = [int(x) for x in settings.get("seeds") or [0]]
    wanted = int(settings.get("budget_seeds") or len(seeds))
    chosen = choose_seeds(predicted, budget_s, seeds, wanted)
    s = Sizing(budget_s=float(budget_s), predicted_s=with_seeds(predicted, max(wanted, len(seeds))))
    if len(chosen) > len(seeds):
        s.overrides["seeds"] = chosen
        s.steps.append(f"{len(chosen)} seeds a rung ({','.join(map(str, chosen))}): they fit the budget")
    if wanted > len(chosen):
        s.steps.append(
            f"{wanted} seeds a rung dropped to {len(chosen)}: {wanted} seeds predicted "
            f"{sum(with_seeds(predicted, wanted).values()):.0f} s, over the budget"
        )
    cost = with_seeds(predicted, len(chosen))
    over = lambda: sum(cost.values()) - budget_s  # noqa: E731

    km = float(settings["closed_loop.length_km"])
    cl = cost.get("closed-loop", 0.0)
    if over() > 0 and cl > 0 and km > MIN_KM:
        keep = max(MIN_KM / km, 1.0 - over() / cl)
        cost["closed-loop"] = cl * keep
        s.overrides["closed_loop.length_km"] = round(km * keep, 3)
        s.steps.append(f"closed-loop {km:g} -> {km * keep:.3g} km per instance")
    tr = cost.get("train", 0.0)
    if over() > 0 and tr > 0:
        keep = max(MIN_STEP_SHARE, 1.0 - over() / tr)
        cost["train"] = tr * keep
        epochs, floor = float(settings["train.base_epochs"]), int(settings["train.min_steps"])
        s.overrides["train.base_epochs"] = round(epochs * keep, 3)
        s.overrides["train.min_steps"] = round(floor * keep)
        if float(settings.get("train.min_epochs", 0.0)) > 0:  # the epoch floor shrinks with the schedule
            s.overrides["train.min_epochs"] = round(float(settings["train.min_epochs"]) * keep, 3)
        s.steps.append(f"every rung's steps x{keep:.2f} (base_epochs {epochs:g}, min_steps {floor})")
    if over() > 0:
        hours, top = float(settings["world.hours"]), float(settings["ladder.max_hours"])
        cost["train"] = cost.get("train", 0.0) * (1 - TOP_RUNG_SHARE)
        for stage in cost:
            if stage not in MODEL_STAGES | MIXED_STAGES:
                cost[stage] *= 0.5
        s.overrides["world.hours"] = hours / 2
        s.overrides["ladder.max_hours"] = top / 2
        s.steps.append(f"world {hours:g} -> {hours / 2:g} h, top rung {top:g} -> {top / 2:g} h")
    s.after_s = float(sum(cost.values()))
    s.holds = s.after_s <= budget_s + 1e-9
    return s


def size_for(cfg, budget_s: float) -> Sizing:
    """Probe this machine (train's cached precision probe, :func:`scalar_probe`) and size the study of
    ``cfg`` to ``budget_s``."""
    from e2e_scale.training import precision

    resolved, probe = precision.resolve_precision(cfg)
    rate = (probe.get("samples_per_s") or {}).get(resolved)
    if rate is None:  # an explicit precision (or CUDA): the same few-second probe, uncached
        rate = precision.run_probe(precision.probe_setup(cfg))["samples_per_s"][resolved]
    scalar = scalar_probe()
    sizing = shrink(
        predict(REFERENCE, float(rate), scalar),
        budget_s,
        {
            "closed_loop.length_km": float(cfg.closed_loop.length_km),
            "train.base_epochs": float(cfg.train.base_epochs),
            "train.min_steps": int(cfg.train.min_steps),
            "train.min_epochs": float(cfg.train.min_epochs),
            "world.hours": float(cfg.world.hours),
            "ladder.max_hours": float(cfg.ladder.max_hours),
            "seeds": list(cfg.fit_laws.seeds) if cfg.fit_laws.seeds else [int(cfg.train.seed)],
            "budget_seeds": int(cfg.pipeline.budget_seeds),
        },
    )
    sizing.probe = {"train_samples_per_s": float(rate), "precision": resolved, "scalar_cpu_s": scalar}
    return sizing
