"""`e2e-scale validate`: check a log folder against docs/data-format.md and quarantine defective sessions.

The artifact holds ``report.md`` (for people), ``defects.parquet`` (every defect, file and row),
``notes.parquet`` (information that costs nothing: a pose-only log, no maps, lane references dropped from a
map crop) and ``sessions.parquet`` (every session: ``ok`` or ``quarantined`` and why, and its measured
state rate), so later stages read only the sessions that passed and nothing is dropped without a record.
Exit status 1 when the folder is unusable.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale import importers
from e2e_scale.errors import UserError
from e2e_scale.logs import checks, io
from e2e_scale.stages import _logsource, registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages._shards import Plan, Units, run_sharded
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)

REPORT = "report.md"
DEFECTS = "defects.parquet"
NOTES = "notes.parquet"
SESSIONS = "sessions.parquet"
#: defects listed per check in report.md; defects.parquet always holds all of them
REPORT_DEFECTS_PER_CHECK = 200
#: a task checks at most this weight of sessions (~10 h of driving, see plan's weights), reading only
#: their row groups: a worker's memory does not grow with the hours of the log
TASK_WEIGHT = 10 * 3600 * 1e-4


def log_source(cfg: DictConfig, overrides: Sequence[str] = ()) -> Path:
    """The folder to check: the converted folder (``convert_frames.to`` set), the import of ``source``
    (``format=`` other than native), ``source`` itself, else this config's finished generate artifact
    (``stages/_logsource.py`` decides)."""
    return _logsource.log_folder(cfg, overrides)


def source_fingerprint(source: Path) -> str:
    """Names, sizes and modification times of a log folder's files: a changed file changes the key.

    Walked once per command (``registry.batch``: a study resolves validate for every run of its grid),
    with ``os.scandir``, so a folder of 100,000 frame files costs one listing and one stat per file.
    """
    if not source.is_dir():
        raise UserError(f"source={source} is not a directory; point it at a log folder")
    return registry.memoised(("fingerprint", str(source)), lambda: _walk_fingerprint(source))


def _walk_fingerprint(source: Path) -> str:
    return io.folder_fingerprint(source)


def _cell(value: object) -> str:
    """A Markdown table cell: no pipes or newlines."""
    return str(value).replace("|", "\\|").replace("\n", " ")


def render_report(
    report: checks.FolderReport, source: Path, params: dict[str, object], seconds: float
) -> str:
    """The human-readable report: verdict, counts, defects by check (file and row), quarantined sessions."""
    by_check = report.counts_by_check()
    sessions = report.sessions
    quarantined = sessions[sessions["status"] == "quarantined"]
    structural = report.structural
    lines = [
        f"# Validation of `{source}`",
        "",
        f"Checked {datetime.now(UTC).isoformat(timespec='seconds')} in {seconds:.1f} s against "
        "docs/data-format.md with " + ", ".join(f"`{k}={v}`" for k, v in params.items()) + ".",
        "",
    ]
    if report.usable:
        lines.append(f"**Usable**: {report.usable_sessions} of {len(sessions)} sessions pass every check.")
    elif structural:
        lines.append(
            f"**Not usable**: {len(structural)} structural defect(s) (missing tables or columns); no session "
            "is usable."
        )
    else:
        lines.append(f"**Not usable**: none of the {len(sessions)} sessions passes every check.")
    lines += ["", "## Information (costs nothing)", ""]
    if report.notes:
        lines += ["| note | file | map | message |", "|---|---|---|---|"]
        lines += [
            f"| `{n.check}` | {_cell(n.file)} | {_cell(n.map_id or '')} | {_cell(n.message)} |"
            for n in report.notes
        ]
    else:
        lines.append("None: cameras and maps present, no lane reference outside its map.")
    rates = sessions["state_rate_hz"].dropna() if "state_rate_hz" in sessions else pd.Series(dtype=float)
    if len(rates):
        lines += [
            "",
            f"Measured state rate (1 / median step) over {len(rates)} sessions: min {rates.min():.3g} Hz, "
            f"median {rates.median():.3g} Hz, max {rates.max():.3g} Hz (per session in `{SESSIONS}`).",
        ]
    lines += [
        "",
        "| | count |",
        "|---|---:|",
        f"| sessions | {len(sessions)} |",
        f"| usable sessions | {report.usable_sessions} |",
        f"| quarantined sessions | {len(quarantined)} |",
        f"| defects | {len(report.defects)} |",
        f"| structural defects | {len(structural)} |",
        "",
        "Rows are 0-based row positions in the named Parquet file. A defect of a session quarantines it;",
        "a defect of a map quarantines every session on that map; a structural defect makes the folder",
        "unusable.",
        "",
        "## Defects by check",
        "",
    ]
    if not by_check:
        lines += ["No defects.", ""]
    else:
        lines += ["| check | count | what it means |", "|---|---:|---|"]
        lines += [f"| `{c}` | {n} | {checks.CHECK_DESCRIPTIONS.get(c, '')} |" for c, n in by_check.items()]
        lines.append("")
        grouped: dict[str, list[checks.Defect]] = {}
        for d in report.defects:
            grouped.setdefault(d.check, []).append(d)
        for check, items in sorted(grouped.items()):
            lines += [
                f"### `{check}` ({len(items)})",
                "",
                "| file | row | session | map | message |",
                "|---|---:|---|---|---|",
            ]
            for d in items[:REPORT_DEFECTS_PER_CHECK]:
                row = "" if d.row is None else d.row
                lines.append(
                    f"| {_cell(d.file)} | {row} | {_cell(d.session_id or '')} | {_cell(d.map_id or '')} "
                    f"| {_cell(d.message)} |"
                )
            if len(items) > REPORT_DEFECTS_PER_CHECK:
                lines.append(f"| ... | | | | {len(items) - REPORT_DEFECTS_PER_CHECK} more in {DEFECTS} |")
            lines.append("")
    lines += ["## Quarantined sessions", ""]
    if quarantined.empty:
        lines += ["None.", ""]
    else:
        lines += ["| session | reason |", "|---|---|"]
        lines += [
            f"| {_cell(s)} | {_cell(r)} |"
            for s, r in zip(quarantined["session_id"], quarantined["reason"], strict=True)
        ]
        lines.append("")
    return "\n".join(lines)


#: the tolerances of the rate, position-frame and lane-graph checks (validate section keys)
LIMIT_KEYS = (*checks.EgoLimits.__dataclass_fields__, *checks.LaneLimits.__dataclass_fields__)

ORPHANS = ("orphans",)  # the unit holding rows of sessions sessions.parquet does not list


def _timed_part(task: checks.PartTask) -> tuple[checks.PartReport, float]:
    started = time.perf_counter()
    return checks.check_part(task), time.perf_counter() - started


def plan(cfg: DictConfig, artifact: Artifact, source: Path) -> Plan:
    """The checks of ``source`` as units: each map file, the unlisted sessions' rows, each session.

    Weights are rough seconds (a map's protobuf parses at ~1 MB/s; a session costs its frames' decoding),
    so cuts over shards and workers balance; they never change the verdicts.
    """
    v = cfg.validate
    if v.workers < 1:
        raise UserError(f"validate.workers={v.workers}: need >= 1 process")
    params = {k: v[k] for k in ("max_speed_mps", "max_jump_slack_m", "decode_frames", *LIMIT_KEYS)}
    limits = checks.EgoLimits(**{k: float(v[k]) for k in checks.EgoLimits.__dataclass_fields__})
    lane_limits = checks.LaneLimits(**{k: float(v[k]) for k in checks.LaneLimits.__dataclass_fields__})
    started = time.perf_counter()
    scan = checks.scan_folder(source)
    scan_seconds = time.perf_counter() - started
    maps = sorted(scan.map_ids or ())
    sessions = list(dict.fromkeys(scan.session_ids))
    units: list[tuple[str, ...]] = [("map", m) for m in maps] + [ORPHANS] + [("session", s) for s in sessions]
    map_file = [io.map_file(source, m) for m in maps]
    weights = [p.stat().st_size / 1e6 if p.is_file() else 0.01 for p in map_file] + [0.001]
    weights += [0.005 + 1e-4 * max(scan.durations.get(s, 360.0), 0.0) for s in sessions]
    keys = list(units[: len(maps)]) + ["sessions"] * (1 + len(sessions))
    workers = int(v.workers)
    threads = None if workers <= 1 else max(1, (os.cpu_count() or 1) // workers)

    def tasks(spans: list[range], _out: Path) -> list[checks.PartTask]:
        out = []
        for span in spans:
            picked = [units[i] for i in span]
            out.append(
                checks.part_task(
                    scan,
                    [u[1] for u in picked if u[0] == "map"],
                    [u[1] for u in picked if u[0] == "session"],
                    ORPHANS in picked,
                    float(v.max_speed_mps),
                    float(v.max_jump_slack_m),
                    bool(v.decode_frames),
                    threads,
                    limits,
                    lane_limits,
                )
            )
        return out

    def finish(results: list[tuple[checks.PartReport, float]], out_dir: Path) -> BuildResult:
        report = checks.merge_parts(scan, [r for r, _s in results])
        seconds = scan_seconds + sum(s for _r, s in results)  # checking work, however it was spread
        return write_artifact(report, source, params, seconds, out_dir)

    return Plan(
        units=Units(weights=weights, keys=keys, sizes=[1] * len(maps) + [0] + [1] * len(sessions)),
        tasks=tasks,
        work=_timed_part,
        finish=finish,
        workers=workers,
        desc="validate maps+sessions",
        unit="item",
        max_task_weight=TASK_WEIGHT,
    )


def write_artifact(
    report: checks.FolderReport, source: Path, params: dict, seconds: float, out_dir: Path
) -> BuildResult:
    """Report, defects and session verdicts into ``out_dir``."""
    checks.defects_frame(report.defects).to_parquet(out_dir / DEFECTS, index=False)
    checks.defects_frame(report.notes).to_parquet(out_dir / NOTES, index=False)
    report.sessions.to_parquet(out_dir / SESSIONS, index=False)
    (out_dir / REPORT).write_text(render_report(report, source, params, seconds))
    quarantined = int((report.sessions["status"] == "quarantined").sum())
    return BuildResult(
        counts={
            "sessions": len(report.sessions),
            "usable_sessions": report.usable_sessions,
            "quarantined_sessions": quarantined,
            "defects": len(report.defects),
            "structural_defects": len(report.structural),
            "dropped_lane_refs": sum(report.dropped_lane_refs.values()),
        },
        summary={
            "source": str(source),
            "sessions": len(report.sessions),
            "usable_sessions": report.usable_sessions,
            "quarantined_sessions": quarantined,
            "defects_by_check": report.counts_by_check(),
            "notes_by_check": report.notes_by_check(),
            "pose_only": report.pose_only,
            "dropped_lane_refs": sum(report.dropped_lane_refs.values()),
            "dropped_lane_refs_by_map": report.dropped_lane_refs,
            "off_nominal_rate_sessions": report.counts_by_check().get("off_nominal_rate", 0),
            "usable": report.usable,
            "check_seconds": round(seconds, 2),
        },
    )


class ValidateReader(Reader):
    """A finished validation: the log folder it checked, its verdict and the session verdicts."""

    @property
    def source(self) -> Path:
        return Path(self.summary["source"])

    @property
    def usable(self) -> bool:
        return bool(self.summary.get("usable", False))

    @property
    def pose_only(self) -> bool:
        """The folder has no frames or cameras (docs/data-format.md: a pose-only log)."""
        return bool(self.summary.get("pose_only", False))

    def usable_source(self) -> Path:
        """The checked log folder; one line naming the report when validate found it unusable."""
        if not self.usable:
            raise UserError(f"validate found {self.source} unusable; see {self.path / REPORT}")
        return self.source

    def camera_source(self, stage: str, cameras: Sequence[str]) -> Path:
        """:meth:`usable_source` for a stage that needs camera frames; one line when the log is pose-only."""
        source = self.usable_source()
        if self.pose_only:
            raise UserError(
                f"{stage}: {source} is a pose-only log (no frames.parquet, frames/ or cameras.parquet), so "
                f"camera(s) {', '.join(cameras)} are missing; {stage} needs camera frames: convert the log "
                "with its cameras, or run only validate, split, make-splits and label on it"
            )
        return source

    def notes(self) -> pd.DataFrame:
        """Information records (pose-only, no maps, dropped lane references): file, map_id, check, message."""
        path = self.path / NOTES
        return pd.read_parquet(path) if path.is_file() else checks.defects_frame([])

    def sessions(self) -> pd.DataFrame:
        """One row per session: ``session_id``, ``status`` (usable | quarantined) and the reason."""
        return pd.read_parquet(self.path / SESSIONS)


class Validate(Stage):
    name = "validate"
    help = "check a log folder against the data contract and quarantine defective sessions"
    schema_version = 2  # 2: notes.parquet, each session's state_rate_hz, frame/rate/lane-graph checks
    inputs = (
        Input("generate", when=_logsource.comes_from("generate")),
        Input("import", when=_logsource.comes_from("import")),  # format=<name> source=<dataset>
        Input("convert-frames", when=_logsource.converts_frames),  # convert_frames.to=shards|files: instead
    )
    reader = ValidateReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        checks_cfg = section(cfg.validate, exclude=("workers",))  # workers do not change the verdicts
        name, subset = self._identity(cfg, checks_cfg)
        if _logsource.converts_frames(cfg):  # the converted folder's key enters through the input
            return f"{name}-{cfg.convert_frames.to}", subset
        return name, subset

    def _identity(self, cfg: DictConfig, checks_cfg: dict) -> tuple[str, Any]:
        origin = _logsource.origin(cfg)
        if origin == "import":  # the import artifact's key enters through the input
            return f"import-{importers.format_name(cfg)}-{Path(cfg.source).resolve().name}", checks_cfg
        if origin is None:
            source = Path(cfg.source).resolve()
            return source.name, {
                "source": str(source),
                "fingerprint": source_fingerprint(source),
                **checks_cfg,
            }
        return f"generate-{cfg.run_name}", checks_cfg

    def run(self, cfg: DictConfig) -> Path:
        """Validate (or find the finished validation of) the configured folder; UserError if unusable."""
        source = log_source(cfg, task_overrides())
        out = run_sharded(cfg, "validate", lambda c, art: plan(c, art, source))
        if cfg.shard is not None:
            return out  # one part of a sharded check: the merge reports
        summary = ValidateReader(registry.artifact_for("validate", cfg, task_overrides())).summary
        by_check = ", ".join(f"{c}={n}" for c, n in summary["defects_by_check"].items()) or "none"
        if not summary["usable"]:
            structural = sum(
                n for c, n in summary["defects_by_check"].items() if c in checks.STRUCTURAL_CHECKS
            )
            why = (
                f"{structural} structural defect(s)"
                if structural
                else f"no usable session ({summary['quarantined_sessions']} of {summary['sessions']} "
                "quarantined)"
            )
            log.info(
                "validate: %s is NOT usable (%s); defects: %s; report: %s",
                source,
                why,
                by_check,
                out / REPORT,
            )
            raise UserError(f"{source} is not usable: {why}; see {out / REPORT}")
        notes = ", ".join(f"{c}={n}" for c, n in summary.get("notes_by_check", {}).items()) or "none"
        log.info(
            "validate: %d of %d sessions usable, %d quarantined; defects: %s; information: %s; report: %s",
            summary["usable_sessions"],
            summary["sessions"],
            summary["quarantined_sessions"],
            by_check,
            notes,
            out / REPORT,
        )
        return out


STAGE = Validate()
