"""`e2e-scale split`: geofenced, ODD-balanced train/val/test split (paper §3.1-3.2, appendix).

Reads the log folder named by the validate artifact (its manifest summary's ``source``), leaves out the
sessions validate quarantined and those without usable fixes (each listed with its reason), turns every
session into the H3 cells it visits, clusters sessions that share cells, allocates clusters to
train/val/test, and audits the result independently before anything is published.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import to_container
from e2e_scale.errors import UserError
from e2e_scale.geo.sessions import fix_stats, screen_by_stats, session_pass
from e2e_scale.logs import io
from e2e_scale.markdown import markdown_table
from e2e_scale.stages import _split_cut, registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
SESSIONS = "sessions.parquet"
CLUSTERS = "clusters.parquet"
EXCLUDED = "excluded.parquet"
CELLS = "cells.parquet"
ODD_REPORT = "odd_report.parquet"
REPORT = "report.md"
DROPPED = "dropped_states.parquet"  # split.cut_giant: states inside the dropped cells, in no split


def check_config(cfg: DictConfig) -> None:
    """Start-up checks of the split section: fail before any data is read."""
    from e2e_scale.geo import odd

    s = cfg.split
    ratios = dict(s.ratios)
    if set(ratios) != set(SPLITS) or any(v <= 0 for v in ratios.values()):
        raise UserError(f"split.ratios must give train, val and test each a share > 0 (got {ratios})")
    if abs(sum(ratios.values()) - 1.0) > 1e-6:
        raise UserError(f"split.ratios must sum to 1 (got {ratios}, sum {sum(ratios.values()):.6g})")
    odd.check_targets(to_container(s.odd_targets), "split.odd_targets")
    if not 0 <= s.resolution <= 15:
        raise UserError(f"split.resolution={s.resolution}: H3 resolutions are 0..15")
    if s.max_gap_m <= 0 or s.buffer_rings < 0 or s.restarts < 1 or not 0 < s.pool_share <= 1:
        raise UserError("split: need max_gap_m > 0, buffer_rings >= 0, restarts >= 1 and 0 < pool_share <= 1")
    if not 0 < s.cut_max_loss < 1:
        raise UserError(f"split.cut_max_loss={s.cut_max_loss}: need a fraction of the hours in (0, 1)")


def degenerate_line(
    split_hours: np.ndarray, ratios: np.ndarray, cluster_hours: np.ndarray, clusters_: pd.DataFrame, s
) -> str | None:
    """One line where the allocation is not the split asked for (``geo.allocation.degenerate``): the
    shares, the largest cluster and the options; None where it is."""
    from e2e_scale.geo.allocation import degenerate

    problems = degenerate(split_hours, ratios, cluster_hours, float(s.share_tolerance))
    if not problems:
        return None
    total = float(cluster_hours.sum())
    got = ", ".join(
        f"{n} {h / total:.2%} (target {r:.0%})" for n, h, r in zip(SPLITS, split_hours, ratios, strict=True)
    )
    big = clusters_.loc[int(np.argmax(cluster_hours))]
    return (
        f"split: no leak-free split reaches the targets: {'; '.join(problems)}; shares {got}; "
        f"largest cluster {int(big['cluster'])}: {int(big['sessions'])} session(s), "
        f"{float(big['hours']):.3g} h, {int(big['cells'])} cells in {big['regions']}; options: add sessions "
        f"from other places, a finer split.resolution (now {s.resolution}) or split.buffer_rings=0 "
        f"(now {s.buffer_rings}) to part clusters that only touch, other split.ratios, or "
        "split.allow_degenerate=true to publish it anyway"
    )


def _markdown(df: pd.DataFrame) -> list[str]:
    return markdown_table(df, float_format="{:.4f}").splitlines()


def build(cfg: DictConfig, artifact: Artifact, out: Path, validated: Reader, source: Path) -> BuildResult:
    """The split of ``source``'s sessions that ``validated`` (validate's reader) did not quarantine."""
    from e2e_scale.geo import allocation, audit, clusters, figures, odd

    s = cfg.split
    sessions_all = io.read_table(source, "sessions.parquet")
    stats = pd.concat(
        [fix_stats(c) for c in io.session_chunks(source, "ego_states.parquet", ["session_id", "lat", "lon"])]
    )
    stats = stats.groupby(level=0, sort=False).sum()  # one row per session, were a table's runs cut
    screen = screen_by_stats(sessions_all, stats, validated.sessions())
    excluded = screen[screen["reason"] != ""].reset_index(drop=True)
    kept_ids = screen.loc[screen["reason"] == "", "session_id"]
    sessions = sessions_all[sessions_all["session_id"].isin(kept_ids)].reset_index(drop=True)
    if sessions.empty:
        raise UserError(
            f"no session of {source} can be split: all {len(screen)} excluded; see {out / REPORT}"
        )
    code = pd.Index(sessions["session_id"])
    chunks = io.session_chunks(source, "ego_states.parquet", odd.EGO_COLUMNS, sessions=code)
    per = session_pass(chunks, sessions, code, stats, s)
    session_hours, session_odd, inc, nan_fixes = per.hours, per.odd, per.incidences, per.nan_fixes

    # geofence clusters
    cell_code, uniques = clusters.relabel(inc.cell)
    links = clusters.ring_links(uniques, int(s.buffer_rings))
    ratios = np.array([float(s.ratios[k]) for k in SPLITS])
    cut_summary, dropped_runs = None, None
    if s.cut_giant:
        inc, cut_summary, dropped_runs = _split_cut.cut_giant_pool(
            source, sessions, code, per, inc, cell_code, uniques, links, s
        )
        session_hours, session_odd = per.hours, per.odd
        cell_code, uniques = clusters.relabel(inc.cell)
        links = clusters.ring_links(uniques, int(s.buffer_rings))
    label = clusters.session_clusters(inc.session, cell_code, len(sessions), len(uniques), links)
    n_clusters = int(label.max()) + 1
    cluster_hours = np.bincount(label, weights=session_hours, minlength=n_clusters)
    cluster_odd = np.zeros((n_clusters, session_odd.shape[1]))
    np.add.at(cluster_odd, label, session_odd)

    # allocation
    targets = odd.resolve_targets(to_container(s.odd_targets), session_odd.sum(axis=0))  # speed: the pool's
    target = odd.LAYOUT.target_vector(targets)
    result = allocation.allocate(
        cluster_hours,
        cluster_odd,
        ratios,
        target,
        seed=int(s.seed),
        restarts=int(s.restarts),
        growth=allocation.Growth(float(s.odd_weight), float(s.pool_share), float(s.oversize)),
    )
    split_idx = result.split[label]
    split_name = np.asarray(SPLITS, dtype=object)[split_idx]

    # independent leakage audit, before anything is written
    verdict = audit.audit_leakage(inc.cell, split_name[inc.session], int(s.buffer_rings))
    if not verdict.passed:
        raise UserError(
            f"leakage audit failed: {verdict.shared_cells} cell(s) shared by two splits, "
            f"{verdict.adjacent_pairs} "
            f"neighbouring pair(s) within {verdict.buffer_rings} ring(s), e.g. {verdict.examples[:3]}; "
            "no split was written"
        )

    # tables
    total_hours = float(session_hours.sum())
    shares = odd.shares_frame(session_odd, list(sessions["session_id"]))
    n_cells = np.bincount(inc.session, minlength=len(sessions))
    session_table = pd.DataFrame(
        {
            "session_id": sessions["session_id"],
            "region": sessions["region"],
            "cluster": label,
            "split": split_name,
            "hours": session_hours,
            "cells": n_cells,
            "nan_fixes": pd.Series(nan_fixes).reindex(range(len(sessions)), fill_value=0).to_numpy(np.int64),
        }
    )
    session_table = pd.concat([session_table, shares.reset_index(drop=True)], axis=1)
    cells_per_cluster = pd.Series(cell_code).groupby(label[inc.session]).nunique()
    regions = sessions.groupby(label)["region"].agg(lambda r: ",".join(sorted(set(r))))
    cluster_table = pd.DataFrame(
        {
            "cluster": np.arange(n_clusters),
            "split": np.asarray(SPLITS, dtype=object)[result.split],
            "sessions": np.bincount(label, minlength=n_clusters),
            "hours": cluster_hours,
            "share_of_hours": cluster_hours / total_hours,
            "cells": cells_per_cluster.reindex(range(n_clusters), fill_value=0).to_numpy(np.int64),
            "regions": regions.reindex(range(n_clusters)).to_numpy(),
        }
    )
    cluster_table = pd.concat(
        [cluster_table, odd.shares_frame(cluster_odd, list(range(n_clusters))).reset_index(drop=True)], axis=1
    )

    split_hours = np.bincount(result.split, weights=cluster_hours, minlength=len(SPLITS))
    split_odd = np.stack([cluster_odd[result.split == k].sum(axis=0) for k in range(len(SPLITS))])
    tv = odd.tv_distance(split_odd, target)
    unknown = odd.unknown_shares(split_hours, split_odd)  # balanced on known classes; unknown reported
    split_shares = odd.shares_frame(split_odd, list(SPLITS))
    rows = []
    for k, name in enumerate(SPLITS):
        for col in odd.LAYOUT.columns:
            dim, cat = col.split(":")
            rows.append(
                {
                    "group": name,
                    "dimension": dim,
                    "category": cat,
                    "share": float(split_shares.loc[name, col]),
                    "target": float(targets[dim][cat]),
                    "tv": float(tv[k, odd.LAYOUT.dims.index(dim)]),
                }
            )
    odd_report = pd.DataFrame(rows)

    session_table.to_parquet(out / SESSIONS, index=False)
    cluster_table.to_parquet(out / CLUSTERS, index=False)
    excluded.to_parquet(out / EXCLUDED, index=False)
    odd_report.to_parquet(out / ODD_REPORT, index=False)
    pd.DataFrame(
        {"session_id": pd.Categorical.from_codes(inc.session, categories=code), "cell": inc.cell}
    ).to_parquet(out / CELLS, index=False)

    # figures
    figures.odd_bars(odd_report, out / "odd_report.png", "ODD mix per split (black: target)")
    fix = per.map_fixes
    figures.split_map(
        pd.DataFrame(
            {
                "region": sessions["region"].to_numpy()[fix["code"]],
                "lat": fix["lat"],
                "lon": fix["lon"],
                "split": split_name[fix["code"]],
                "session_id": sessions["session_id"].to_numpy()[fix["code"]],
            }
        ),
        out / "map.png",
    )
    figures.cluster_histogram(cluster_hours, out / "cluster_sizes.png")

    largest = int(np.argmax(cluster_hours))
    per_split = {
        name: {
            "hours": round(float(split_hours[k]), 4),
            "share": round(float(split_hours[k] / total_hours), 4),
            "target_share": float(ratios[k]),
            "hour_error": round(float(split_hours[k] / (ratios[k] * total_hours) - 1.0), 4),
            "sessions": int((split_idx == k).sum()),
            "clusters": int((result.split == k).sum()),
            "tv": {d: round(float(tv[k, j]), 4) for j, d in enumerate(odd.LAYOUT.dims)},
            "unknown_share": {d: round(float(unknown[k, j]), 4) for j, d in enumerate(odd.LAYOUT.dims)},
        }
        for k, name in enumerate(SPLITS)
    }
    empty = [name for k, name in enumerate(SPLITS) if split_hours[k] == 0]
    if empty:
        log.warning("split(s) %s got no cluster: every remaining cluster was too large for them", empty)
    degenerate = degenerate_line(split_hours, ratios, cluster_hours, cluster_table, s)
    if degenerate and not s.allow_degenerate:
        raise UserError(degenerate)
    if degenerate:
        log.warning("%s", degenerate)
    oversized = cluster_table[cluster_table["hours"] > ratios[0] * total_hours]
    summary = {
        "source": str(source),
        "sessions": len(sessions),
        "excluded_sessions": len(excluded),
        "clusters": n_clusters,
        "cells": len(uniques),
        "hours": round(total_hours, 4),
        "largest_cluster_share": round(float(cluster_hours[largest] / total_hours), 4),
        "clusters_larger_than_train_share": len(oversized),
        "empty_splits": empty,
        "splits": per_split,
        "odd_targets": targets,
        "pool_target_dimensions": [d for d in odd.POOL_DIMENSIONS if d not in s.odd_targets],
        "objective": round(result.objective, 5),
        "best_restart": result.seed,
        "audit": verdict.as_dict(),
        "cell_conversions": inc.points,
        "grid_path_fills": inc.path_fills,
    }
    if degenerate:  # published under split.allow_degenerate=true: the report says so
        summary["degenerate"] = degenerate
    if cut_summary is not None:
        summary["cut_giant"] = cut_summary
        dropped_runs.to_parquet(out / DROPPED, index=False)
    (out / REPORT).write_text(render_report(summary, cluster_table, excluded, nan_fixes, sessions, cfg))
    counts = {
        "sessions": len(sessions),
        "excluded_sessions": len(excluded),
        "clusters": n_clusters,
        "cells": len(uniques),
        "incidences": len(inc.session),
    }
    return BuildResult(counts=counts, summary=summary)


def render_report(
    summary: dict,
    clusters_: pd.DataFrame,
    excluded: pd.DataFrame,
    nan_fixes: pd.Series,
    sessions: pd.DataFrame,
    cfg: DictConfig,
) -> str:
    from e2e_scale.geo import odd

    s = cfg.split
    audit_ = summary["audit"]
    lines = [
        f"# Geofenced split of `{summary['source']}`",
        "",
        f"H3 resolution {s.resolution}, gaps over {s.max_gap_m} m densified, "
        f"buffer {s.buffer_rings} ring(s); "
        f"{summary['sessions']} sessions ({summary['hours']:.3f} h) in {summary['clusters']} clusters over "
        f"{summary['cells']} cells; largest cluster {summary['largest_cluster_share']:.1%} of the hours.",
        "",
        f"Allocation: best of {s.restarts} restarts (restart {summary['best_restart']}), objective "
        f"{summary['objective']} = sum over splits of |hours/target - 1| + {s.odd_weight} x mean TV "
        f"over {', '.join(odd.LAYOUT.dims)}"
        + (
            f"; target of {', '.join(summary['pool_target_dimensions'])}: the pool's own mix (the paper "
            "prints none)."
            if summary["pool_target_dimensions"]
            else "."
        ),
        "",
        *(
            [f"**Degenerate split, published with split.allow_degenerate=true:** {summary['degenerate']}", ""]
            if summary.get("degenerate")
            else []
        ),
        *_split_cut.report_lines(summary.get("cut_giant")),
        f"**Leakage audit: {'passed' if audit_['passed'] else 'FAILED'}** — {audit_['cells_checked']} cells "
        f"checked, {audit_['shared_cells']} shared by two splits, "
        f"{audit_['adjacent_pairs']} neighbouring pairs "
        f"across splits within {audit_['buffer_rings']} ring(s).",
        "",
        "## Splits: hours against share, TV distance of the ODD mix against the target",
        "",
    ]
    table = pd.DataFrame(
        [
            {
                "split": k,
                "hours": v["hours"],
                "share": v["share"],
                "target": v["target_share"],
                "hour error": v["hour_error"],
                "sessions": v["sessions"],
                "clusters": v["clusters"],
                **{f"TV {d}": v["tv"][d] for d in odd.LAYOUT.dims},
                **{f"unknown {d}": v["unknown_share"][d] for d in odd.LAYOUT.dims},
            }
            for k, v in summary["splits"].items()
        ]
    )
    lines += [
        *_markdown(table),
        "",
        "ODD shares and TV distances are over the known classes only; `unknown <dimension>` is the share of "
        "each split's hours whose class is unknown there (an `unknown` road type or surface, a null "
        "`start_time_utc`: no solar class, a NaN speed).",
        "",
        "Bar chart: `odd_report.png`; map: `map.png`; cluster sizes: `cluster_sizes.png`.",
        "",
        "## Largest clusters",
        "",
    ]
    big = clusters_.sort_values("hours", ascending=False).head(10)
    lines += _markdown(big[["cluster", "split", "sessions", "hours", "share_of_hours", "cells", "regions"]])
    lines.append("")
    if summary["clusters_larger_than_train_share"]:
        lines += [
            f"**{summary['clusters_larger_than_train_share']} cluster(s) hold more hours than the whole "
            "train share**: the hour shares cannot be met; they were given to train.",
            "",
        ]
    if summary["empty_splits"]:
        lines += [
            f"**Empty split(s): {', '.join(summary['empty_splits'])}** — every cluster was too large "
            "for their hour target (see `split.oversize`).",
            "",
        ]
    lines += ["## Excluded sessions", ""]
    lines += _markdown(excluded) if len(excluded) else ["None."]
    lines += ["", "## Sessions with NaN fixes (kept; those fixes skipped for cells and solar class)", ""]
    if len(nan_fixes):
        lines += _markdown(
            pd.DataFrame(
                {
                    "session_id": sessions["session_id"].to_numpy()[nan_fixes.index],
                    "NaN fixes": nan_fixes.to_numpy(),
                }
            )
        )
    else:
        lines.append("None.")
    lines.append("")
    return "\n".join(lines)


class SplitReader(Reader):
    """A finished split: sessions with their split and cluster, clusters, cells, the ODD report."""

    @property
    def source(self) -> Path:
        """The log folder the split was made from (the one validate checked)."""
        return Path(self.summary["source"])

    def sessions(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / SESSIONS)

    def clusters(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / CLUSTERS)

    def excluded(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / EXCLUDED)

    def cells(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / CELLS)

    def odd_report(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / ODD_REPORT)

    def dropped_states(self) -> pd.DataFrame:
        """States in no split (``split.cut_giant``): session_id, start, end (one past the last state
        index); empty without a cut. A stage that reads a session's states leaves these out."""
        path = self.path / DROPPED
        if not path.exists():
            return pd.DataFrame({"session_id": [], "start": [], "end": []})
        return pd.read_parquet(path)


