"""`e2e-scale import`: a public dataset (``format=<name> source=<dir>``) converted into the log format.

The artifact is a log folder (docs/data-format.md, log contract v2), like generate's: validate, split and
label take it from the same two keys (``format=``, ``source=``). Its manifest records the provenance:
format and its settings, the dataset's version, the source folder's fingerprint and the licence note. The
work is cut per unit of the dataset (a trace file, a scenario, a log) with generate's ``shards=`` /
``workers`` machinery (``stages/_shards.py``); the converters are in ``e2e_scale.importers``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.logs import framestore
from e2e_scale.stages import registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages._shards import Plan, Units, run_sharded
from e2e_scale.stages.contract import LogFolderReader, Stage
from e2e_scale.store import BuildResult

if TYPE_CHECKING:
    from e2e_scale.importers.base import Format

log = logging.getLogger(__name__)


def dataset_folder(cfg: DictConfig) -> Path:
    """``source=`` resolved (as the key records it); one line when it is missing or not a folder."""
    from e2e_scale import importers

    if not cfg.source:
        raise UserError(f"import needs source=<dataset folder> (and format=<name>: {importers.options()})")
    source = Path(cfg.source).resolve()
    if not source.is_dir():
        raise UserError(f"source={source} is not a directory; point it at the dataset's folder")
    return source


def source_fingerprint(source: Path, fmt: Format) -> str:
    """The listing key of what ``fmt`` reads of the dataset folder, walked once per command and format
    settings (a study resolves import many times)."""
    from e2e_scale.importers.writer import fingerprint

    memo = ("import-fingerprint", str(source), json.dumps(fmt.settings(), sort_keys=True, default=str))
    return registry.memoised(memo, lambda: fingerprint(source, fmt))


def plan(cfg: DictConfig, source: Path) -> Plan:
    """The dataset's units (trace files, scenarios, logs) in the format's canonical order."""
    from e2e_scale import importers
    from e2e_scale.importers.writer import (
        ON_ERROR,
        ImportTask,
        merged_stats,
        quarantine_counts,
        run_task,
        write_log,
    )

    fmt = importers.format_of(cfg)
    s = cfg.importer
    if s.workers < 1:
        raise UserError(f"importer.workers={s.workers}: need >= 1 process")
    if s.on_error not in ON_ERROR:
        raise UserError(f"importer.on_error={s.on_error}: choose {' or '.join(ON_ERROR)}")
    try:
        units = fmt.units(source)
    except UserError:
        raise
    except Exception as err:  # a listing or index file a reader cannot take: one line, not a traceback
        log.debug("units of %s", source, exc_info=True)
        raise UserError(
            f"import format={fmt.name}: cannot list the units of {source} ({type(err).__name__}: {err})"
        ) from None
    log.info("import format=%s: %d unit(s) in %s", fmt.name, len(units), source)

    def finish(results: list, out: Path) -> BuildResult:
        counts = write_log(results, out, source)
        stats = merged_stats(results)
        provenance = {
            "format": fmt.name,
            "settings": fmt.settings(),
            "dataset_version": fmt.dataset_version(source),
            "source": str(source),
            "source_fingerprint": source_fingerprint(source, fmt),
            "license": fmt.license,
        }
        skipped = quarantine_counts(results)
        summary = {**provenance, **counts, "units": len(units), "dropped_or_repaired": stats}
        summary["hours"], summary["hours_moving"] = (round(h, 4) for h in _hours(out))
        sampling, warnings = fmt.review([s for r in results for s in getattr(r, "sampling", [])])
        if sampling:
            summary["sampling"] = sampling
        for line in warnings:
            log.warning("%s", line)
        if warnings:
            summary["warnings"] = warnings
        if skipped:  # only where units were left out: a clean import's manifest stays as it was
            summary["quarantined"] = skipped
        quarantine = {f"units_quarantined_{k}": v for k, v in skipped.items()}
        return BuildResult(counts={**counts, "units": len(units), **stats, **quarantine}, summary=summary)

    return Plan(
        units=Units(weights=[u.weight for u in units], keys=[u.key for u in units], sizes=[1] * len(units)),
        tasks=lambda spans, out: [
            ImportTask(
                fmt,
                str(source),
                [units[i] for i in span],
                str(out),
                bool(s.link_frames),
                framestore.check_layout(cfg.frames.layout),
                framestore.shard_bytes_of(cfg.frames.shard_mb),
                str(s.on_error),
            )
            for span in spans
        ],
        work=run_task,
        finish=finish,
        workers=int(s.workers),
        desc=f"import {fmt.name}",
        unit="unit",
    )


def _hours(out: Path) -> tuple[float, float]:
    """(hours, hours_moving): the sessions' durations, and the time of the states faster than
    :data:`~e2e_scale.importers.tracks.MOVING_MPS` (docs/data-format.md: a fleet's standing time is not
    driving), each state standing for the time to the next one."""
    import numpy as np
    import pandas as pd
    import pyarrow.parquet as pq

    from e2e_scale.importers.tracks import MOVING_MPS

    hours = (
        float(pd.read_parquet(out / "sessions.parquet", columns=["duration_s"])["duration_s"].sum()) / 3600
    )
    moving_s, last = 0.0, None
    columns = ["session_id", "timestamp_s", "speed_mps"]
    for batch in pq.ParquetFile(out / "ego_states.parquet").iter_batches(1 << 20, columns=columns):
        sid = batch.column(0).to_numpy(zero_copy_only=False)
        t = batch.column(1).to_numpy()
        v = batch.column(2).to_numpy()
        if last is not None:  # the batch's first state closes the previous batch's last
            sid, t, v = np.r_[last[0], sid], np.r_[last[1], t], np.r_[last[2], v]
        same = sid[1:] == sid[:-1]
        moving_s += float((np.diff(t) * ((v[:-1] > MOVING_MPS) & same)).sum())
        last = (sid[-1:], t[-1:], v[-1:])
    return hours, moving_s / 3600


class ImportReader(LogFolderReader):
    """An imported dataset: a log folder in the log format, and where it came from."""

    @property
    def provenance(self) -> dict[str, Any]:
        keys = ("format", "settings", "dataset_version", "source", "source_fingerprint", "license")
        return {k: self.summary.get(k) for k in keys}


class Import(Stage):
    name = "import"
    reader = ImportReader

    @property
    def help(self) -> str:  # type: ignore[override]
        """The line in ``--help``, naming every registered format (plug-ins included)."""
        from e2e_scale import importers

        names = "|".join(n for n in importers.FORMATS.names() if n != importers.NATIVE)
        return f"a public dataset (format={names} source=<dir>) in the log format"

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        from e2e_scale import importers

        if not importers.imports(cfg):
            raise UserError("import: format=native (the default) imports nothing; choose format=<name>")
        source = dataset_folder(cfg)
        fmt = importers.format_of(cfg)
        fingerprint = source_fingerprint(source, fmt)
        subset = {"format": fmt.settings(), "source": str(source), "fingerprint": fingerprint}
        frames = framestore.key_of(cfg.frames.layout, cfg.frames.shard_mb)
        if frames is not None:  # sharded frames; the default layout keeps the keys it had
            subset["frames"] = frames
        if cfg.importer.get("on_error", "fail") == "skip":  # it may leave units out: another artifact
            subset["on_error"] = "skip"
        return f"{fmt.name}-{source.name}", subset

    def enabled(self, cfg: DictConfig) -> bool:
        from e2e_scale import importers

        return importers.imports(cfg)

    def run(self, cfg: DictConfig) -> Path:
        """Import the dataset (or one part with ``shard=``, or merge the parts with ``shards=``)."""
        from e2e_scale import importers

        source = dataset_folder(cfg)
        if not importers.imports(cfg):
            log.info("format=native: %s is a log folder already; validate reads it as it is", source)
            return source
        path = run_sharded(cfg, "import", lambda c, _art: plan(c, source))
        if cfg.shard is not None:
            return path
        summary = ImportReader(registry.artifact_for("import", cfg, task_overrides())).summary
        log.info(
            "import %s: %d sessions, %.2f h (%.2f h moving), %d states, %d frames, %d maps from %s -> %s; "
            "dropped: %s",
            summary["format"],
            summary["sessions"],
            summary["hours"],
            summary.get("hours_moving", summary["hours"]),
            summary["ego_states"],
            summary["frames"],
            summary["maps"],
            source,
            path,
            summary["dropped_or_repaired"] or "nothing",
        )
        if summary.get("quarantined"):
            log.warning(
                "import %s: units quarantined (importer.on_error=skip), by reason: %s; listed in %s",
                summary["format"],
                summary["quarantined"],
                path / "quarantined.json",
            )
        return path


STAGE = Import()
