"""`e2e-scale label`: action labels from vector maps and the ego's own future path (paper §3.3, appendix).

Reads the log folder the validate artifact checked (its manifest summary's ``source``) and labels every
camera frame: ``labels.parquet`` (the contract, see :mod:`e2e_scale.labeling.io`), the voted actions per
session, the turn-angle quality check and the appendix's statistics. Frames of sessions validate
quarantined, frames off the map or too close to the session's end, maps without lanes or with dangling
references: each is ``unlabelled`` with its reason, never given a made-up label.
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
    from e2e_scale.labeling.graph import LaneGraph
    from e2e_scale.labeling.params import LabelParams
from e2e_scale.logs import io
from e2e_scale.stages import registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages._shards import Plan, Units, run_sharded
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)

ACTIONS_FILE = "actions.parquet"
TURN_QUALITY = "turn_quality.parquet"
TURN_ALIGNMENT = "turn_alignment.parquet"
SPEED = "speed_distribution.parquet"
DISTANCE = "action_distance_distribution.parquet"
MAP_PROBLEMS = "map_problems.parquet"
REPORT = "report.md"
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


def label_map(
    source: Path,
    map_id: str,
    ego: pd.DataFrame,
    frames: dict[str, np.ndarray],
    p: LabelParams,
    tolerance_deg: float,
) -> tuple[list[pd.DataFrame], list[pd.DataFrame], list[pd.DataFrame], list[dict], dict]:
    """Label every session of one map: (frame tables, voted actions, turn quality, map problems, counts)."""
    from e2e_scale.labeling import quality
    from e2e_scale.labeling.actions import label_session
    from e2e_scale.labeling.graph import lane_graph_from_vector_map
    from e2e_scale.labeling.params import ACTIONS, TURN

    path = io.map_file(source, map_id)
    graph: LaneGraph | None = None
    problem = ""
    if not path.is_file():
        problem = f"map file {path} is missing"
    else:
        try:
            graph = lane_graph_from_vector_map(io.load_vector_map(path))
        except Exception as err:  # a corrupt protobuf: the map's frames are unlabelled, the rest go on
            problem = f"map file {path} cannot be read ({type(err).__name__}: {err})"
        if graph is not None and len(graph) == 0:
            problem = f"map {map_id} has no lanes"
    problems = [{"map_id": map_id, "lane_id": "", "problem": problem}] if problem else []
    if graph is not None:
        problems += [{"map_id": map_id, **pr} for pr in graph.problems]
    tables, voted_all, turn_q = [], [], []
    counts: dict = {"snapshots": 0, "unmatched_snapshots": 0, "voted_any_fork": dict.fromkeys(ACTIONS[1:], 0)}
    for sid, e in ego.groupby("session_id", sort=False):
        if sid not in frames:
            continue
        e = e.sort_values("state_index", kind="stable")
        states = e["state_index"].to_numpy()
        want = frames[sid]
        pos = np.searchsorted(states, want)
        found = (pos < len(states)) & (states[np.minimum(pos, len(states) - 1)] == want)
        table, voted, c = label_session(
            graph,
            e["timestamp_s"].to_numpy(float),
            e["x"].to_numpy(float),
            e["y"].to_numpy(float),
            e["heading"].to_numpy(float),
            pos[found],
            p,
            problem,
        )
        _add_counts(counts, c)
        table["session_id"] = sid
        table["state_index"] = want[found]
        table["speed_mps"] = e["speed_mps"].to_numpy(float)[pos[found]]
        if (~found).any():
            table = pd.concat(
                [table, _unlabelled(sid, want[~found], "frame has no ego state")], ignore_index=True
            )
        tables.append(table)
        if len(voted) and graph is not None:
            q = quality.turn_alignment(graph, voted[voted["action"] == TURN], tolerance_deg)
            q.insert(0, "session_id", sid)
            turn_q.append(q)
            voted = voted.assign(
                session_id=sid,
                from_lane=[graph.ids[i] for i in voted["from_lane"]],
                lane=[graph.ids[i] for i in voted["lane"]],
                after=[graph.ids[i] if i >= 0 else "" for i in voted["after"]],
            )
            voted_all.append(voted)
    return tables, voted_all, turn_q, problems, counts


def _add_counts(total: dict, part: dict) -> None:
    """Add a session's (or a task's) counts into ``total`` (numbers, and dicts of numbers by key)."""
    for k, v in total.items():
        if isinstance(v, dict):
            for a in v:
                v[a] += part[k].get(a, 0)
        else:
            total[k] = v + part[k]


def _unlabelled(sid: str, states: np.ndarray, reason: str) -> pd.DataFrame:
    from e2e_scale.labeling.params import LANE_KEEP

    return pd.DataFrame(
        {
            "session_id": sid,
            "state_index": np.asarray(states, dtype=np.int64),
            "status": "unlabelled",
            "reason": reason,
            "action": LANE_KEEP,
            "action_distance_m": np.nan,
            "action_angle_deg": np.nan,
            "lane_sequence_id": "",
            "match_score": np.nan,
            "action_any_fork": LANE_KEEP,
        }
    )


def _label_map_task(args: tuple) -> tuple:
    return args[1], label_map(*args)  # (map id, its result): finish keeps one copy of each map's problems


def plan(cfg: DictConfig, artifact: Artifact, validated: Reader, source: Path) -> Plan:
    """Every (map, session) of the usable sessions as a unit, maps in order, sessions as driven on them.

    A task labels a run of one map's sessions with one lane graph; its weight is the session's ego states.
    """
    p: LabelParams = OmegaConf.to_object(cfg.label)  # the schema node is the library's LabelParams
    tolerance = float(cfg.label.turn_angle_tolerance_deg)
    verdicts = validated.sessions()
    frames_tab = io.read_table(source, "frames.parquet", columns=["session_id", "state_index"])
    frames_tab = frames_tab.drop_duplicates().sort_values(["session_id", "state_index"], kind="stable")
    ok = set(verdicts.loc[verdicts["status"] == "ok", "session_id"])
    why = dict(zip(verdicts["session_id"], verdicts["reason"], strict=True))
    frames = {
        sid: g["state_index"].to_numpy(np.int64) for sid, g in frames_tab.groupby("session_id", sort=False)
    }
    ids = io.read_table(source, "ego_states.parquet", columns=["session_id", "map_id"])
    ids = ids[ids["session_id"].isin(ok)]
    missing = sorted(set(frames) & ok - set(ids["session_id"].unique()))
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
        out = []
        for span in spans:
            sids = [sessions[i] for i in span]
            g = ego[(ego["map_id"] == maps[span.start]) & ego["session_id"].isin(sids)]
            out.append(
                (source, maps[span.start], g, {s: frames[s] for s in sids if s in frames}, p, tolerance)
            )
        return out

    def finish(results: list[tuple], out: Path) -> BuildResult:
        tables = [
            _unlabelled(sid, st, f"session quarantined by validate: {why.get(sid) or 'not in its verdicts'}")
            for sid, st in frames.items()
            if sid not in ok
        ]
        tables += [_unlabelled(sid, frames[sid], "session has no ego states") for sid in missing]
        return write_artifact(cfg, out, source, tables, results, len(frames))

    return Plan(
        units=Units(weights=pairs["n"].tolist(), keys=maps, sizes=[1] * len(pairs)),
        tasks=tasks,
        work=_label_map_task,
        finish=finish,
        workers=int(cfg.label.workers),
        desc="label sessions",
    )


def write_artifact(
    cfg: DictConfig,
    out: Path,
    source: Path,
    tables: list[pd.DataFrame],
    results: list[tuple],
    n_sessions: int,
) -> BuildResult:
    """The label artifact from every task's result, in unit order (however the units were cut)."""
    from e2e_scale.labeling import quality
    from e2e_scale.labeling.io import LABELS_FILE, write_labels
    from e2e_scale.labeling.params import ACTIONS, LANE_KEEP

    voted_all, turn_q, problems = [], [], []
    counts: dict = {"snapshots": 0, "unmatched_snapshots": 0, "voted_any_fork": dict.fromkeys(ACTIONS[1:], 0)}
    seen_maps: set[str] = set()
    for map_id, (t, v, q, pr, c) in results:
        tables += t
        voted_all += v
        turn_q += q
        if map_id not in seen_maps:  # every task of a map reports the map's problems
            problems += pr
            seen_maps.add(map_id)
        _add_counts(counts, c)
    labels = pd.concat(tables, ignore_index=True) if tables else _unlabelled("", np.zeros(0, int), "")
    labels = labels.sort_values(["session_id", "state_index"], kind="stable").reset_index(drop=True)
    write_labels(labels, out / LABELS_FILE)
    act_cols = [
        "session_id",
        "action",
        "position_m",
        "angle_deg",
        "votes",
        "voters",
        "from_lane",
        "lane",
        "after",
    ]
    voted = pd.concat(voted_all, ignore_index=True)[act_cols] if voted_all else pd.DataFrame(columns=act_cols)
    voted.to_parquet(out / ACTIONS_FILE, index=False)
    tq = pd.concat(turn_q, ignore_index=True) if turn_q else quality.turn_alignment(None, voted.iloc[:0], 0.0)
    tq.to_parquet(out / TURN_QUALITY, index=False)
    by_bin = quality.alignment_by_bin(tq, float(cfg.label.turn_angle_bin_deg))
    by_bin.to_parquet(out / TURN_ALIGNMENT, index=False)
    pd.DataFrame(problems, columns=["map_id", "lane_id", "problem"]).to_parquet(
        out / MAP_PROBLEMS, index=False
    )
    done = labels[labels["status"] == "labelled"]
    speed = (
        quality.histogram(done["speed_mps"].to_numpy(float) * 3.6, 10.0, "kph")
        if len(done)
        else (quality.histogram(np.zeros(0), 10.0, "kph"))
    )
    dist = quality.histogram(done["action_distance_m"].to_numpy(float), 2.0, "m")
    speed.to_parquet(out / SPEED, index=False)
    dist.to_parquet(out / DISTANCE, index=False)
    quality.bar_figure(
        speed,
        "bin_lo_kph",
        "share",
        "speed [km/h]",
        "Speed distribution (labelled frames)",
        out / "speed_distribution.png",
    )
    quality.bar_figure(
        dist,
        "bin_lo_m",
        "count",
        "action distance [m]",
        "Distance to the action",
        out / "action_distance_distribution.png",
    )
    quality.bar_figure(
        by_bin,
        "bin_lo_deg",
        "match_rate",
        "|turn angle| [deg]",
        "Turn angle alignment: local against global",
        out / "turn_alignment.png",
    )
    reasons = labels.loc[labels["status"] == "unlabelled", "reason"].value_counts()
    agreement = float(tq["match"].astype(bool).mean()) if len(tq) else None
    summary = {
        "source": str(source),
        "frames": len(labels),
        "frames_labelled": len(done),
        "frames_unlabelled": int(len(labels) - len(done)),
        "action_mix": quality.action_mix(labels),
        "action_counts": {a: int((done["action"] == a).sum()) for a in ACTIONS},
        "voted_actions": {a: int((voted["action"] == a).sum()) for a in ACTIONS if a != LANE_KEEP},
        # the paper's definition, every fork a turn: what label.min_turn_deg changes
        "min_turn_deg": float(cfg.label.min_turn_deg),
        "action_mix_any_fork": quality.action_mix(labels, "action_any_fork"),
        "action_counts_any_fork": {a: int((done["action_any_fork"] == a).sum()) for a in ACTIONS},
        "voted_actions_any_fork": {a: int(n) for a, n in counts["voted_any_fork"].items()},
        "turn_angle_agreement": None if agreement is None else round(agreement, 4),
        "turns_checked": len(tq),
        "unlabelled_reasons": {str(k): int(v) for k, v in reasons.items()},
        "map_problems": len(problems),
        "snapshots": counts["snapshots"],
        "unmatched_snapshots": counts["unmatched_snapshots"],
    }
    (out / REPORT).write_text(render_report(summary, tq, problems))
    return BuildResult(
        counts={
            "frames": len(labels),
            "frames_labelled": len(done),
            "actions": len(voted),
            "sessions": n_sessions,
        },
        summary=summary,
    )


