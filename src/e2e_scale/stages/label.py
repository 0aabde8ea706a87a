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
import shutil
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.ipc
from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError
from e2e_scale.labeling.io import WRITTEN_SCHEMA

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
#: ego states one task labels at most (~10 h at 10 Hz): a worker's memory does not grow with the hours
TASK_STATES = 360_000
#: part files the merge keeps open at once
OPEN_PARTS = 64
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
    if lab.max_paths < 1 or lab.max_lane_changes < 0 or lab.workers < 1:
        raise UserError("label: need max_paths >= 1, max_lane_changes >= 0 and workers >= 1")
    if min(lab.min_margin, lab.junction_slack_m, lab.turn_exit_m) < 0 or lab.heading_tolerance_deg <= 0:
        raise UserError(
            "label: need min_margin, junction_slack_m and turn_exit_m >= 0 and heading_tolerance_deg > 0"
        )
    if lab.state_rate_hz <= 0 or lab.heading_check_window_m < 2:
        raise UserError("label: need state_rate_hz > 0 and heading_check_window_m >= 2")


#: where a task's label tables go until finish streams them into labels.parquet (then removed)
LABEL_PARTS = "label-parts"
#: columns of a task's label tables: the written contract plus what the statistics need
PART_COLUMNS = ["action_any_fork", "speed_mps"]


@dataclass(frozen=True)
class MapTask:
    """A run of one map's sessions: what a worker needs to read its own ego states and frames."""

    source: Path
    map_id: str
    sessions: tuple[str, ...]
    ego_index: io.RowGroups
    frame_index: io.RowGroups | None
    params: Any  # LabelParams
    tolerance_deg: float
    rate_hz: float
    cache: Path | None
    heading_check: tuple[float, float, float]
    out: Path  # the build folder; the tables go to out / part
    part: str  # the task's part file, relative to out


def session_frames(source: Path, sessions: Sequence[str], index: io.RowGroups | None) -> dict:
    """Each session's frame states, unique and sorted (a pose-only log: none)."""
    if index is None:
        return {}
    fr = io.read_sessions(source, FRAMES_TABLE, ["session_id", "state_index"], sessions, index)
    fr = fr.drop_duplicates().sort_values(["session_id", "state_index"], kind="stable")
    return {sid: g["state_index"].to_numpy(np.int64) for sid, g in fr.groupby("session_id", sort=False)}


def _label_map_task(task: MapTask) -> tuple:
    """Label one task's sessions; the state tables go to a part file (one record batch per table), so the
    parent holds only their places, whatever the hours."""
    from e2e_scale.labeling.run import label_map

    ego = io.read_sessions(task.source, "ego_states.parquet", EGO_COLUMNS, task.sessions, task.ego_index)
    ego = ego[(_map_keys(ego["map_id"]) == task.map_id).to_numpy()]
    frames = session_frames(task.source, task.sessions, task.frame_index)
    tables, *rest = label_map(
        task.source,
        task.map_id,
        ego,
        frames,
        task.params,
        task.tolerance_deg,
        task.rate_hz,
        task.cache,
        task.heading_check,
    )
    places = write_part(tables, task.out / task.part)
    return task.map_id, ([(sid, task.part, i) for sid, i in places], *rest)


def part_frame(df: pd.DataFrame) -> pd.DataFrame:
    """A label table with the part files' columns (speed NaN where a table has none)."""
    df = df.assign(frame=df["frame"].astype(bool))
    if "speed_mps" not in df:
        df = df.assign(speed_mps=np.nan)
    return df[[*WRITTEN_SCHEMA.names, *PART_COLUMNS]]


def write_part(tables: list[pd.DataFrame], path: Path) -> list[tuple[str, int]]:
    """Tables as the record batches of one Arrow IPC file; (session, batch) of each, in order."""
    path.parent.mkdir(parents=True, exist_ok=True)
    places: list[tuple[str, int]] = []
    writer = None
    with pa.OSFile(str(path), "wb") as sink:
        for t in tables:
            frame = part_frame(t)
            if not len(frame):
                continue
            batch = pa.RecordBatch.from_pandas(frame, preserve_index=False)
            if writer is None:
                schema = batch.schema
                writer = pa.ipc.new_file(sink, schema)
            writer.write_batch(batch.cast(schema))
            places.append((str(frame["session_id"].iloc[0]), len(places)))
        if writer is not None:
            writer.close()
    return places


def merged_labels(
    out: Path, results: list[tuple], extra: dict[str, list[pd.DataFrame]]
) -> Iterator[pd.DataFrame]:
    """The label table session by session in (session, state) order: the tables of ``extra`` (quarantined
    sessions, sessions without ego states) and of the tasks' part files, each session's pieces in the
    order a whole-table concat had them, sorted stably by state (as the whole table's stable sort)."""
    pieces: dict[str, list[tuple[str, int]]] = {}
    for _map, (places, *_rest) in results:
        for sid, part, i in places:
            pieces.setdefault(sid, []).append((part, i))
    readers: OrderedDict[str, pa.ipc.RecordBatchFileReader] = OrderedDict()

    def batch(part: str, i: int) -> pd.DataFrame:
        if part not in readers:
            if len(readers) >= OPEN_PARTS:
                readers.popitem(last=False)
            readers[part] = pa.ipc.open_file(pa.OSFile(str(out / part)))
        readers.move_to_end(part)
        return readers[part].get_batch(i).to_pandas()

    for sid in sorted(set(pieces) | set(extra)):
        frames = [part_frame(t) for t in extra.get(sid, [])] + [batch(p, i) for p, i in pieces.get(sid, [])]
        df = frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)
        order = np.argsort(df["state_index"].to_numpy(), kind="stable")
        yield df.iloc[order].reset_index(drop=True)
    readers.clear()


