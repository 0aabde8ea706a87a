"""Per-session stages (generate, validate, label) across local processes and across cluster jobs.

A stage describes its work as a :class:`Plan`: an ordered list of *units* (sessions, maps) with a cost
estimate each, a way to turn contiguous runs of units into picklable tasks, a module-level function that
does one task, and ``finish`` that writes the artifact from every task's result in unit order. The result
must not depend on where the runs were cut, which is what makes these three equal:

* no ``shards`` (the default): every unit in this job, ``<stage>.workers`` processes, then ``finish``;
* ``shards=N shard=i``: the i-th of N contiguous, cost-balanced slices of the units, written as a *part*
  ``<root>/<stage>/.parts-<name>-<key>/part-0000i-of-0000N/`` (temp folder, rename, ``COMPLETE`` last);
* ``shards=N`` without ``shard``: the merge: every part must be finished (else one line naming the missing
  ones and the command that builds them); their results and files go through ``finish`` and the normal
  store publish, which writes the artifact's ``COMPLETE``; the parts are removed afterwards.

The artifact key never sees ``shards``, ``shard`` or ``workers``: a sharded build is the unsharded artifact.
"""

from __future__ import annotations

import logging
import os
import pickle
import shutil
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig
from tqdm import tqdm

from e2e_scale.errors import MissingArtifactError, UserError
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import COMPLETE_MARKER, Artifact, BuildResult

log = logging.getLogger(__name__)

PARTS_PREFIX = ".parts-"
RESULTS_FILE = "results.pkl"


@dataclass
class Units:
    """The stage's units of work in their canonical order (the order ``finish`` sees results in)."""

    weights: Sequence[float]  # cost estimate of each unit [any unit, e.g. seconds]: balances the cuts
    keys: Sequence[Hashable]  # units with one key share a set-up (a region's scene, a map's lane graph)
    sizes: Sequence[int]  # what each unit adds to the progress bar (1 per session)

    def __len__(self) -> int:
        return len(self.weights)


@dataclass
class Plan:
    """What a per-session stage supplies; built the same way (deterministically) in every job."""

    units: Units
    tasks: Callable[[list[range], Path], list[Any]]  # runs of units (one key each) -> tasks writing under out
    work: Callable[[Any], Any]  # one task -> its result; module-level, so worker processes can run it
    finish: Callable[[list[Any], Path], BuildResult]  # every task's result, in unit order -> the artifact
    workers: int = 1  # processes of this job [processes]
    desc: str = "sessions"  # progress bar label
    unit: str = "session"  # what the progress bar counts
    max_task_weight: float | None = None  # cut runs heavier than this: a task's result stays bounded


# ------------------------------------------------------------------------------------------- partitions


