"""`e2e-scale convert-frames convert_frames.to=shards|files`: a log folder, its frames in another layout.

The source is the log folder validate would read (the import of ``format=``/``source=``, a native
``source=`` folder, else this config's generate artifact); the artifact is a log folder whose tables, maps
and other files are hard links to the source's and whose frames are rewritten, byte for byte, in the layout
``convert_frames.to`` (tar shards of ``frames.shard_mb``, or one file per frame). With
``convert_frames.to`` set, validate reads this artifact instead of the source (its ``Input`` below), so
split, label, train, evaluate and closed-loop take the converted folder from validate as they take any
other. Sessions are cut into tasks over ``convert_frames.workers`` processes (``shards=`` jobs too), each
task writing shards of its own.
"""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale import importers
from e2e_scale.errors import UserError
from e2e_scale.logs import framestore, io, schema
from e2e_scale.stages import _logsource, registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages._shards import Plan, Units, link_tree, run_sharded
from e2e_scale.stages.contract import Input, LogFolderReader, Stage
from e2e_scale.store import COMPLETE_MARKER, MANIFEST, RESOLVED_CONFIG, BuildResult

log = logging.getLogger(__name__)

#: files of the source folder not carried over: its frames (rewritten) and, for an artifact, its store files
NO_TARGET = "convert-frames: set convert_frames.to=shards (or files): the layout to convert to"
NOT_LINKED = frozenset({io.FRAMES_DIR, schema.FRAMES_FILE, COMPLETE_MARKER, MANIFEST, RESOLVED_CONFIG})


#: frames one task converts at most: its result (their frames.parquet rows) stays bounded
TASK_FRAMES = 500_000


def source_folder(cfg: DictConfig, overrides: tuple[str, ...] | list[str] = ()) -> Path:
    """The log folder to convert: the import, ``source=`` itself, or this config's generate artifact."""
    return _logsource.origin_folder(cfg, overrides)


@dataclass
class ConvertTask:
    """A run of sessions whose frames one process rewrites into ``out`` (its own shards)."""

    source: str
    sessions: list[str]
    out: str
    to: str
    shard_bytes: int


def convert_task(task: ConvertTask) -> pd.DataFrame:
    """The task's frames rewritten in layout ``task.to``: their ``frames.parquet`` rows, in source order."""
    source = Path(task.source)
    rows = io.read_table(source, schema.FRAMES_FILE, sessions=task.sessions).reset_index(drop=True)
    by_file = framestore.layout_of(source) == "files"
    reader = framestore.open_frames(source)
    writer = framestore.frame_writer(Path(task.out), link=True, layout=task.to, shard_bytes=task.shard_bytes)
    sid, cam = rows["session_id"].astype(str).to_numpy(), rows["camera"].astype(str).to_numpy()
    state, path = rows["state_index"].to_numpy(), rows["path"].astype(str).to_numpy()
    written: list[dict[str, object]] = [{}] * len(rows)
    for i in framestore.sample_order(rows):
        if by_file:  # hard-linked into a files layout, read once into a shard
            written[i] = writer.place(sid[i], cam[i], int(state[i]), source / path[i])
        else:
            written[i] = writer.write(sid[i], cam[i], int(state[i]), reader.read(path[i]))
    writer.close()
    kept = rows.drop(columns=[c for c in ("path", *framestore.SHARD_COLUMNS) if c in rows])
    new = pd.DataFrame(written, index=rows.index) if len(rows) else pd.DataFrame({"path": []})
    return pd.concat([kept, new], axis=1)


def link_log_folder(source: Path, out: Path) -> int:
    """Hard-link the source's files other than its frames (tables, maps, ground truth) into ``out``."""
    n = 0
    for entry in sorted(source.iterdir()):
        if entry.name in NOT_LINKED:
            continue
        if entry.is_dir():
            n += link_tree(entry, out / entry.name)
            continue
        try:
            os.link(entry, out / entry.name)
        except OSError:
            shutil.copy2(entry, out / entry.name)
        n += 1
    return n


