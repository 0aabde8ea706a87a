"""The label artifact from every task's result: the label table, voted actions, quality tables, statistics,
the per-map topology table (imputed lateral links, dropped references) and ``report.md``.

Kept out of the stage module so the stage stays thin; every function here is a pure function of the
results and the config's label section.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from e2e_scale.labeling import quality
from e2e_scale.labeling.io import LABELS_FILE, ROW_GROUP_ROWS, labels_table, write_labels
from e2e_scale.labeling.params import ACTIONS, LANE_KEEP
from e2e_scale.labeling.run import NO_MAP_REASON, add_counts, new_counts, unlabelled

ACTIONS_FILE = "actions.parquet"
TURN_QUALITY = "turn_quality.parquet"
TURN_ALIGNMENT = "turn_alignment.parquet"
SPEED = "speed_distribution.parquet"
DISTANCE = "action_distance_distribution.parquet"
MAP_PROBLEMS = "map_problems.parquet"
MAP_TOPOLOGY = "map_topology.parquet"
HEADING_CHECK = "heading_check.parquet"
REPORT = "report.md"
VALUE_SAMPLE = 10_000  # figures per reason category and chunk kept for the report's medians
TOPOLOGY_COLUMNS = ["map_id", "lanes", "imputed_lateral", "dropped_references", "oncoming"]


class LabelStats:
    """The label table's figures (counts, action mixes, reasons, histograms) from its chunks, in table
    order: the summary of the whole table without holding it."""

    def __init__(self) -> None:
        self.states = self.labelled = self.frames = self.frames_labelled = 0
        self.without_map = 0
        self.sessions_without_map: set[str] = set()
        self.actions = dict.fromkeys(ACTIONS, 0)
        self.actions_any_fork = dict.fromkeys(ACTIONS, 0)
        self.reasons: dict[str, int] = {}  # in order of first appearance, as value_counts sees them
        self.categories: dict[str, int] = {}  # unlabelled states per reason category
        self.values: dict[str, list[float]] = {}  # ... and their figures (a sample per chunk)
        self.speed = quality.StreamHistogram(10.0)
        self.distance = quality.StreamHistogram(2.0)

    def add(self, labels: pd.DataFrame) -> None:
        done = labels[labels["status"] == "labelled"]
        frames = labels["frame"].to_numpy(bool)
        self.states += len(labels)
        self.labelled += len(done)
        self.frames += int(frames.sum())
        self.frames_labelled += int((labels["status"].to_numpy()[frames] == "labelled").sum())
        no_map = labels["reason"] == NO_MAP_REASON
        self.without_map += int(no_map.sum())
        self.sessions_without_map.update(labels.loc[no_map, "session_id"].unique())
        for counts, column in ((self.actions, "action"), (self.actions_any_fork, "action_any_fork")):
            for a, n in done[column].value_counts(sort=False).items():
                counts[a] = counts.get(a, 0) + int(n)
        off = labels[labels["status"] == "unlabelled"]
        for r, n in off["reason"].value_counts(sort=False).items():
            self.reasons[r] = self.reasons.get(r, 0) + int(n)
        for c, g in off.groupby("reason_category", sort=False):
            self.categories[c] = self.categories.get(c, 0) + len(g)
            v = g["reason_value"].to_numpy(float)
            self.values.setdefault(c, []).extend(v[np.isfinite(v)][:VALUE_SAMPLE].tolist())
        self.speed.add(done["speed_mps"].to_numpy(float) * 3.6)
        self.distance.add(done["action_distance_m"].to_numpy(float))

    def mix(self, counts: dict[str, int]) -> dict[str, float]:
        """:func:`quality.action_mix` of the whole table."""
        n = max(self.labelled, 1)
        return {a: round(float(counts.get(a, 0) / n), 4) for a in ACTIONS}

    def reason_counts(self) -> pd.Series:
        """``value_counts`` of the unlabelled rows' reasons (the same order)."""
        return pd.Series(self.reasons, dtype="int64").sort_values(ascending=False, kind="stable")


