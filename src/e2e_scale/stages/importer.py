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
from e2e_scale.stages.contract import Reader, Stage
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
    from e2e_scale.importers.writer import ImportTask, merged_stats, run_task, write_log

    fmt = importers.format_of(cfg)
    s = cfg.importer
    if s.workers < 1:
        raise UserError(f"importer.workers={s.workers}: need >= 1 process")
    units = fmt.units(source)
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
        summary = {**provenance, **counts, "units": len(units), "dropped_or_repaired": stats}
        summary["hours"] = round(float(_hours(out)), 4)
        return BuildResult(counts={**counts, "units": len(units), **stats}, summary=summary)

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
            )
            for span in spans
        ],
        work=run_task,
        finish=finish,
        workers=int(s.workers),
        desc=f"import {fmt.name}",
        unit="unit",
    )


def _hours(out: Path) -> float:
    import pandas as pd

    return float(pd.read_parquet(out / "sessions.parquet", columns=["duration_s"])["duration_s"].sum() / 3600)


class ImportReader(Reader):
    """An imported dataset: a log folder in the log format, and where it came from."""

    @property
    def log_folder(self) -> Path:
        return self.path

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
            "import %s: %d sessions, %.2f h, %d states, %d frames, %d maps from %s -> %s; dropped: %s",
            summary["format"],
            summary["sessions"],
            summary["hours"],
            summary["ego_states"],
            summary["frames"],
            summary["maps"],
            source,
            path,
            summary["dropped_or_repaired"] or "nothing",
        )
        return path


STAGE = Import()
