"""Write examples/fit_laws_ladder.csv: a paper-like 10-rung ladder for `e2e-scale fit-laws input=...`.

RN18 and RN50 with one camera (16-8192 h) and RN18 with three cameras (16-1024 h, as the paper trained
it); 4 action types; FDE, ADE and MR@2m; 2 seeds; 1 % log-normal noise. Shapes from the paper's Tables 2
and 3 (see e2e_scale.laws.synthetic). Run: .venv/bin/python scripts/make_fit_laws_example.py
"""

from __future__ import annotations

from pathlib import Path

from e2e_scale.laws.synthetic import paper_like_points

OUT = Path(__file__).resolve().parents[1] / "examples" / "fit_laws_ladder.csv"

if __name__ == "__main__":
    df = paper_like_points(seeds=2, noise=0.01, three_cameras=True, seed=6)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(OUT, index=False, float_format="%.5f")
    print(f"wrote {len(df)} rows to {OUT}")