def plan(cfg: DictConfig, source: Path) -> Plan:
    """The source's sessions as units (in ``frames.parquet`` order), weighted by their frame count."""
    c = cfg.convert_frames
    if not _logsource.converts_frames(cfg):
        raise UserError(NO_TARGET)
    to = framestore.check_layout(str(c.to), "convert_frames.to")
    if c.workers < 1:
        raise UserError(f"convert_frames.workers={c.workers}: need >= 1 process")
    if not (source / schema.FRAMES_FILE).exists():
        raise UserError(
            f"convert-frames: {source} has no {schema.FRAMES_FILE} (a pose-only log has no frames)"
        )
    shard_bytes = framestore.shard_bytes_of(cfg.frames.shard_mb)
    counts = io.read_table(source, schema.FRAMES_FILE, columns=["session_id"])["session_id"].astype(str)
    per_session = counts.value_counts(sort=False).reindex(list(dict.fromkeys(counts)))
    sessions = list(per_session.index)
    was = framestore.layout_of(source)
    log.info(
        "convert-frames: %d frames of %d sessions in %s, %s -> %s",
        len(counts),
        len(sessions),
        source,
        was,
        to,
    )

    def finish(results: list[pd.DataFrame], out: Path) -> BuildResult:
        linked = link_log_folder(source, out)
        frames = pd.concat(results, ignore_index=True) if results else pd.DataFrame()
        io.write_table(frames, out / schema.FRAMES_FILE, schema.FRAMES)
        framestore.write_shard_index(out, frames)
        stored = [p for p in (out / io.FRAMES_DIR).rglob("*") if p.is_file()] if len(frames) else []
        summary = {
            "source": str(source),
            "from": was,
            "to": to,
            "frames": len(frames),
            "frame_files": len(stored),
            "frame_bytes": int(sum(p.stat().st_size for p in stored)),
            "shards": int(frames["shard"].nunique()) if "shard" in frames else 0,
            "linked_files": linked,
        }
        return BuildResult(counts={"frames": len(frames), "shards": summary["shards"]}, summary=summary)

    return Plan(
        units=Units(
            weights=per_session.to_list(), keys=["frames"] * len(sessions), sizes=[1] * len(sessions)
        ),
        tasks=lambda spans, out: [
            ConvertTask(str(source), [sessions[i] for i in span], str(out), to, shard_bytes) for span in spans
        ],
        work=convert_task,
        finish=finish,
        workers=int(c.workers),
        desc="convert frames",
        unit="session",
        max_task_weight=TASK_FRAMES,
    )


class ConvertFramesReader(LogFolderReader):
    """A log folder with its frames in ``convert_frames.to``'s layout (docs/data-format.md)."""


class ConvertFrames(Stage):
    name = "convert-frames"
    help = "rewrite a log folder's camera frames as tar shards or one file per frame (convert_frames.to=)"
    inputs = (
        Input("generate", when=_logsource.comes_from("generate")),
        Input("import", when=_logsource.comes_from("import")),
    )
    reader = ConvertFramesReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        to = str(cfg.convert_frames.to)
        subset: dict[str, Any] = {"to": to}
        if to == "shards":
            subset["shard_mb"] = float(cfg.frames.shard_mb)
        origin = _logsource.origin(cfg)
        if origin == "import":  # the import's key enters through the input
            return f"import-{importers.format_name(cfg)}-{Path(cfg.source).resolve().name}-{to}", subset
        if origin is None:
            source = Path(cfg.source).resolve()
            fingerprint = registry.memoised(
                ("fingerprint", str(source)), lambda: io.folder_fingerprint(source)
            )
            return f"{source.name}-{to}", {**subset, "source": str(source), "fingerprint": fingerprint}
        return f"generate-{cfg.run_name}-{to}", subset

    def enabled(self, cfg: DictConfig) -> bool:
        return _logsource.converts_frames(cfg)

    def run(self, cfg: DictConfig) -> Path:
        """Convert the log folder (or one part of it with ``shard=``, or merge the parts with ``shards=``)."""
        if not _logsource.converts_frames(cfg):
            raise UserError(
                "convert-frames: set convert_frames.to=shards (or files): the layout to convert to"
            )
        source = source_folder(cfg, task_overrides())
        path = run_sharded(cfg, self.name, lambda c, _art: plan(c, source))
        if cfg.shard is None:
            s = ConvertFramesReader(registry.artifact_for(self.name, cfg, task_overrides())).summary
            log.info(
                "convert-frames: %d frames %s -> %s in %d file(s), %.1f MB (%d shards) -> %s",
                s["frames"],
                s["from"],
                s["to"],
                s["frame_files"],
                s["frame_bytes"] / 1e6,
                s["shards"],
                path,
            )
        return path


STAGE = ConvertFrames()