def write_labels_stream(chunks: Iterable[pd.DataFrame], path: Path) -> LabelStats:
    """``labels.parquet`` from its chunks in table order, in row groups of :data:`ROW_GROUP_ROWS` (as one
    ``write_labels`` of the whole table writes them); the figures of the table on the way."""
    stats = LabelStats()
    writer: pq.ParquetWriter | None = None
    buffer: list[pa.Table] = []
    buffered = 0

    def flush(final: bool) -> None:
        nonlocal buffer, buffered
        table = pa.concat_tables(buffer) if buffer else None
        while table is not None and (table.num_rows >= ROW_GROUP_ROWS or (final and table.num_rows)):
            writer.write_table(table.slice(0, ROW_GROUP_ROWS), row_group_size=ROW_GROUP_ROWS)
            table = table.slice(ROW_GROUP_ROWS)
        buffer = [table] if table is not None and table.num_rows else []
        buffered = sum(t.num_rows for t in buffer)

    try:
        for df in chunks:
            if not len(df):
                continue
            df = df.assign(frame=df["frame"].astype(bool))
            stats.add(df)
            table = labels_table(df)
            if writer is None:
                writer = pq.ParquetWriter(path, table.schema)
            buffer.append(table.replace_schema_metadata(writer.schema.metadata))
            buffered += table.num_rows
            if buffered >= ROW_GROUP_ROWS:
                flush(False)
        if writer is None:  # no state at all: the empty table, as write_labels writes it
            empty = unlabelled("", np.zeros(0, int), "")
            empty["frame"] = empty["frame"].astype(bool)
            write_labels(empty, path)
        else:
            flush(True)
    finally:
        if writer is not None:
            writer.close()
    return stats


