"""The report's section after the laws: the data-collection plan (plan-data), where the study built it."""

from __future__ import annotations

from e2e_scale.report.writer import Writer, pct
from e2e_scale.stages import registry
from e2e_scale.study import Study


def plan_data_section(w: Writer, s: Study) -> None:
    """plan-data's plain-language lines, its expected gains and figure; nothing where it is switched off."""
    art = s.optional.get("plan-data")
    if art is None:
        return
    d = w.doc
    d.h(2, "5b. Data-collection plan (plan-data)")
    if not art.complete:
        d.p(f"Not built: the plan for `plan_data.targets` comes from `{art.build_command}`.")
        return
    reader = registry.reader_of(art)
    sm = reader.summary
    d.p(
        f"Extra hours beyond the {sm.get('current_hours', 0):,.4g} h the laws of {sm.get('group')} were "
        f"fitted up to, for each target of `plan_data.targets` (artifact `{art.path.name}`, plan.md and "
        "plan.csv):"
    )
    d.bullets([str(line) for line in sm.get("lines", [])])
    gains = reader.gains()
    if not gains.empty:
        cols = {"scenario": "action type", "natural_gain": "natural mix", "curated_gain": "curated"}
        view = gains[[c for c in cols if c in gains.columns]].rename(columns=cols)
        for c in ("natural mix", "curated"):
            if c in view.columns:
                view[c] = view[c].map(pct)
        d.p("Expected change of every action type's FDE with all targets planned at once:")
        d.table(view)
    w.copy_figure(art, "figures/plan.png", "plan-data: extra hours against the error reduction aimed at")
    check_section(w, reader)


def check_section(w: Writer, reader) -> None:
    """The plan's assumption: untested, or the held-out test's verdict with each seed's measurement."""
    d, sm = w.doc, reader.summary
    if sm.get("assumption_text"):
        d.p(f"**Assumption ({sm.get('assumption', 'untested')}).** {sm['assumption_text']}")
    check = reader.check()
    if check.empty:
        return
    view = check.assign(
        seed=check["seed"].astype(int),
        **{c: check[c].map(lambda v: f"{v:.3g}") for c in ("value", "lo", "hi", "own_hours", "total_hours")},
    )[["rung", "kind", "seed", "value", "lo", "hi", "own_hours", "total_hours"]]
    view.columns = [
        "rung",
        "",
        "seed",
        "measured [m]",
        "lo",
        "hi",
        "own-hours model [m]",
        "total-hours model [m]",
    ]
    c = sm.get("check", {})
    info = c.get("rung_info", {})
    d.p(
        f"The held-out test (`pipeline.plan_check`, `check.csv`): {c.get('scenario')} "
        f"{c.get('split', 'test')} FDE of the curated rung {c.get('curated_rung')} "
        f"({info.get('hours', 0):.3g} h, {info.get('action_share', 0):.1%} {c.get('scenario')}) against "
        f"the natural rung {c.get('rung')} ({info.get('natural_hours', 0):.3g} h, "
        f"{info.get('natural_action_share', 0):.1%}); the pool holds {info.get('pool_action_share', 0):.1%}. "
        + ("The plan is the natural mix alone (the fallback)." if sm.get("fallback") else "")
    )
    d.table(view)
