"""`e2e-scale validate`: check a log folder against docs/data-format.md and quarantine defective sessions.

The artifact holds ``report.md`` (for people), ``defects.parquet`` (every defect, file and row) and
``sessions.parquet`` (every session: ``ok`` or ``quarantined`` and why), so later stages read only the
sessions that passed and nothing is dropped without a record. Exit status 1 when the folder is unusable.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.logs import checks
from e2e_scale.stages._runner import run_stage, task_overrides, user_errors_as_one_line
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import MANIFEST, Artifact, BuildResult

log = logging.getLogger(__name__)

REPORT = "report.md"
DEFECTS = "defects.parquet"
SESSIONS = "sessions.parquet"
#: defects listed per check in report.md; defects.parquet always holds all of them
REPORT_DEFECTS_PER_CHECK = 200


def log_source(cfg: DictConfig, overrides: Sequence[str] = ()) -> Path:
    """The folder to check: ``source``, else this config's finished generate artifact."""
    if cfg.source:
        source = Path(cfg.source).resolve()  # as the registry keys it
        if not source.is_dir():
            raise UserError(f"source={source} is not a directory; point it at a log folder")
    else:
        source = artifact_for("generate", cfg, overrides).require()
    sessions = source / checks.SESSIONS_FILE
    if not sessions.exists():
        raise UserError(
            f"{sessions} not found: {source} is not a log folder; point source= at a folder in the "
            "format of docs/data-format.md (or run e2e-scale generate)"
        )
    return source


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
        lines.append(f"**Not usable**: {len(structural)} structural defect(s) (missing tables or columns).")
    else:
        lines.append(f"**Not usable**: none of the {len(sessions)} sessions passes every check.")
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


def build(cfg: DictConfig, artifact: Artifact, out_dir: Path, source: Path) -> BuildResult:
    """Check ``source`` and write report, defects and session verdicts into ``out_dir``."""
    params = {k: cfg.validate[k] for k in ("max_speed_mps", "max_jump_slack_m", "decode_frames")}
    started = time.perf_counter()
    report = checks.check_folder(
        source,
        max_speed_mps=float(cfg.validate.max_speed_mps),
        max_jump_slack_m=float(cfg.validate.max_jump_slack_m),
        decode_frames=bool(cfg.validate.decode_frames),
    )
    seconds = time.perf_counter() - started
    checks.defects_frame(report.defects).to_parquet(out_dir / DEFECTS, index=False)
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
        },
        summary={
            "source": str(source),
            "sessions": len(report.sessions),
            "usable_sessions": report.usable_sessions,
            "quarantined_sessions": quarantined,
            "defects_by_check": report.counts_by_check(),
            "usable": report.usable,
            "check_seconds": round(seconds, 2),
        },
    )


def run(cfg: DictConfig) -> Path:
    """Validate (or find the finished validation of) the configured folder; UserError if it is unusable."""
    source = log_source(cfg, task_overrides())
    out = run_stage(cfg, "validate", lambda c, art, tmp: build(c, art, tmp, source))
    summary = json.loads((out / MANIFEST).read_text())["summary"]
    by_check = ", ".join(f"{c}={n}" for c, n in summary["defects_by_check"].items()) or "none"
    log.info(
        "validate: %d of %d sessions usable, %d quarantined; defects: %s; report: %s",
        summary["usable_sessions"],
        summary["sessions"],
        summary["quarantined_sessions"],
        by_check,
        out / REPORT,
    )
    if not summary["usable"]:
        structural = sum(n for c, n in summary["defects_by_check"].items() if c in checks.STRUCTURAL_CHECKS)
        why = (
            f"{structural} structural defect(s)"
            if structural
            else f"no usable session ({summary['quarantined_sessions']} of {summary['sessions']} quarantined)"
        )
        raise UserError(f"{source} is not usable: {why}; see {out / REPORT}")
    return out


def sessions_table(out: Path) -> pd.DataFrame:
    """The session verdicts of a finished validate artifact (for later stages)."""
    return pd.read_parquet(out / SESSIONS)


@hydra.main(config_path=str(CONFIG_DIR), config_name="validate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    user_errors_as_one_line("validate", lambda: run(cfg))