def render_report(summary: dict, tq: pd.DataFrame, problems: list[dict]) -> str:
    from e2e_scale.labeling.params import ACTIONS

    lines = [
        f"# Action labels of `{summary['source']}`",
        "",
        f"{summary['frames_labelled']} of {summary['frames']} frames labelled; "
        f"{summary['snapshots']} snapshots, {summary['unmatched_snapshots']} without a matching anchor path.",
        "",
        "## Action mix (labelled frames)",
        "",
        f"With `label.min_turn_deg` = {summary['min_turn_deg']:g}° a fork successor turning less is lane "
        'keeping; the paper calls every fork a turn ("multiple outgoing longitudinal edges"). Both:',
        "",
        "| action | frames | share | frames, every fork a turn | share, every fork a turn "
        "| voted actions | voted, every fork a turn |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {a} | {summary['action_counts'][a]} | {summary['action_mix'][a]:.2%} "
        f"| {summary['action_counts_any_fork'][a]} | {summary['action_mix_any_fork'][a]:.2%} "
        f"| {summary['voted_actions'].get(a, '–')} | {summary['voted_actions_any_fork'].get(a, '–')} |"
        for a in ACTIONS
    ]
    lines += ["", "## Unlabelled frames by reason", ""]
    if summary["unlabelled_reasons"]:
        lines += ["| reason | frames |", "|---|---:|"]
        lines += [f"| {r.replace('|', '/')} | {n} |" for r, n in summary["unlabelled_reasons"].items()]
    else:
        lines.append("None.")
    agreement = summary["turn_angle_agreement"]
    lines += [
        "",
        "## Turn angle alignment (local tangents against whole-lanelet chords)",
        "",
        f"{summary['turns_checked']} voted turns; agreement "
        + ("n/a" if agreement is None else f"{agreement:.1%}")
        + ". Table by angle bin: `turn_alignment.parquet`, figure `turn_alignment.png`.",
        "",
    ]
    bad = tq[~tq["match"].astype(bool)] if len(tq) else tq
    if len(bad):
        lines += [
            "Mismatches:",
            "",
            "| session | position [m] | local [deg] | global [deg] | turn lane |",
            "|---|---:|---:|---:|---|",
        ]
        lines += [
            f"| {r.session_id} | {r.position_m:.1f} | {r.local_deg:.1f} | {r.global_deg:.1f} "
            f"| {r.turn_lane} |"
            for r in bad.head(200).itertuples(index=False)
        ]
        lines.append("")
    lines += ["## Map problems", ""]
    if problems:
        lines += ["| map | lane | problem |", "|---|---|---|"]
        lines += [f"| {p['map_id']} | {p['lane_id']} | {p['problem']} |" for p in problems[:200]]
    else:
        lines.append("None.")
    lines += [
        "",
        "Statistics: `speed_distribution.*` (10 km/h bins), `action_distance_distribution.*` (2 m bins).",
        "",
    ]
    return "\n".join(lines)


class LabelReader(Reader):
    """The finished labels: one row per frame (action type, distance ahead, angle, status and reason)."""

    def labels(self) -> pd.DataFrame:
        from e2e_scale.labeling.io import LABELS_FILE, load_labels

        return load_labels(self.path / LABELS_FILE)


class Label(Stage):
    name = "label"
    help = "action labels (lane keep/change, turn) from vector maps"
    schema_version = 2  # 2: the action mix with every fork a turn beside min_turn_deg's (#13.8)
    inputs = (Input("validate"),)
    reader = LabelReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        return cfg.run_name, section(cfg.label, exclude=("workers",))  # workers do not change the labels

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
            "label: %d of %d frames labelled, mix %s, turn-angle agreement %s, unlabelled %s -> %s",
            s["frames_labelled"],
            s["frames"],
            s["action_mix"],
            s["turn_angle_agreement"],
            s["unlabelled_reasons"],
            out,
        )
        return out


STAGE = Label()