class Split(Stage):
    name = "split"
    help = "geofenced, ODD-balanced train/val/test split on H3 cells"
    schema_version = 3  # 3: speed bins in the ODD objective, and each split's unknown ODD share
    inputs = (Input("validate"),)
    reader = SplitReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        # workers and the map figure's sampling do not change the tables; whether a degenerate split may be
        # published does not either (run() refuses one built with allow_degenerate when it is off)
        exclude = ("workers", "map_stride", "share_tolerance", "allow_degenerate")
        if not cfg.split.cut_giant:  # off, the cut's keys change nothing: the key stays as it was
            exclude += ("cut_giant", "cut_max_loss")
        return cfg.run_name, section(cfg.split, exclude=exclude)

    def check(self, cfg: DictConfig) -> None:
        check_config(cfg)

    def run(self, cfg: DictConfig) -> Path:
        check_config(cfg)
        overrides = task_overrides()
        validated = registry.read("validate", cfg, overrides)
        source = validated.usable_source()
        built = run_stage(cfg, "split", lambda c, art, tmp: build(c, art, tmp, validated, source))
        out, summary = built.path, built.summary
        if summary.get("degenerate") and not cfg.split.allow_degenerate:
            raise UserError(f"{summary['degenerate']} (the split at {out} was published with it)")
        for name, v in summary["splits"].items():
            unknown = {d: x for d, x in v.get("unknown_share", {}).items() if x > 0}
            log.info(
                "split %-5s %8.3f h (%.2f%%, target %.0f%%), %d clusters, TV %s%s",
                name,
                v["hours"],
                100 * v["share"],
                100 * v["target_share"],
                v["clusters"],
                v["tv"],
                f", unknown share {unknown}" if unknown else "",
            )
        log.info(
            "split: %d sessions, %d clusters (largest %.1f%% of hours), %d excluded, audit %s -> %s",
            summary["sessions"],
            summary["clusters"],
            100 * summary["largest_cluster_share"],
            summary["excluded_sessions"],
            "passed" if summary["audit"]["passed"] else "FAILED",
            out,
        )
        return out


STAGE = Split()
