"""The report's hardware section: the machine and wall time of every stage, what ``train.precision=auto``
and the frame source chose per run, and what ``pipeline.budget_s`` shrank."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from e2e_scale import __version__
from e2e_scale.report.writer import Writer, num
from e2e_scale.stages import registry
from e2e_scale.store import git_revision, host_record
from e2e_scale.study import Study


def hardware_section(w: Writer, s: Study) -> None:
    d = w.doc
    d.h(2, "7. Hardware and wall time")
    man = s.manifests()
    me = host_record()
    d.p(
        f"This report: built {datetime.now(UTC).isoformat(timespec='seconds')} on `{me['hostname']}` "
        f"({me['cpu']}, {me['cores']} cores, GPU: {me['gpu'] or 'none'}) by e2e-scale {__version__}, git "
        f"{(git_revision() or 'unknown')[:12]}. Wall time is each artifact's `build_seconds` (its manifest), "
        "summed over the grid for train, evaluate and closed-loop; the machine is the one that built it."
    )
    if man.empty:
        return
    man = man.assign(
        machine=[
            f"{h} ({cpu}, {int(c)} cores, GPU: {g or 'none'})" if h else "unknown (built before host records)"
            for h, cpu, c, g in zip(
                man["hostname"], man["cpu"], man["cores"].fillna(0), man["gpu"], strict=True
            )
        ]
    )
    rows = []
    built = set(man["stage"])
    for stage in [st for st in registry.stages() if st in built]:  # the registry's order: data stages first
        g = man[man["stage"] == stage]
        rows.append(
            {
                "stage": stage,
                "artifacts": len(g),
                "wall time [s]": num(g["build_seconds"].sum(), 1),
                "per artifact [s]": num(g["build_seconds"].mean(), 1),
                "built on": "; ".join(sorted(set(g["machine"]))),
            }
        )
    rows.append(
        {
            "stage": "**total**",
            "artifacts": len(man),
            "wall time [s]": num(man["build_seconds"].sum(), 1),
            "per artifact [s]": "",
            "built on": "",
        }
    )
    d.table(pd.DataFrame(rows))
    speed_choices(w, s)
    sizing_note(w, s)


def sizing_note(w: Writer, s: Study) -> None:
    """What ``pipeline.budget_s`` predicted on this machine and shrank (``<paths.root>/.sizing/``)."""
    path = Path(str(s.cfg.paths.root)) / ".sizing" / "pipeline.json"
    if not path.is_file():
        return
    doc = json.loads(path.read_text())
    shrunk = "; ".join(doc.get("steps") or []) or "nothing (the prediction is within the budget)"
    probes = ", ".join(
        f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in doc.get("probe", {}).items()
    )
    w.doc.p(
        f"Sized to a budget: `pipeline.budget_s={doc['budget_s']:g}` predicted "
        f"{sum(doc['predicted_s'].values()):.0f} s on {doc.get('cpu_model', '?')} from its probes "
        f"({probes}) "
        f"and shrank the study: {shrunk} "
        f"(predicted after: {doc['after_s']:.0f} s{'' if doc.get('holds', True) else ', still over'})."
    )


def speed_choices(w: Writer, s: Study) -> None:
    """What ``train.precision=auto`` chose for each run on the machine that trained it, and why; where
    its frames came from (the frame cache's budget, JPEGs decoded on cpu or gpu)."""
    rows, frame_rows = [], []
    for r in s.runs:
        train = r.artifacts.get("train")
        if train is None or not train.complete:
            continue
        summary = registry.reader_of(train).summary
        if fr := summary.get("frames"):
            frame_rows.append(
                {
                    "run": r.label,
                    "frames": fr.get("source"),
                    "why": fr.get("reason"),
                    "cache [GB]": fr.get("cache_gb"),
                    "budget [GB]": fr.get("budget_gb"),
                    "free disk [GB]": fr.get("free_disk_gb"),
                    "RAM [GB]": fr.get("ram_gb"),
                }
            )
        probe = summary.get("precision_probe") or {}
        if not probe:
            continue
        machine = probe.get("machine") or {}
        rows.append(
            {
                "run": r.label,
                "requested": probe.get("requested"),
                "used": probe.get("resolved"),
                "layout": summary.get("memory_format", "contiguous"),
                "why": probe.get("reason"),
                "CPU": f"{machine.get('cpu_model', '?')}, {machine.get('cpu_capability', '?')}, "
                f"AMX {'yes' if machine.get('amx') else 'no'}, {machine.get('threads', '?')} thread(s)"
                + (f", oneDNN capped at {isa}" if (isa := machine.get("onednn_max_isa")) else ""),
            }
        )
    if rows:
        w.doc.p(
            "Speed choices: `train.precision=auto` times the run's own training step in fp32 and bf16 on the "
            "machine that trains it and keeps bf16 only where it is clearly faster; the resolved value is "
            "part of the run's key. `train.memory_format=auto` takes the encoder's layout (contiguous or "
            "channels-last) from the same probe; it changes speed, not the model, and is not in the key."
        )
        w.doc.table(pd.DataFrame(rows))
    if frame_rows:
        w.doc.p(
            "Frames: the decoded frame cache where it fits `train.frame_cache_budget_gb` (auto: half the "
            "free disk at the artifact root and half the RAM, so the page cache holds it), else JPEGs "
            "decoded on the fly (`train.decode`: cv2 in the workers, or batched on the GPU)."
        )
        w.doc.table(pd.DataFrame(frame_rows))
