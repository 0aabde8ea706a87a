"""`e2e-scale make-splits`: the cumulative training ladder from the split's train pool (paper §3.1).

Every rung is written as ``rungs/<name>.parquet`` (one row per segment: session, first and one-past-last
``state_index``, hours; with ``ladder.granularity=cluster`` whole sessions of whole clusters) with
``rungs/<name>.json`` (nominal and achieved hours, ODD mix, TV per dimension); ``ladder.parquet`` holds one
row per rung (``nominal_hours`` beside the achieved ``hours``, ``within_tolerance``) and ``ladder_odd.png``
plots the mix against size. Val and test are the split's,
shared by every rung: ``val.parquet`` and ``test.parquet`` list their sessions. Later stages pick a rung
with ``dataset=<name>`` and read it with :func:`e2e_scale.geo.ladder.load_rung`.

Curated rungs (``ladder.curated``, and the one ``dataset.name=<rung>-<scenario>`` names) are published
beside them, ``rungs/4h-turning.parquet`` and ``.json``: whole train sessions of the clusters richest in
the action, as many hours as the natural rung (:func:`e2e_scale.laws.curate.curated_rung`); they train with
that rung's schedule. Without any, the artifact and its key are the ladder's alone.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import to_container
from e2e_scale.errors import UserError

if TYPE_CHECKING:
    from e2e_scale.geo import ladder
from e2e_scale.logs import io
from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)


def curated_entries(cfg: DictConfig) -> list[tuple[str, str]]:
    """(natural rung, scenario) of every curated rung to publish: ``ladder.curated`` and the one
    ``dataset.name`` names, in that order, each once."""
    from e2e_scale.laws.curate import parse_curated

    out = [(str(e.rung), str(e.scenario)) for e in cfg.ladder.get("curated") or []]
    named = parse_curated(cfg.dataset.name)
    if named and named not in out:
        out.append(named)
    return out


def _has_curated(cfg: DictConfig) -> bool:
    return bool(curated_entries(cfg))


def check_config(cfg: DictConfig) -> list[float]:
    """Start-up checks of the ladder section and of ``dataset=``; the rung sizes [h] (the split's own
    settings are the split stage's check, run by the CLI before this stage's)."""
    from e2e_scale.geo import ladder

    lad = cfg.ladder
    if lad.granularity not in ("cluster", "segment", "session"):
        raise UserError(f"ladder.granularity={lad.granularity}: choose cluster, segment or session")
    if lad.restarts < 1:
        raise UserError(f"ladder.restarts={lad.restarts}: need at least one growth pass")
    if lad.granularity == "segment" and lad.segment_minutes <= 0:
        raise UserError("ladder.segment_minutes must be > 0 with ladder.granularity=segment")
    if lad.candidates < 1 or not 0 < lad.tolerance < 1:
        raise UserError("ladder: need candidates >= 1 and 0 < tolerance < 1")
    sizes = ladder.ladder_sizes(float(lad.min_hours), float(lad.max_hours))
    from e2e_scale.laws.curate import base_rung, check_scenario

    names = [ladder.rung_name(s) for s in sizes]
    for rung, scenario in curated_entries(cfg):
        if rung not in names:
            raise UserError(
                f"ladder.curated / dataset.name: curated rung {rung}-{scenario} matches no rung of this "
                f"ladder; sizes: {', '.join(names)}"
            )
        check_scenario(scenario, f"ladder.curated / dataset.name ({rung}-{scenario})")
    ladder.check_dataset(base_rung(cfg.dataset.name), sizes)
    return sizes


def build(
    cfg: DictConfig,
    artifact: Artifact,
    out: Path,
    split: Reader,
    sizes: Sequence[float],
    label: Reader | None = None,
) -> BuildResult:
    """The ladder from the train sessions of ``split`` (the split's reader); the curated rungs from the
    action labels of ``label`` (label's reader; needed only with curated rungs)."""
    from e2e_scale.geo import allocation, figures, ladder, odd

    lad = cfg.ladder
    source = split.source
    table = split.sessions()
    train = table[table["split"] == "train"].reset_index(drop=True)
    pool_hours = float(train["hours"].sum())
    if sizes[-1] > pool_hours:
        raise UserError(
            f"ladder.max_hours={sizes[-1]:g} exceeds the train pool: {pool_hours:.3f} h available "
            f"({len(train)} train sessions); lower ladder.max_hours"
        )
    sessions = io.read_table(source, "sessions.parquet")
    sessions = sessions[sessions["session_id"].isin(train["session_id"])]
    code = pd.Index(train["session_id"])
    st = train_states(source, sessions, code, per_state=lad.granularity != "cluster")
    targets = odd.resolve_targets(to_container(cfg.split.odd_targets), st.pool_odd_h)
    target = odd.LAYOUT.target_vector(targets)
    if lad.granularity == "cluster":
        units = st.units if st.units is not None else ladder.make_units(st.sess, st.weights, st.codes, None)
        rungs = ladder.grow_cluster_rungs(
            units,
            train["cluster"].to_numpy()[units.session],
            sizes,
            target,
            seed=int(lad.seed),
            restarts=int(lad.restarts),
            growth=allocation.Growth(
                float(cfg.split.odd_weight), float(cfg.split.pool_share), float(cfg.split.oversize)
            ),
            tolerance=float(lad.tolerance),
        )
    else:
        segment_s = float(lad.segment_minutes) * 60.0 if lad.granularity == "segment" else None
        sess, weights, codes = st.sess, st.weights, st.codes
        units = ladder.make_units(sess, weights, codes, segment_s)
        order = ladder.order_units(
            units, target, sizes[-1], int(lad.candidates), np.random.default_rng([int(lad.seed), 11])
        )
        rungs = ladder.cut_rungs(units, order, sizes, sess, weights, codes)
    empty = [r.name for r in rungs if r.hours <= 0]
    if empty:
        smallest = pd.Series(train.groupby("cluster")["hours"].sum()).min()
        raise UserError(
            f"ladder.granularity=cluster: rung(s) {', '.join(empty)} got no cluster (the smallest train "
            f"cluster holds {smallest:.4f} h); raise ladder.min_hours or use ladder.granularity=segment"
        )

    rung_dir = out / ladder.RUNGS_DIR
    rung_dir.mkdir()
    state_index = st.state_index
    cluster = train.set_index("session_id")["cluster"]
    rows = []
    for r in rungs:
        within = abs(r.hours / r.nominal_hours - 1.0) <= float(lad.tolerance)
        if not within and lad.granularity != "cluster":
            raise UserError(f"rung {r.name} holds {r.hours:.4f} h, more than ladder.tolerance from its size")
        if not within:
            log.warning(
                "rung %s holds %.4f h: the train clusters allow no closer fit to %g h (ladder.tolerance %g)",
                r.name,
                r.hours,
                r.nominal_hours,
                float(lad.tolerance),
            )
        t = r.table
        sid = code[t["session"].to_numpy()]
        seg = pd.DataFrame(
            {
                "session_id": sid,
                "cluster": cluster.reindex(sid).to_numpy(),
                "start_state": state_index[t["start"].to_numpy()].astype(np.int32),
                "end_state": (state_index[t["end"].to_numpy() - 1] + 1).astype(np.int32),
                "hours": t["hours"].to_numpy(),
            }
        )
        seg.to_parquet(rung_dir / f"{r.name}.parquet", index=False)
        tv = odd.tv_distance(r.odd, target)[0]
        unknown = odd.unknown_shares(np.array([r.hours]), r.odd[None, :])[0]
        shares = odd.shares_frame(r.odd[None, :], [r.name]).iloc[0]
        info = {
            "name": r.name,
            "nominal_hours": r.nominal_hours,
            "hours": round(r.hours, 6),
            "hour_error": round(r.hours / r.nominal_hours - 1.0, 6),
            "within_tolerance": bool(within),
            "segments": len(seg),
            "sessions": int(seg["session_id"].nunique()),
            "clusters": int(seg["cluster"].nunique()),
            "odd_mix": {c: round(float(v), 4) for c, v in shares.items()},
            "tv": {d: round(float(tv[j]), 4) for j, d in enumerate(odd.LAYOUT.dims)},
            "unknown_share": {d: round(float(unknown[j]), 4) for j, d in enumerate(odd.LAYOUT.dims)},
        }
        (rung_dir / f"{r.name}.json").write_text(json.dumps(info, indent=2))
        rows.append(
            {
                "name": r.name,
                "nominal_hours": r.nominal_hours,
                "hours": r.hours,
                "hour_error": r.hours / r.nominal_hours - 1.0,
                "within_tolerance": bool(within),
                "segments": len(seg),
                "sessions": info["sessions"],
                "clusters": info["clusters"],
                **{f"tv_{d}": float(tv[j]) for j, d in enumerate(odd.LAYOUT.dims)},
                **{f"unknown_{d}": float(unknown[j]) for j, d in enumerate(odd.LAYOUT.dims)},
                **shares.to_dict(),
            }
        )
    lad_table = pd.DataFrame(rows)
    lad_table.to_parquet(out / ladder.LADDER_TABLE, index=False)
    for name in ("val", "test"):
        table.loc[table["split"] == name, ["session_id", "cluster", "hours"]].to_parquet(
            out / f"{name}.parquet", index=False
        )
    figures.ladder_odd(lad_table, targets, out / "ladder_odd.png")
    nested = all(_contains(rungs[i + 1], rungs[i]) for i in range(len(rungs) - 1))
    if not nested:
        raise UserError("internal error: a rung is not contained in the next; nothing was written")
    entries = curated_entries(cfg)
    curated: dict[str, dict] = {}
    if entries:
        if label is None:
            raise UserError("internal error: make-splits needs the label artifact for curated rungs")
        from e2e_scale.laws import curate

        whole = st.units if st.units is not None else ladder.make_units(st.sess, st.weights, st.codes, None)
        by_name = {r.name: r for r in rungs}
        labels = label.labels(train["session_id"].tolist())
        for rung, scenario in entries:
            seg, info = curate.curated_segments(
                train, code, labels, whole, state_index, by_name[rung], rung, scenario
            )
            seg.to_parquet(rung_dir / f"{info['name']}.parquet", index=False)
            (rung_dir / f"{info['name']}.json").write_text(json.dumps(info, indent=2))
            curated[info["name"]] = info
    summary_out = {
        "source": str(source),
        "granularity": lad.granularity,
        "segment_minutes": float(lad.segment_minutes) if lad.granularity == "segment" else None,
        "train_pool_hours": round(pool_hours, 4),
        "train_clusters": int(train["cluster"].nunique()),
        "rungs": [r.name for r in rungs],
        "nominal_hours": {r.name: r.nominal_hours for r in rungs},
        "hours": {r.name: round(r.hours, 5) for r in rungs}
        | {name: round(c["hours"], 5) for name, c in curated.items()},
        "outside_tolerance": [row["name"] for row in rows if not row["within_tolerance"]],
        "odd_targets": targets,
        "tv": {row["name"]: {d: round(row[f"tv_{d}"], 4) for d in odd.LAYOUT.dims} for row in rows},
        # balanced on known classes; the share of each rung's hours whose class is unknown, per dimension
        "unknown_share": {
            row["name"]: {d: round(row[f"unknown_{d}"], 4) for d in odd.LAYOUT.dims} for row in rows
        },
        "nested": nested,
        "val_hours": round(float(table.loc[table["split"] == "val", "hours"].sum()), 4),
        "test_hours": round(float(table.loc[table["split"] == "test", "hours"].sum()), 4),
    }
    if curated:
        summary_out["curated_rungs"] = list(curated)
        summary_out["curated"] = curated
    return BuildResult(
        counts={"rungs": len(rungs), "units": len(units.hours), "train_sessions": len(train)},
        summary=summary_out,
    )


@dataclass
class BoundaryStates:
    """``state_index`` at the first and last state of each whole-session unit only: all a cluster rung
    looks up (its segments are whole units), 8 bytes a session instead of 4 a state."""

    positions: np.ndarray  # (2 * units,) sorted global state positions
    values: np.ndarray  # (2 * units,) int32 state_index there
    states: int  # states in all

    def __len__(self) -> int:
        return self.states

    def __getitem__(self, pos: np.ndarray) -> np.ndarray:
        pos = np.asarray(pos, np.int64)
        at = np.searchsorted(self.positions, pos).clip(0, max(len(self.positions) - 1, 0))
        if len(pos) and not np.array_equal(self.positions[at], pos):
            raise IndexError("a position inside a unit: cluster rungs hold whole units")
        return self.values[at]


@dataclass
class TrainStates:
    """The train sessions' ego states as the ladder needs them, in (session code, state_index) order."""

    state_index: np.ndarray | BoundaryStates  # (states,) int32; per-session mode: units' ends only
    pool_odd_h: np.ndarray  # (ODD columns,) hours of every category over all states
    units: ladder.Units | None = None  # one unit per session (read in chunks, no per-state arrays)
    sess: np.ndarray | None = None  # (states,) session code: per-state mode only
    weights: np.ndarray | None = None  # (states,) seconds
    codes: np.ndarray | None = None  # (states, dims) ODD category codes


def train_states(source: Path, sessions: pd.DataFrame, code: pd.Index, per_state: bool) -> TrainStates:
    """Read the train sessions' ego states in chunks of whole sessions.

    With ``per_state`` (segment granularity) every state's session, weight and ODD codes are kept, sorted
    by session code. Without it only the per-session units and ``state_index`` are kept, so memory grows
    with the sessions, not the states; that needs the table's sessions in code order (as generate writes
    them), and falls back to ``per_state`` otherwise. Either way the figures equal those computed over
    the whole table at once (the pool's ODD hours are accumulated state by state in the same order)."""
    from e2e_scale.geo import ladder, odd

    ncol = len(odd.LAYOUT.columns)
    pool = np.zeros(ncol)  # seconds
    kept: dict[str, list[np.ndarray]] = {
        "sess": [],
        "weights": [],
        "codes": [],
        "state_index": [],
        "positions": [],
    }
    units: list[ladder.Units] = []
    offset, last_code = 0, -1
    for ego in io.session_chunks(source, "ego_states.parquet", odd.EGO_COLUMNS, sessions=code):
        ego = ego.assign(code=code.get_indexer(ego["session_id"]))
        ego = ego.sort_values(["code", "state_index"], kind="stable").reset_index(drop=True)
        sess = ego["code"].to_numpy(np.int64)
        if not per_state and sess[0] <= last_code:  # sessions out of code order: keep every state
            log.info("make-splits: ego states not in session order; keeping per-state arrays")
            return train_states(source, sessions, code, per_state=True)
        last_code = int(sess[-1])
        weights = odd.state_weights(sess, ego["timestamp_s"].to_numpy(float))
        codes = odd.state_category_codes(sessions, ego)
        if per_state:
            kept["state_index"].append(ego["state_index"].to_numpy(np.int32))
            kept["sess"].append(sess)
            kept["weights"].append(weights)
            kept["codes"].append(codes)
            continue
        for j, start in enumerate(odd.LAYOUT.starts):  # state by state, as np.bincount over all states
            c = codes[:, j].astype(np.int64)
            col, w = start + c[c >= 0], weights[c >= 0]
            for k in np.unique(col):
                pool[k] = np.cumsum(np.r_[pool[k], w[col == k]])[-1]
        u = ladder.make_units(sess, weights, codes, None)
        units.append(ladder.Units(u.session, u.start + offset, u.end + offset, u.hours, u.odd))
        idx = ego["state_index"].to_numpy(np.int32)
        ends = np.unique(np.r_[u.start, u.end - 1])
        kept["state_index"].append(idx[ends])
        kept["positions"].append(ends + offset)
        offset += len(sess)
    if not per_state:
        merged = ladder.Units(
            *(np.concatenate([getattr(u, f) for u in units]) for f in ("session", "start", "end", "hours")),
            np.concatenate([u.odd for u in units]) if units else np.zeros((0, ncol)),
        )
        bounds = BoundaryStates(
            np.concatenate(kept["positions"]) if units else np.zeros(0, np.int64),
            np.concatenate(kept["state_index"]) if units else np.zeros(0, np.int32),
            offset,
        )
        return TrainStates(bounds, pool / 3600.0, units=merged)
    sess = np.concatenate(kept["sess"])
    order = np.argsort(sess, kind="stable")  # chunks hold whole sessions, each sorted by state_index
    sess, weights = sess[order], np.concatenate(kept["weights"])[order]
    codes = np.concatenate(kept["codes"])[order]
    pool = odd.odd_hours(np.zeros(len(sess), np.int64), 1, codes, weights)[0]
    state_index = np.concatenate(kept["state_index"])[order]
    return TrainStates(state_index, pool, sess=sess, weights=weights, codes=codes)


def _contains(big: ladder.Rung, small: ladder.Rung) -> bool:
    """Every state range of ``small`` lies inside a range of ``big`` (global state indices)."""
    b = big.table.set_index("unit")
    s = small.table
    if not set(s["unit"]) <= set(b.index):
        return False
    bb = b.loc[s["unit"]]
    return bool(
        (
            (bb["start"].to_numpy() <= s["start"].to_numpy()) & (s["end"].to_numpy() <= bb["end"].to_numpy())
        ).all()
    )


class LadderReader(Reader):
    """The finished ladder: each rung's training segments, the val/test sessions, the ladder table."""

    @property
    def source(self) -> Path:
        return Path(self.summary["source"])

    @property
    def rungs(self) -> list[str]:
        return list(self.summary["rungs"])

    def rung(self, name: str) -> pd.DataFrame:
        """The training segments of rung ``name`` (session_id, start, end, hours)."""
        from e2e_scale.geo import ladder

        return ladder.load_rung(self.path, name)

    def curated(self) -> dict[str, dict]:
        """The curated rungs by name: natural rung, scenario, hours and the action's hours (see build)."""
        return dict(self.summary.get("curated", {}))

    def held_out(self, split: str) -> pd.DataFrame:
        """The sessions of ``val`` or ``test`` (session_id, cluster, hours)."""
        if split not in ("val", "test"):
            raise UserError(f"make-splits holds val and test sessions, not '{split}'")
        return pd.read_parquet(self.path / f"{split}.parquet")

    def table(self) -> pd.DataFrame:
        from e2e_scale.geo import ladder

        return pd.read_parquet(self.path / ladder.LADDER_TABLE)


class MakeSplits(Stage):
    name = "make-splits"
    help = "cumulative, nested training splits in powers of two"
    schema_version = 3  # 3: a ladder of nested cluster rungs, nominal and achieved hours, unknown ODD share
    inputs = (Input("split"), Input("label", when=_has_curated))
    reader = LadderReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        subset = to_container(cfg.ladder)
        subset.pop("curated", None)  # without curated rungs: the key the ladder alone always had
        entries = curated_entries(cfg)
        if entries:
            subset["curated"] = [list(e) for e in entries]
        return cfg.run_name, {"ladder": subset}

    def check(self, cfg: DictConfig) -> None:
        check_config(cfg)

    def run(self, cfg: DictConfig) -> Path:
        sizes = check_config(cfg)
        overrides = task_overrides()
        split = registry.read("split", cfg, overrides)
        label = registry.read("label", cfg, overrides) if _has_curated(cfg) else None
        built = run_stage(cfg, "make-splits", lambda c, art, tmp: build(c, art, tmp, split, sizes, label))
        out, summary = built.path, built.summary
        for name in summary["rungs"]:
            log.info("rung %-7s %9.4f h  TV %s", name, summary["hours"][name], summary["tv"][name])
        for name in summary.get("curated_rungs", []):
            log.info("curated rung %s %9.4f h", name, summary["hours"][name])
        log.info(
            "make-splits: %d nested rungs from a %.3f h train pool; val %.3f h, test %.3f h -> %s",
            len(summary["rungs"]),
            summary["train_pool_hours"],
            summary["val_hours"],
            summary["test_hours"],
            out,
        )
        return out


STAGE = MakeSplits()
