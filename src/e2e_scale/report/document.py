""":func:`write`: the study report as a document, section by section in the paper's order."""

from __future__ import annotations

from pathlib import Path

from e2e_scale.markdown import Doc
from e2e_scale.report.closed_loop_diagnosis import closed_loop_diagnosis_section
from e2e_scale.report.data import (
    dataset_section,
    header,
    protocol_section,
    schedules_section,
    training_devices,
)
from e2e_scale.report.fit import fit_sections
from e2e_scale.report.plan_data import plan_data_section
from e2e_scale.report.results import (
    closed_loop_section,
    hardware_section,
    open_loop_section,
    scaling_section,
)
from e2e_scale.report.writer import Commands, Writer
from e2e_scale.study import Study


def write(s: Study, out: Path, commands: Commands) -> Doc:
    """The report of study ``s``: its document, with every figure it shows copied or drawn under ``out``."""
    r = s.cfg.report
    split = str(s.cfg.fit_laws.split)
    w = Writer(out, int(r.dpi), commands)
    header(w, s)
    protocol_section(w, s, training_devices(s))
    dataset_section(w, s)
    schedules_section(w, s)
    open_loop_section(w, s, split, int(r.sample_runs))
    scaling_section(w, s, split)
    fit_sections(w, s)
    plan_data_section(w, s)
    closed_loop_section(w, s, split, int(r.sample_runs))
    closed_loop_diagnosis_section(w, s)
    other_stages_section(w, s)
    hardware_section(w, s)
    return w.doc


#: stages whose outputs the sections above show; any other stage of the study gets a section of its own
SHOWN = {"generate", "validate", "split", "label", "make-splits", "plan", "plan-data"}


def other_stages_section(w: Writer, s: Study) -> None:
    """A section per study stage the report has no section for (a stage added to the study): its help line
    and its reader's headline figures, so nothing the study built is left out."""
    from e2e_scale.stages import registry

    for stage, reader in s.readers().items():
        if stage in SHOWN:
            continue
        w.doc.h(2, f"{stage}")
        w.doc.p(f"{registry.get(stage).help} (artifact `{reader.path.name}`).")
        table = reader.report_table()
        if table.empty:
            w.doc.p("It reports no headline figure.")
        else:
            w.doc.table(table)
