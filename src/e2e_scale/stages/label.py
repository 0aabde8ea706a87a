"""`e2e-scale label`: action labels from vector maps and the ego's own future path (paper §3.3, appendix).

Reads the log folder the validate artifact checked (its manifest summary's ``source``) and labels its ego
states at ``label.state_rate_hz`` and every camera frame's state: ``labels.parquet`` (the contract, see
:mod:`e2e_scale.labeling.io`), the voted actions per session, the quality checks and the appendix's
statistics (:mod:`e2e_scale.labeling.report`). States of sessions validate quarantined, of sessions without
a map, off the map or too close to the session's end, of unreadable maps or maps without lanes: each is
``unlabelled`` with its reason, never given a made-up label. The work per map is
:func:`e2e_scale.labeling.run.label_map`; this module plans it and writes the artifact.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError

if TYPE_CHECKING:
    from e2e_scale.labeling.params import LabelParams
from e2e_scale.logs import io
from e2e_scale.stages import registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages._shards import Plan, Units, run_sharded
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)

FRAMES_TABLE = "frames.parquet"
EGO_COLUMNS = ["session_id", "state_index", "timestamp_s", "x", "y", "heading", "speed_mps", "map_id"]


def check_config(cfg: DictConfig) -> None:
    lab = cfg.label
    if lab.horizon_s <= 0 or lab.window_m <= 0 or lab.snapshot_spacing_m <= 0:
        raise UserError("label: horizon_s, window_m and snapshot_spacing_m must be > 0")
    if lab.start_margin_m + lab.end_margin_m + lab.snapshot_spacing_m > lab.window_m:
        raise UserError(
            "label: window_m must exceed start_margin_m + end_margin_m + snapshot_spacing_m, or some places "
            "are seen by no snapshot"
        )
    if not 0 <= lab.alpha <= 1 or not 0 <= lab.vote_share < 1 or not 0 <= lab.min_score <= 1:
        raise UserError("label: need 0 <= alpha <= 1, 0 <= vote_share < 1 and 0 <= min_score <= 1")
    if lab.top_k < 1 or lab.max_paths < 1 or lab.max_lane_changes < 0 or lab.workers < 1:
        raise UserError("label: need top_k >= 1, max_paths >= 1, max_lane_changes >= 0 and workers >= 1")
    if lab.state_rate_hz <= 0 or lab.heading_check_window_m < 2:
        raise UserError("label: need state_rate_hz > 0 and heading_check_window_m >= 2")


def _label_map_task(args: tuple) -> tuple:
    from e2e_scale.labeling.run import label_map

    return args[1], label_map(*args)  # (map id, its result): finish keeps one copy of each map's problems


def plan(cfg: DictConfig, artifact: Artifact, validated: Reader, source: Path) -> Plan:
    """Every (map, session) of the usable sessions as a unit, maps in order, sessions as driven on them;
    sessions without a map are one more "map" (key ``""``), labelled ``unlabelled: no map``.

    A task labels a run of one map's sessions with one lane graph; its weight is the session's ego states.
    """
    from e2e_scale.labeling.run import unlabelled

    p: LabelParams = OmegaConf.to_object(cfg.label)  # the schema node is the library's LabelParams
    lab = cfg.label
    cache = Path(cfg.paths.root) / "cache" / "lane_graphs" if lab.graph_cache else None
    heading_check = (
        float(lab.heading_check_window_m),
        float(lab.heading_check_large_deg),
        float(lab.heading_check_small_deg),
    )
    verdicts = validated.sessions()
    if (source / FRAMES_TABLE).exists():
        frames_tab = io.read_table(source, FRAMES_TABLE, columns=["session_id", "state_index"])
    else:  # a pose-only log (contract v2): states only
        frames_tab = pd.DataFrame(
            {"session_id": pd.Series(dtype=str), "state_index": pd.Series(dtype="int64")}
        )
    frames_tab = frames_tab.drop_duplicates().sort_values(["session_id", "state_index"], kind="stable")
    ok = set(verdicts.loc[verdicts["status"] == "ok", "session_id"])
    why = dict(zip(verdicts["session_id"], verdicts["reason"], strict=True))
    frames = {
        sid: g["state_index"].to_numpy(np.int64) for sid, g in frames_tab.groupby("session_id", sort=False)
    }
    ids = io.read_table(source, "ego_states.parquet", columns=["session_id", "map_id"])
    ids = ids[ids["session_id"].isin(ok)]
    missing = sorted(set(frames) & ok - set(ids["session_id"].unique()))
    ids = ids.assign(map_id=_map_keys(ids["map_id"]))
    pairs = ids.groupby(["map_id", "session_id"], sort=False, observed=True).size().reset_index(name="n")
    pairs = pairs.sort_values("map_id", kind="stable").reset_index(drop=True)
    maps, sessions = pairs["map_id"].astype(str).tolist(), pairs["session_id"].astype(str).tolist()

    def tasks(spans: list[range], _out: Path) -> list[tuple]:
        wanted = sorted({sessions[i] for span in spans for i in span})
        if not wanted:
            return []
        ego = pd.read_parquet(
            source / "ego_states.parquet", columns=EGO_COLUMNS, filters=[("session_id", "in", wanted)]
        )
        key = _map_keys(ego["map_id"])
        out = []
        for span in spans:
            sids = [sessions[i] for i in span]
            g = ego[(key == maps[span.start]) & ego["session_id"].isin(sids)]
            fr = {s: frames[s] for s in sids if s in frames}
            tol, rate = float(lab.turn_angle_tolerance_deg), float(lab.state_rate_hz)
            out.append((source, maps[span.start], g, fr, p, tol, rate, cache, heading_check))
        return out

    def finish(results: list[tuple], out: Path) -> BuildResult:
        from e2e_scale.labeling.report import write_artifact

        tables = [
            unlabelled(sid, st, f"session quarantined by validate: {why.get(sid) or 'not in its verdicts'}")
            for sid, st in frames.items()
            if sid not in ok
        ]
        tables += [unlabelled(sid, frames[sid], "session has no ego states") for sid in missing]
        counts, summary = write_artifact(lab, out, source, tables, results, len(set(sessions) | set(frames)))
        return BuildResult(counts=counts, summary=summary)

    return Plan(
        units=Units(weights=pairs["n"].tolist(), keys=maps, sizes=[1] * len(pairs)),
        tasks=tasks,
        work=_label_map_task,
        finish=finish,
        workers=int(lab.workers),
        desc="label sessions",
    )


def _map_keys(map_id: pd.Series) -> pd.Series:
    """Map ids as strings, ``""`` (no map) where the log has none (null ``map_id``, contract v2)."""
    from e2e_scale.labeling.run import NO_MAP

    return map_id.astype(object).where(map_id.notna(), NO_MAP).astype(str)


class LabelReader(Reader):
    """The finished labels: one row per frame (action type, distance ahead, angle, status and reason)."""

    def labels(self) -> pd.DataFrame:
        from e2e_scale.labeling.io import LABELS_FILE, load_labels

        return load_labels(self.path / LABELS_FILE)


class Label(Stage):
    name = "label"
    help = "action labels (lane keep/change, turn) from vector maps"
    # 2: the action mix with every fork a turn beside min_turn_deg's (#13.8); 3: ego states at
    # state_rate_hz labelled (a `frame` column), junction and pocket turns, imputed lateral links, the
    # map-topology and heading-check tables (#14)
    schema_version = 3
    inputs = (Input("validate"),)
    reader = LabelReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        # processes and the lane-graph cache do not change the labels
        return cfg.run_name, section(cfg.label, exclude=("workers", "graph_cache"))

    def run(self, cfg: DictConfig) -> Path:
        check_config(cfg)
        overrides = task_overrides()
        validated = registry.read("validate", cfg, overrides)
        source = validated.usable_source()
        out = run_sharded(cfg, "label", lambda c, art: plan(c, art, validated, source))
        if cfg.shard is not None:
            return out  # one part: the merge writes the artifact and its summary
        s = LabelReader(registry.artifact_for("label", cfg, overrides)).summary
        log.info(
            "label: %d of %d states labelled (%d of %d frames), mix %s, turn-angle agreement %s, "
            "imputed lateral links %d, unlabelled %s -> %s",
            s["states_labelled"],
            s["states"],
            s["frames_labelled"],
            s["frames"],
            s["action_mix"],
            s["turn_angle_agreement"],
            s["imputed_lateral_links"],
            s["unlabelled_reasons"],
            out,
        )
        return out


STAGE = Label()