def plan(cfg: DictConfig, artifact: Artifact, validated: Reader, source: Path) -> Plan:
    """Every (map, session) of the usable sessions as a unit, maps in order, sessions as driven on them;
    sessions without a map are one more "map" (key ``""``), labelled ``unlabelled: no map``.

    A task labels a run of one map's sessions with one lane graph; its weight is the session's ego states.
    Tasks hold at most :data:`TASK_STATES` ego states and read only their sessions' row groups; their
    tables go to part files that ``finish`` streams into ``labels.parquet``.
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
    ok = set(verdicts.loc[verdicts["status"] == "ok", "session_id"])
    why = dict(zip(verdicts["session_id"], verdicts["reason"], strict=True))
    has_frames = (source / FRAMES_TABLE).exists()  # a pose-only log (contract v2): states only
    frame_index = io.row_groups(source, FRAMES_TABLE) if has_frames else None
    framed = set(frame_index.groups) if frame_index is not None else set()
    ego_index = io.row_groups(source, "ego_states.parquet")
    pairs, seen = [], set()
    for batch in io.scan_table(source, "ego_states.parquet", ["session_id", "map_id"]):
        ids = batch.to_pandas()
        ids = ids[ids["session_id"].isin(ok)]
        seen.update(ids["session_id"].unique())
        ids = ids.assign(map_id=_map_keys(ids["map_id"]))
        pairs.append(ids.groupby(["map_id", "session_id"], sort=False, observed=True).size())
    missing = sorted(framed & ok - seen)
    pairs = (
        pd.concat(pairs).groupby(level=[0, 1], sort=False).sum().reset_index(name="n")
        if pairs
        else pd.DataFrame({"map_id": [], "session_id": [], "n": []})
    )
    pairs = pairs.sort_values("map_id", kind="stable").reset_index(drop=True)
    maps, sessions = pairs["map_id"].astype(str).tolist(), pairs["session_id"].astype(str).tolist()

    def tasks(spans: list[range], out: Path) -> list[MapTask]:
        return [
            MapTask(
                source=source,
                map_id=maps[span.start],
                sessions=tuple(sessions[i] for i in span),
                ego_index=ego_index.subset(sessions[i] for i in span),
                frame_index=None if frame_index is None else frame_index.subset(sessions[i] for i in span),
                params=p,
                tolerance_deg=float(lab.turn_angle_tolerance_deg),
                rate_hz=float(lab.state_rate_hz),
                cache=cache,
                heading_check=heading_check,
                out=out,
                part=f"{LABEL_PARTS}/{span.start:08d}.arrow",
            )
            for span in spans
        ]

    def finish(results: list[tuple], out: Path) -> BuildResult:
        from e2e_scale.labeling.report import write_artifact

        others = sorted((framed - ok) | set(missing))
        frames = session_frames(source, others, frame_index)
        quarantined = "session quarantined by validate: {}"
        extra = {
            sid: [
                unlabelled(
                    sid, st, quarantined.format(why.get(sid) or "not in its verdicts"), category="quarantined"
                )
            ]
            for sid, st in frames.items()
            if sid not in ok
        }
        extra.update(
            {
                sid: [
                    unlabelled(sid, frames[sid], "session has no ego states", category="frame_without_state")
                ]
                for sid in missing
            }
        )
        counts, summary = write_artifact(
            lab, out, source, merged_labels(out, results, extra), results, len(set(sessions) | framed)
        )
        shutil.rmtree(out / LABEL_PARTS, ignore_errors=True)
        return BuildResult(counts=counts, summary=summary)

    return Plan(
        units=Units(weights=pairs["n"].tolist(), keys=maps, sizes=[1] * len(pairs)),
        tasks=tasks,
        work=_label_map_task,
        finish=finish,
        workers=int(lab.workers),
        desc="label sessions",
        max_task_weight=TASK_STATES,
    )


def _map_keys(map_id: pd.Series) -> pd.Series:
    """Map ids as strings, ``""`` (no map) where the log has none (null ``map_id``, contract v2)."""
    from e2e_scale.labeling.run import NO_MAP

    return map_id.astype(object).where(map_id.notna(), NO_MAP).astype(str)


class LabelReader(Reader):
    """The finished labels: one row per frame (action type, distance ahead, angle, status and reason)."""

    def labels(self, sessions: Sequence[str] | None = None, frames_only: bool = False) -> pd.DataFrame:
        """The label table; only ``sessions`` and (``frames_only``) camera frames' states when given."""
        from e2e_scale.labeling.io import LABELS_FILE, load_labels

        return load_labels(self.path / LABELS_FILE, sessions, frames_only)


class Label(Stage):
    name = "label"
    help = "action labels (lane keep/change, turn) from vector maps"
    # 4: ego states labelled at state_rate_hz (a `frame` column) by corridor matching, decided by margin and
    # driven heading; every fork a turn (beside min_turn_deg's mix), junction and pocket turns, imputed
    # lateral links; labels.parquet with match_margin, reason_category and reason_value; the map-topology
    # and heading-check tables; 5: the strip IoU scores the ego against the lane corridor, not its centre line
    schema_version = 5
    inputs = (Input("validate"),)
    reader = LabelReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        # processes and the lane-graph cache do not change the labels
        return cfg.run_name, section(cfg.label, exclude=("workers", "graph_cache"))

    def check(self, cfg: DictConfig) -> None:
        check_config(cfg)

    def run(self, cfg: DictConfig) -> Path:
        self.check(cfg)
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
