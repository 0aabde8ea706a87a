"""The artifact store: one folder per stage output, keyed by what made it, published atomically.

Layout: ``<root>/<stage>/<name>-<key>/`` holding ``config.yaml`` (the resolved config), ``manifest.json``
(inputs, counts, summary, versions) and ``COMPLETE``, written last. A folder without ``COMPLETE`` is never
read. Builds happen in ``<root>/<stage>/.tmp-...`` and are renamed into place when done.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from e2e_scale.errors import MissingArtifactError, UserError

log = logging.getLogger(__name__)

COMPLETE_MARKER = "COMPLETE"
MANIFEST = "manifest.json"
RESOLVED_CONFIG = "config.yaml"
KEY_LENGTH = 10
_VERSIONED_PACKAGES = ("numpy", "pandas", "pyarrow", "h3", "trajdata", "opencv-python-headless", "torch")


def content_key(payload: Mapping[str, Any]) -> str:
    """Short, stable hash of a JSON-able mapping (sorted keys, so dict order never matters)."""
    blob = json.dumps(payload, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha1(blob.encode()).hexdigest()[:KEY_LENGTH]


@dataclass(frozen=True)
class Artifact:
    """Where one stage's output for one configuration lives, and whether it is finished."""

    stage: str
    name: str
    key: str
    root: Path
    inputs: Mapping[str, Artifact] = field(default_factory=dict)
    build_command: str = ""

    @property
    def path(self) -> Path:
        return self.root / self.stage / f"{self.name}-{self.key}"

    @property
    def complete(self) -> bool:
        return (self.path / COMPLETE_MARKER).is_file()

    def manifest(self) -> dict[str, Any]:
        return json.loads((self.path / MANIFEST).read_text())

    def require(self) -> Path:
        """The finished folder, or a one-line error naming the command that builds it."""
        if not self.complete:
            raise MissingArtifactError(
                f"stage '{self.stage}' has no finished artifact for this config (expected {self.path}); "
                f"build it with: {self.build_command}"
            )
        return self.path


def artifact_key(stage: str, schema_version: int, config: Any, inputs: Mapping[str, Artifact]) -> str:
    """Key of a stage output: the config subset that affects it, its inputs' keys and a schema version."""
    return content_key(
        {
            "stage": stage,
            "schema_version": schema_version,
            "config": config,
            "inputs": {name: art.key for name, art in sorted(inputs.items())},
        }
    )


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in ("e2e-scale", *_VERSIONED_PACKAGES):
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[name] = metadata.version(name)
    return versions


def host_record() -> dict[str, Any]:
    """The machine a build ran on (CPU model, cores, GPU): a stage's wall time means little without it."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    gpu = None
    torch = sys.modules.get("torch")  # only where the stage used torch: never imported for this
    if torch is not None:
        with contextlib.suppress(Exception):
            if torch.cuda.is_available():
                gpu = f"{torch.cuda.device_count()} x {torch.cuda.get_device_name(0)}"
    cores = os.cpu_count()
    return {"hostname": platform.node(), "cpu": cpu, "cores": cores, "usable_cores": usable, "gpu": gpu}


def git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


@dataclass
class BuildResult:
    """What a stage's build function reports back for the manifest."""

    counts: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


#: how long a build waits for another live process building the same artifact (parallel sweep jobs share
#: the data stages and frame caches) before giving up [s]; E2E_SCALE_LOCK_WAIT_S overrides it
LOCK_WAIT_S = 6 * 3600.0


@contextlib.contextmanager
def _build_lock(artifact: Artifact, wait_s: float | None = None) -> Iterator[None]:
    """One builder per artifact: a live builder is waited for, a lock left by a dead process taken over."""
    lock = artifact.path.with_name(f".{artifact.path.name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    if wait_s is None:
        wait_s = float(os.environ.get("E2E_SCALE_LOCK_WAIT_S", LOCK_WAIT_S))
    deadline, waiting, empty_since = time.monotonic() + wait_s, False, None
    while True:
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and _pid_alive(pid):
                if time.monotonic() >= deadline:
                    raise UserError(
                        f"another process (pid {pid}) is building {artifact.path}; "
                        f"wait for it or remove {lock}"
                    ) from None
                if not waiting:
                    log.info("waiting for pid %d, which is building %s", pid, artifact.path)
                    waiting = True
                time.sleep(0.5)
                continue
            if not pid:  # created a moment ago, its pid not written yet: give it a second
                empty_since = empty_since or time.monotonic()
                if time.monotonic() - empty_since < 1.0:
                    time.sleep(0.05)
                    continue
            lock.unlink(missing_ok=True)  # its builder is gone (or never wrote its pid)
            empty_since = None
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        break
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_leftovers(stage_dir: Path, name: str) -> None:
    """Temp folders of builds whose process died (SIGKILL, OOM): never read, so only disk to give back."""
    for folder in [*stage_dir.glob(f".tmp-{name}-*"), *stage_dir.glob(f".old-{name}-*")]:
        pid = folder.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def publish(
    artifact: Artifact,
    resolved_config_yaml: str,
    build: Any,
    force: bool = False,
) -> Path:
    """Build ``artifact`` with ``build(tmp_dir) -> BuildResult`` unless it is finished already.

    The build writes into a temporary folder; manifest and config go in, the folder is renamed into place,
    and the completion marker is written last, so a run killed at any point leaves no finished artifact.
    """
    if artifact.complete and not force:
        log.info("%s is up to date: %s (force=true rebuilds it)", artifact.stage, artifact.path)
        return artifact.path
    for name, upstream in artifact.inputs.items():
        if not upstream.complete:
            raise MissingArtifactError(
                f"stage '{artifact.stage}' needs '{name}' (expected {upstream.path}); "
                f"build it with: {upstream.build_command}"
            )
    with _build_lock(artifact):
        if artifact.complete and not force:  # the process this one waited for built it
            log.info("%s was built meanwhile by another process: %s", artifact.stage, artifact.path)
            return artifact.path
        stage_dir = artifact.path.parent
        _remove_leftovers(stage_dir, artifact.path.name)
        tmp = stage_dir / f".tmp-{artifact.path.name}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        started = time.time()
        try:
            result: BuildResult = build(tmp)
            manifest = {
                "stage": artifact.stage,
                "name": artifact.name,
                "key": artifact.key,
                "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "build_seconds": round(time.time() - started, 2),
                "inputs": {n: {"key": a.key, "path": str(a.path)} for n, a in artifact.inputs.items()},
                "counts": result.counts,
                "summary": result.summary,
                "versions": package_versions(),
                "git_revision": git_revision(),
                "host": host_record(),
            }
            (tmp / RESOLVED_CONFIG).write_text(resolved_config_yaml)
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str))
            old = stage_dir / f".old-{artifact.path.name}-{os.getpid()}"
            if artifact.path.exists():
                os.rename(artifact.path, old)
            os.rename(tmp, artifact.path)
            shutil.rmtree(old, ignore_errors=True)
            _atomic_write_text(artifact.path / COMPLETE_MARKER, manifest["created_utc"] + "\n")
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    log.info("%s written: %s", artifact.stage, artifact.path)
    return artifact.path
