"""What a narrower test interval costs: denser frames of the same sessions, or more held-out sessions.

For each evaluated run given (its ``evaluate`` artifact folders, or every run of a study by its overrides),
pools the per-sample errors of its val and test sessions (``errors.parquet``) and prints the width of the
block-bootstrap FDE interval (``evaluate.interval``) for k of those sessions (random subsets, averaged) at
several frame spacings: thinning the frames by n keeps every n-th sample of a session. Denser frames cost
rendering and evaluation in proportion to the frames; more sessions cost training hours (the split's shares).
Run:
    .venv/bin/python scripts/held_out_widths.py outputs/evaluate/demo-8h-rn18-front-s0-<key> ...
    .venv/bin/python scripts/held_out_widths.py profile=demo paths.root=outputs
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from e2e_scale.training import intervals

log = logging.getLogger("held_out_widths")

THINNING = (1, 2, 4, 10)  # keep every n-th sample of a session
SUBSETS = 20  # random session subsets per size


def width(t: pd.DataFrame, iv) -> float:
    """Width of the FDE interval of samples ``t`` (session_id, timestamp_s, fde) [m]."""
    boot = intervals.resampling(
        t["session_id"].to_numpy(),
        t["timestamp_s"].to_numpy(float),
        float(iv.block_s),
        int(iv.replicates),
        float(iv.level),
        int(iv.seed),
    )
    rep = intervals.replicate_means({"fde": t["fde"].to_numpy(float)}, boot)["fde"]
    lo, hi = intervals.percentile(rep, boot.level)
    return float(hi - lo)


def thin(t: pd.DataFrame, n: int) -> pd.DataFrame:
    order = t.groupby("session_id").cumcount().to_numpy()
    return t[order % n == 0]


def table(errors: pd.DataFrame, iv, seed: int = 0) -> pd.DataFrame:
    """Mean interval width for k sessions (rows) x frame thinning (columns), over random session subsets."""
    t = errors[errors["split"].isin(["val", "test"])].sort_values(["session_id", "state_index"])
    ids = np.array(sorted(t["session_id"].unique()))
    rng = np.random.default_rng(seed)
    sizes = sorted({k for k in (2, 4, 8, len(ids)) if k <= len(ids)})
    rows = []
    for k in sizes:
        draws = [ids] if k == len(ids) else [rng.choice(ids, k, replace=False) for _ in range(SUBSETS)]
        row = {"sessions": k, "samples": np.mean([t["session_id"].isin(d).sum() for d in draws])}
        for n in THINNING:
            row[f"x{n}"] = np.mean([width(thin(t[t["session_id"].isin(d)], n), iv) for d in draws])
        rows.append(row)
    return pd.DataFrame(rows)


def runs(argv: list[str]) -> list[Path]:
    if argv and all(Path(a).is_dir() for a in argv):
        return [Path(a) for a in argv]
    from e2e_scale import study

    s = study.load(argv)
    return [r.evaluate.path for r in sorted(s.evaluated(), key=lambda r: r.hours)]


def main(argv: list[str]) -> None:
    folders = runs(argv)
    if not folders:
        log.error("no evaluated run for %s", argv)
        return
    for folder in folders:
        cfg = OmegaConf.load(folder / "config.yaml")
        errors = pd.read_parquet(folder / "errors.parquet")
        ordered = errors.sort_values(["session_id", "timestamp_s"])
        spacing = ordered.groupby("session_id")["timestamp_s"].diff()
        print(
            f"{folder.name}: val+test sessions pooled, samples every {spacing.median():g} s; "
            f"{float(cfg.evaluate.interval.level):.0%} FDE interval width [m] for k sessions x thinning"
        )
        print(table(errors, cfg.evaluate.interval).round(3).to_string(index=False))


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main(sys.argv[1:])