def write_artifact(
    lab,
    out: Path,
    source: Path,
    labels: Iterable[pd.DataFrame],
    results: list[tuple],
    n_sessions: int,
) -> tuple[dict, dict]:
    """Write the label artifact's files from every task's result, in unit order (however the units were
    cut); ``labels`` is the label table in chunks, in (session, state) order; ``lab`` is the config's
    label section. Returns (counts, summary) for the manifest."""
    voted_all, turn_q, problems, topo, checks = [], [], [], [], []
    counts = new_counts()
    seen_maps: set[str] = set()
    for map_id, (_t, v, q, pr, c, tp, ch) in results:
        voted_all += v
        turn_q += q
        checks += ch
        if map_id not in seen_maps:  # every task of a map reports the map's problems and topology
            problems += pr
            if tp:
                topo.append(tp)
            seen_maps.add(map_id)
        add_counts(counts, c)
    stats = write_labels_stream(labels, out / LABELS_FILE)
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
    by_bin = quality.alignment_by_bin(tq, float(lab.turn_angle_bin_deg))
    by_bin.to_parquet(out / TURN_ALIGNMENT, index=False)
    pd.DataFrame(problems, columns=["map_id", "lane_id", "problem"]).to_parquet(
        out / MAP_PROBLEMS, index=False
    )
    topology = pd.DataFrame(topo, columns=TOPOLOGY_COLUMNS)
    topology.to_parquet(out / MAP_TOPOLOGY, index=False)
    heading = pd.DataFrame(checks, columns=quality.HEADING_COLUMNS)
    heading.to_parquet(out / HEADING_CHECK, index=False)
    speed, dist = stats.speed.table("kph"), stats.distance.table("m")
    speed.to_parquet(out / SPEED, index=False)
    dist.to_parquet(out / DISTANCE, index=False)
    quality.bar_figure(
        speed,
        "bin_lo_kph",
        "share",
        "speed [km/h]",
        "Speed distribution (labelled states)",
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
    reasons = stats.reason_counts()
    agreement = float(tq["match"].astype(bool).mean()) if len(tq) else None
    events = int(heading["heading_events"].sum()) if len(heading) else 0
    summary = {
        "source": str(source),
        "state_rate_hz": float(lab.state_rate_hz),
        "states": stats.states,
        "states_labelled": stats.labelled,
        "frames": stats.frames,
        "frames_labelled": stats.frames_labelled,
        "frames_unlabelled": stats.frames - stats.frames_labelled,
        "states_without_map": stats.without_map,
        "sessions_without_map": len(stats.sessions_without_map),
        "action_mix": stats.mix(stats.actions),
        "action_counts": {a: stats.actions.get(a, 0) for a in ACTIONS},
        "voted_actions": {a: int((voted["action"] == a).sum()) for a in ACTIONS if a != LANE_KEEP},
        # the paper's definition, every fork a turn: what label.min_turn_deg changes
        "min_turn_deg": float(lab.min_turn_deg),
        "action_mix_any_fork": stats.mix(stats.actions_any_fork),
        "action_counts_any_fork": {a: stats.actions_any_fork.get(a, 0) for a in ACTIONS},
        "voted_actions_any_fork": {a: int(n) for a, n in counts["voted_any_fork"].items()},
        "undecided_turns": counts["undecided_turns"],
        "turn_angle_agreement": None if agreement is None else round(agreement, 4),
        "turns_checked": len(tq),
        "unlabelled_reasons": {str(k): int(v) for k, v in reasons.items()},
        "unlabelled_categories": dict(sorted(stats.categories.items(), key=lambda kv: -kv[1])),
        "reason_value_median": {c: round(float(np.median(v)), 3) for c, v in stats.values.items() if len(v)},
        "heading_rejected_turns": counts.get("heading_rejected_turns", 0),
        "map_problems": len(problems),
        "imputed_lateral_links": int(topology["imputed_lateral"].sum()),
        "dropped_references": int(topology["dropped_references"].sum()),
        "heading_events": events,
        "heading_events_lane_keep": int(heading["events_lane_keep"].sum()) if len(heading) else 0,
        "turns_small_heading_change": int(heading["turns_small_change"].sum()) if len(heading) else 0,
        "snapshots": counts["snapshots"],
        "unmatched_snapshots": counts["unmatched_snapshots"],
    }
    (out / REPORT).write_text(render_report(summary, tq, problems, topology, heading))
    counts_out = {
        "states": stats.states,
        "states_labelled": stats.labelled,
        "frames": stats.frames,
        "frames_labelled": summary["frames_labelled"],
        "actions": len(voted),
        "sessions": n_sessions,
    }
    return counts_out, summary


def render_report(
    summary: dict, tq: pd.DataFrame, problems: list[dict], topology: pd.DataFrame, heading: pd.DataFrame
) -> str:
    """``report.md`` of the label artifact."""
    lines = [
        f"# Action labels of `{summary['source']}`",
        "",
        f"{summary['states_labelled']} of {summary['states']} ego states labelled (at "
        f"{summary['state_rate_hz']:g} Hz, plus every camera frame's state); "
        f"{summary['frames_labelled']} of {summary['frames']} camera frames labelled; "
        f"{summary['sessions_without_map']} session(s) without a map "
        f"({summary['states_without_map']} states `unlabelled: no map`); "
        f"{summary['snapshots']} snapshots, {summary['unmatched_snapshots']} without a matching anchor path; "
        f"{summary['undecided_turns']} places where the map cannot tell a turn from a bend (their states "
        "unlabelled).",
        "",
        "## Action mix (labelled states)",
        "",
        f"With `label.min_turn_deg` = {summary['min_turn_deg']:g}° a fork successor turning less is lane "
        'keeping; the paper calls every fork a turn ("multiple outgoing longitudinal edges"). Both:',
        "",
        "| action | states | share | states, every fork a turn | share, every fork a turn "
        "| voted actions | voted, every fork a turn |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {a} | {summary['action_counts'][a]} | {summary['action_mix'][a]:.2%} "
        f"| {summary['action_counts_any_fork'][a]} | {summary['action_mix_any_fork'][a]:.2%} "
        f"| {summary['voted_actions'].get(a, '–')} | {summary['voted_actions_any_fork'].get(a, '–')} |"
        for a in ACTIONS
    ]
    lines += _yield_section(summary)
    lines += ["", "## Unlabelled states by reason", ""]
    if summary["unlabelled_reasons"]:
        lines += ["| reason | states |", "|---|---:|"]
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
    lines += _heading_section(heading)
    lines += [
        "## Map topology",
        "",
        "Lateral links imputed between same-direction lanes running side by side where the map had none "
        "(one per lane side), references to lanes the map does not hold (a crop) dropped, neighbour links "
        "to oncoming lanes dropped:",
        "",
    ]
    if len(topology):
        lines += ["| map | lanes | imputed lateral links | dropped references | oncoming links dropped |"]
        lines += ["|---|---:|---:|---:|---:|"]
        lines += [
            f"| {r.map_id} | {r.lanes} | {r.imputed_lateral} | {r.dropped_references} | {r.oncoming} |"
            for r in topology.itertuples(index=False)
        ]
    else:
        lines.append("No maps read.")
    lines += ["", "## Map problems", ""]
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


def _yield_section(summary: dict) -> list[str]:
    """The yield: labelled states per action type and unlabelled ones per reason category."""
    from e2e_scale.labeling import reasons

    n = max(summary["states"], 1)
    lines = [
        "",
        "## Yield",
        "",
        f"{summary['states_labelled']} of {summary['states']} states labelled "
        f"({summary['states_labelled'] / n:.1%}); {summary['heading_rejected_turns']} voted turns the driven "
        "heading change contradicts (their states unlabelled).",
        "",
        "| action | labelled states | share of all states |",
        "|---|---:|---:|",
    ]
    lines += [
        f"| {a} | {summary['action_counts'][a]} | {summary['action_counts'][a] / n:.2%} |" for a in ACTIONS
    ]
    lines += ["", "| reason category | reason | states | share of all states | median value | unit |"]
    lines += ["|---|---|---:|---:|---:|---|"]
    for c, k in summary["unlabelled_categories"].items():
        text, unit = reasons.TEXT.get(c, (c, ""))
        med = summary["reason_value_median"].get(c)
        lines.append(f"| {c} | {text} | {k} | {k / n:.2%} | {'–' if med is None else f'{med:g}'} | {unit} |")
    return lines


def _heading_section(heading: pd.DataFrame) -> list[str]:
    """The heading-change disagreement table: where a map-free detector and the labels disagree."""
    lines = [
        "## Labels against a map-free heading-change detector",
        "",
        "A heading event is where the ego's heading changes by at least `label.heading_check_large_deg` "
        "within `label.heading_check_window_m` of driving; states whose horizon reaches one should see a "
        "turn (events labelled lane keep: a missed junction turn, or a road bend, which is lane keeping by "
        "definition); a labelled turn should change the heading by `label.heading_check_small_deg` at "
        "least. Table: `heading_check.parquet`.",
        "",
    ]
    if not len(heading):
        return [*lines, "No session checked.", ""]
    total = heading[quality.HEADING_COLUMNS[1:]].sum()
    lines += [
        "| session | states labelled | heading events | labelled turn | labelled lane keep | turns "
        "| turns, small heading change | states disagreeing |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    shown = heading.sort_values(["states_disagreeing", "session_id"], ascending=[False, True]).head(100)
    for r in shown.itertuples(index=False):
        lines.append(
            f"| {r.session_id} | {r.states_labelled} | {r.heading_events} | {r.events_labelled_turn} "
            f"| {r.events_lane_keep} | {r.turns} | {r.turns_small_change} | {r.states_disagreeing} |"
        )
    lines.append(
        f"| all {len(heading)} | {total['states_labelled']} | {total['heading_events']} "
        f"| {total['events_labelled_turn']} | {total['events_lane_keep']} | {total['turns']} "
        f"| {total['turns_small_change']} | {total['states_disagreeing']} |"
    )
    return [*lines, ""]
