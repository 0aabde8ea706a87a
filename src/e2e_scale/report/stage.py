"""`e2e-scale report`: the whole study in one document, every stage's tables and figures in the paper's order.

Gathers the study's artifacts through the store (:mod:`e2e_scale.study`: data stages, plan, every run of the
grid, fit-laws, closed-loop), has :func:`e2e_scale.report.document.write` turn them into one document (it
opens with the protocol table: where this config departs from the paper's) and writes ``report.md`` and a
self-contained ``report.html`` (figures inlined as base64) into its artifact, with the figures it shows
under ``figures/``; the latest report of a root is also at ``<root>/report/report.md|html``. The data stages
and fit-laws are required (a one-line error names the command); a missing optional part (plan,
closed-loop) is a line with the command that builds it.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.stages.registry import build_command, current_overrides
from e2e_scale.store import Artifact, BuildResult
from e2e_scale.study import Study, find, profile_name

log = logging.getLogger(__name__)

REPORT_MD = "report.md"
REPORT_HTML = "report.html"


def write_atomic(path: Path, text: str) -> None:
    """Write through a temporary file and ``os.replace``: a reader never sees half a report."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def build(cfg: DictConfig, artifact: Artifact, out: Path, found: Study) -> BuildResult:
    from e2e_scale.report.document import write
    from e2e_scale.report.writer import Commands

    commands = Commands(
        report=build_command("report", found.overrides), pipeline=build_command("pipeline", found.overrides)
    )
    doc = write(found, out, commands)
    (out / REPORT_MD).write_text(doc.markdown())
    profile = profile_name(cfg, found.overrides)
    if cfg.report.html:
        (out / REPORT_HTML).write_text(doc.html(out, f"e2e-scale study report: {profile}"))
    counts = {
        "figures": len(doc.images()),
        "tables": doc.count("table"),
        "artifacts": len(found.keys()),
        "runs_evaluated": len(found.evaluated()),
        "runs_driven": len(found.driven()),
    }
    return BuildResult(counts=counts, summary={"sections": doc.headings(2), "profile": profile})


def publish_latest(path: Path, root: Path) -> tuple[Path, Path | None]:
    """Copy the artifact's report to ``<root>/report/`` (links point into the artifact's figures)."""
    from e2e_scale.report.writer import FIGURES

    md = (path / REPORT_MD).read_text().replace(f"]({FIGURES}/", f"]({path.name}/{FIGURES}/")
    top = root / "report"
    write_atomic(top / REPORT_MD, md)
    html_src = path / REPORT_HTML
    if html_src.is_file():
        write_atomic(top / REPORT_HTML, html_src.read_text())
        return top / REPORT_MD, top / REPORT_HTML
    return top / REPORT_MD, None


def run(cfg: DictConfig) -> Path:
    found = find(cfg, task_overrides())
    found.require("report")
    path = run_stage(cfg, "report", lambda c, art, tmp: build(c, art, tmp, found)).path
    md, page = publish_latest(path, Path(cfg.paths.root))
    log.info("report: %s%s", md, f" and {page}" if page else "")
    return path


class ReportReader(Reader):
    """The study's report: ``report.md`` and the self-contained ``report.html``."""

    @property
    def markdown_path(self) -> Path:
        return self.path / REPORT_MD


class Report(Stage):
    name = "report"
    help = "the study's report: every table and figure in the paper's order, report.md and report.html"
    schema_version = 2  # 2: the report opens with the protocol table
    volatile = True  # keyed by which artifacts of the study exist
    reader = ReportReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        found = find(cfg, current_overrides())
        found.require("report")  # one line naming the command of the first missing data stage or fit-laws
        # keyed by exactly which artifacts exist: a new evaluate or closed-loop run gives a new report
        return f"{cfg.run_name}-study", {"report": section(cfg.report), "artifacts": found.keys()}

    @property
    def inputs(self) -> tuple[Input, ...]:  # type: ignore[override]
        """The report reads every other step of the study (a stage added beside them gets a section)."""
        return tuple(
            Input(name, fan_in=True)
            for name, s in registry.stages().items()
            if name != self.name and s.study_step
        )

    def enabled(self, cfg: DictConfig) -> bool:
        return bool(cfg.pipeline.report)

    def run(self, cfg: DictConfig) -> Path:
        return run(cfg)


STAGE = Report()