def partition(weights: Sequence[float], n: int) -> list[range]:
    """Cut units (in order) into ``n`` contiguous ranges of about equal total weight (some may be empty).

    Unit j goes to part floor(n * (weight before j + half its own) / total): deterministic, monotonic, and
    the same for every job that computes it.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1 (got {n})")
    w = np.asarray(weights, dtype=float)
    if len(w) == 0:
        return [range(0, 0) for _ in range(n)]
    w = np.clip(np.nan_to_num(w), 0.0, None)
    total = w.sum()
    if total <= 0:
        w, total = np.ones(len(w)), float(len(w))
    mid = np.cumsum(w) - w / 2
    part = np.minimum((n * mid / total).astype(np.int64), n - 1)
    bounds = np.searchsorted(part, np.arange(n + 1), side="left")
    return [range(int(bounds[i]), int(bounds[i + 1])) for i in range(n)]


def task_ranges(units: Units, span: range, workers: int, max_weight: float | None = None) -> list[range]:
    """The tasks of one job: runs of ``span`` with one key; with several workers, long runs are cut too.

    One worker keeps a key's units together (one set-up each); several workers cut a run heavier than
    1/(2 workers) of the span, so the largest region or map does not leave the other processes idle.
    ``max_weight`` also cuts any run heavier than it, whatever the workers: what one task holds in memory
    then does not grow with the span.
    """
    runs = _task_ranges(units, span, workers)
    if max_weight is None:
        return runs
    out = []
    for run in runs:
        weight = float(sum(units.weights[i] for i in run))
        pieces = min(len(run), max(1, int(np.ceil(weight / max_weight))))
        out += [
            range(run.start + r.start, run.start + r.stop)
            for r in partition(units.weights[run.start : run.stop], pieces)
            if len(r)
        ]
    return out


def _task_ranges(units: Units, span: range, workers: int) -> list[range]:
    runs: list[range] = []
    start = span.start
    for i in range(span.start + 1, span.stop + 1):
        if i == span.stop or units.keys[i] != units.keys[start]:
            runs.append(range(start, i))
            start = i
    if workers <= 1 or not runs:
        return runs
    total = float(sum(units.weights[i] for i in span))
    limit = total / (2 * workers) if total > 0 else float("inf")
    out = []
    for run in runs:
        weight = float(sum(units.weights[i] for i in run))
        pieces = min(len(run), max(1, int(np.ceil(weight / limit)))) if np.isfinite(limit) else 1
        out += [
            range(run.start + r.start, run.start + r.stop)
            for r in partition(units.weights[run.start : run.stop], pieces)
            if len(r)
        ]
    return out


def run_tasks(
    work: Callable[[Any], Any],
    tasks: Sequence[Any],
    sizes: Sequence[int],
    weights: Sequence[float],
    workers: int,
    desc: str,
    unit: str = "session",
) -> list[Any]:
    """``work(task)`` for every task, heaviest first over ``workers`` processes; results in task order."""
    results: list[Any] = [None] * len(tasks)
    # disable=None: a bar on a terminal, nothing in logs and pipes (a one-line error stays one line)
    progress = tqdm(total=int(sum(sizes)), desc=desc, unit=unit, disable=None)
    try:
        if workers <= 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                results[i] = work(task)
                progress.update(sizes[i])
        else:
            order = sorted(range(len(tasks)), key=lambda i: -weights[i])
            with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
                futures = {pool.submit(work, tasks[i]): i for i in order}
                for future in as_completed(futures):
                    i = futures[future]
                    results[i] = future.result()
                    progress.update(sizes[i])
    finally:
        progress.close()
    return results


def run_span(plan: Plan, span: range, out: Path) -> list[Any]:
    """Do the units of ``span`` in this job; files the tasks write go under ``out``."""
    spans = task_ranges(plan.units, span, plan.workers, plan.max_task_weight)
    tasks = plan.tasks(spans, out)
    sizes = [sum(plan.units.sizes[i] for i in s) for s in spans]
    weights = [float(sum(plan.units.weights[i] for i in s)) for s in spans]
    log.info("%d %s(s) in %d task(s) over %d worker(s)", sum(sizes), plan.unit, len(tasks), plan.workers)
    return run_tasks(plan.work, tasks, sizes, weights, plan.workers, plan.desc, plan.unit)


def build_whole(plan: Plan, out: Path) -> BuildResult:
    """Every unit in this job, then the artifact: the unsharded build."""
    return plan.finish(run_span(plan, range(len(plan.units)), out), out)


# ------------------------------------------------------------------------------------------------ parts


def check_sharding(cfg: DictConfig) -> tuple[int | None, int | None]:
    """(shards, shard) of the config, or a one-line UserError for impossible values."""
    shards, shard = cfg.get("shards"), cfg.get("shard")
    if shards is None:
        if shard is not None:
            raise UserError(
                f"shard={shard} needs shards=N (the number of parts), e.g. shards=64 shard={shard}"
            )
        return None, None
    if int(shards) < 1:
        raise UserError(f"shards={shards}: need shards >= 1 (or null for an unsharded build)")
    if shard is not None and not 0 <= int(shard) < int(shards):
        raise UserError(f"shard={shard}: need 0 <= shard < shards={shards}")
    return int(shards), None if shard is None else int(shard)


def compact(indices: Sequence[int]) -> str:
    """0,1,2,3,7 -> '0-3, 7': the missing parts on one line."""
    out, items = [], sorted(indices)
    i = 0
    while i < len(items):
        j = i
        while j + 1 < len(items) and items[j + 1] == items[j] + 1:
            j += 1
        out.append(str(items[i]) if i == j else f"{items[i]}-{items[j]}")
        i = j + 1
    return ", ".join(out)


def link_tree(src: Path, dest: Path, skip: frozenset[str] = frozenset()) -> int:
    """Hard-link every file under ``src`` into ``dest`` (copy across file systems); existing files stay.

    Parts and the artifact live in one stage folder, so frames move into the artifact without copying
    bytes, and the parts stay intact until the artifact is complete.
    """
    n = 0
    for dirpath, _dirs, files in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        for name in files:
            if rel == Path(".") and name in skip:
                continue
            target = dest / rel / name
            if target.exists():
                continue  # e.g. a region's map, written by every part that drove in it: identical bytes
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(Path(dirpath) / name, target)
            except OSError:
                shutil.copy2(Path(dirpath) / name, target)
            n += 1
    return n


@dataclass(frozen=True)
class Parts:
    """The parts of one artifact built with ``shards`` jobs, next to the artifact in its stage folder."""

    artifact: Artifact
    shards: int

    @property
    def folder(self) -> Path:
        return self.artifact.path.parent / f"{PARTS_PREFIX}{self.artifact.path.name}"

    def path(self, shard: int) -> Path:
        return self.folder / f"part-{shard:05d}-of-{self.shards:05d}"

    def complete(self, shard: int) -> bool:
        """Finished, and its results this user's own and writable by nobody else (``owned.trusted``): a
        part someone else could have written is not unpickled; it counts as missing and is built again."""
        from e2e_scale.owned import trusted

        part = self.path(shard)
        if not (part / COMPLETE_MARKER).is_file():
            return False
        return trusted(f"{self.artifact.stage} part", part / RESULTS_FILE)

    def missing(self) -> list[int]:
        return [i for i in range(self.shards) if not self.complete(i)]

    def build_command(self, missing: Sequence[int]) -> str:
        """The sweep that builds the missing parts, with the user's other overrides."""
        which = f"'range({self.shards})'" if len(missing) == self.shards else ",".join(map(str, missing))
        base = self.artifact.build_command.split()
        base = [a for a in base if not a.startswith(("shard=", "-m", "--multirun"))]
        if not any(a.startswith("shards=") for a in base):
            base.append(f"shards={self.shards}")
        return " ".join([*base[:2], "-m", *base[2:], f"shard={which}"])  # Hydra wants -m before overrides

    def require(self) -> None:
        """Every part finished, or one line naming the missing ones and the command that builds them."""
        missing = self.missing()
        if missing:
            raise MissingArtifactError(
                f"stage '{self.artifact.stage}': {len(missing)} of {self.shards} parts not finished "
                f"(shard {compact(missing)} under {self.folder}); "
                f"build them with: {self.build_command(missing)}"
            )

    def write(self, shard: int, build: Callable[[Path], list[Any]]) -> Path:
        """Build one part into its own temp folder, rename it into place, then write ``COMPLETE``."""
        final = self.path(shard)
        tmp = self.folder / f".tmp-{final.name}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        try:
            results = build(tmp)
            with (tmp / RESULTS_FILE).open("wb") as fh:
                pickle.dump(results, fh, protocol=pickle.HIGHEST_PROTOCOL)
            (tmp / RESULTS_FILE).chmod(0o644)  # whatever the umask: only this user may change it (owned.py)
            if final.exists():  # unfinished (killed between rename and marker) or force=true
                shutil.rmtree(final)
            os.rename(tmp, final)
            (final / COMPLETE_MARKER).write_text(f"{len(results)} task result(s)\n")
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return final

    def results(self, shard: int) -> list[Any]:
        if not self.complete(shard):  # checked again right before unpickling
            self.require()
        with (self.path(shard) / RESULTS_FILE).open("rb") as fh:
            return pickle.load(fh)

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


