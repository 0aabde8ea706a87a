"""How wide each rung's test interval is, what denser frames would buy, and which rises are noise.

Reads every evaluated run of a study (``e2e_scale.study.load`` with the same overrides as the pipeline)
and prints, per rung: samples, resampling blocks, FDE with its block-bootstrap interval at the configured
level and its width; the width when the test frames are thinned to 2x and 4x their spacing (how the width
scales with frame density, at the same sessions); and the paired interval of the FDE difference between
consecutive rungs (replicate b of both rungs resamples the same blocks). Run:
    .venv/bin/python scripts/interval_widths.py profile=demo paths.root=outputs
"""

from __future__ import annotations

import logging
import sys

from e2e_scale import study
from e2e_scale.stages import registry
from e2e_scale.training import intervals

log = logging.getLogger("interval_widths")


def main(overrides: list[str]) -> None:
    s = study.load(overrides)
    iv = s.cfg.evaluate.interval
    split = str(s.cfg.fit_laws.split)
    runs = sorted(s.evaluated(), key=lambda r: (r.backbone, r.cameras, r.seed, r.hours))
    if not runs:
        log.error("no evaluated run for %s", overrides)
        return
    print(
        f"{split} split, {float(iv.level):.0%} intervals, blocks of {float(iv.block_s):g} s, "
        f"{iv.replicates} replicates"
    )
    print(
        f"{'run':28s} {'n':>5s} {'blocks':>6s} {'FDE [lo, hi]':>24s} {'width':>6s} "
        f"{'x2 spacing':>10s} {'x4':>6s}"
    )
    previous = None
    for r in runs:
        e = registry.reader_of(r.evaluate).errors()
        t = e[e["split"] == split].sort_values(["session_id", "state_index"]).reset_index(drop=True)
        widths, reps = [], None
        for thin in (1, 2, 4):
            order = t.groupby("session_id").cumcount().to_numpy()
            sub = t[order % thin == 0].reset_index(drop=True)
            boot = intervals.resampling(
                sub["session_id"].to_numpy(),
                sub["timestamp_s"].to_numpy(float),
                float(iv.block_s),
                int(iv.replicates),
                float(iv.level),
                int(iv.seed),
            )
            rep = intervals.replicate_means({"fde": sub["fde"].to_numpy(float)}, boot)["fde"]
            lo, hi = intervals.percentile(rep, boot.level)
            widths.append(hi - lo)
            if thin == 1:
                reps, blocks, ends = rep, boot.counts.shape[1], (lo, hi)
        fde = float(t["fde"].mean())
        print(
            f"{r.label:28s} {len(t):5d} {blocks:6d} {fde:8.3f} [{ends[0]:.3f}, {ends[1]:.3f}] "
            f"{widths[0]:6.3f} {widths[1]:10.3f} {widths[2]:6.3f}"
        )
        if previous is not None and previous[0] == (r.backbone, r.cameras, r.seed):
            d_lo, d_hi = intervals.percentile(reps - previous[2], float(iv.level))
            verdict = (
                "rise beyond noise" if d_lo > 0 else ("fall beyond noise" if d_hi < 0 else "within noise")
            )
            print(f"{'':28s} vs previous rung: {fde - previous[1]:+.3f} [{d_lo:+.3f}, {d_hi:+.3f}] {verdict}")
        previous = ((r.backbone, r.cameras, r.seed), fde, reps)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main(sys.argv[1:])