# --------------------------------------------------------------------------------------- orchestration


def run_sharded(cfg: DictConfig, stage: str, make_plan: Callable[[DictConfig, Artifact], Plan]) -> Path:
    """Build ``stage`` whole, one part of it (``shard=``), or merge its parts (``shards=`` alone).

    Returns the artifact folder, or the part's folder for a ``shard=`` job.
    """
    shards, shard = check_sharding(cfg)
    if shards is None:
        return run_stage(cfg, stage, lambda c, art, out: build_whole(make_plan(c, art), out)).path

    artifact = artifact_for(stage, cfg, task_overrides())
    parts = Parts(artifact, shards)
    force = bool(cfg.force)
    if shard is not None:
        if artifact.complete and not force:
            log.info("%s is complete already (%s): part %d is not needed", stage, artifact.path, shard)
            return artifact.path
        if parts.complete(shard) and not force:
            log.info("%s part %d of %d is up to date: %s", stage, shard, shards, parts.path(shard))
            return parts.path(shard)
        for name, upstream in artifact.inputs.items():
            if not upstream.complete:
                raise MissingArtifactError(
                    f"stage '{stage}' needs '{name}' (expected {upstream.path}); "
                    f"build it with: {upstream.build_command}"
                )
        plan = make_plan(cfg, artifact)
        span = partition(plan.units.weights, shards)[shard]
        log.info(
            "%s part %d of %d: units %d-%d of %d",
            stage,
            shard,
            shards,
            span.start,
            span.stop,
            len(plan.units),
        )
        path = parts.write(shard, lambda tmp: run_span(plan, span, tmp))
        log.info("%s part %d of %d written: %s", stage, shard, shards, path)
        return path

    def merge(c: DictConfig, art: Artifact, out: Path) -> BuildResult:
        parts.require()
        plan = make_plan(c, art)
        results: list[Any] = []
        for i in tqdm(range(shards), desc=f"{stage} merge parts", unit="part", disable=None):
            results += parts.results(i)
            link_tree(parts.path(i), out, skip=frozenset({RESULTS_FILE, COMPLETE_MARKER}))
        return plan.finish(results, out)

    path = run_stage(cfg, stage, merge).path
    if parts.folder.exists():
        parts.remove()
        log.info("%s: merged %d parts into %s; parts removed", stage, shards, path)
    return path
