"""The cumulative training ladder: nested training splits at powers of two, ODD-balanced at every size.

Selection unit (``ladder.granularity``): ``segment`` cuts every train session into contiguous segments of
``ladder.segment_minutes`` (the last one shorter); ``session`` uses whole sessions. The units of the train
pool are put in one order, greedily: each next unit is the one, among ``ladder.candidates`` drawn at
random from the remaining ones, that brings the running ODD mix closest to the target (mean TV distance).
Rung S is the shortest prefix of that order holding S hours, with its last unit cut to a contiguous
prefix of states so the rung holds S hours to within one state. Prefixes of one order nest by
construction: rung S is contained in rung 2S, state for state.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.geo.odd import LAYOUT, odd_hours

RUNGS_DIR = "rungs"
LADDER_TABLE = "ladder.parquet"


def rung_name(hours: float) -> str:
    """'16h', '0.125h': the name a rung has in ``dataset=<name>`` and in the artifact."""
    return f"{hours:g}h"


def ladder_sizes(min_hours: float, max_hours: float) -> list[float]:
    """min_hours * 2^k up to max_hours; both ends must be on the ladder."""
    if not 0 < min_hours <= max_hours:
        raise UserError(
            f"ladder: need 0 < ladder.min_hours <= ladder.max_hours (got {min_hours}, {max_hours})"
        )
    k = math.log2(max_hours / min_hours)
    if abs(k - round(k)) > 1e-9:
        raise UserError(
            f"ladder.max_hours={max_hours} is not ladder.min_hours={min_hours} times a power of two"
        )
    return [min_hours * 2**i for i in range(round(k) + 1)]


def check_dataset(name: str | None, sizes: Sequence[float]) -> str | None:
    """The selected rung name, or a one-line UserError listing the names this ladder has."""
    if name is None:
        return None
    names = [rung_name(s) for s in sizes]
    if str(name) not in names:
        raise UserError(f"dataset={name} is not a rung of this ladder; sizes: {', '.join(names)}")
    return str(name)


@dataclass(frozen=True)
class Units:
    """Selection units over a state table sorted by session and time (state ranges are [start, end))."""

    session: np.ndarray  # session code per unit
    start: np.ndarray  # global state index of the first state
    end: np.ndarray  # one past the last state
    hours: np.ndarray
    odd: np.ndarray  # (n_units, columns) hours


def make_units(
    session: np.ndarray, weights_s: np.ndarray, codes: np.ndarray, segment_s: float | None
) -> Units:
    """Cut sessions into contiguous segments of ``segment_s`` seconds (None: one unit per session)."""
    n = len(session)
    new_session = np.ones(n, dtype=bool)
    new_session[1:] = session[1:] != session[:-1]
    sess_start = np.flatnonzero(new_session)
    sess_id = np.cumsum(new_session) - 1
    if segment_s is None:
        unit = sess_id
    else:
        csum = np.cumsum(weights_s) - weights_s  # time before each state, global
        within = csum - csum[sess_start][sess_id]
        piece = np.floor(within / segment_s).astype(np.int64)
        boundary = new_session.copy()
        boundary[1:] |= piece[1:] != piece[:-1]
        unit = np.cumsum(boundary) - 1
    starts = np.flatnonzero(np.r_[True, unit[1:] != unit[:-1]])
    ends = np.r_[starts[1:], n]
    hours = np.bincount(unit, weights=weights_s) / 3600.0
    odd = odd_hours(unit, len(starts), codes, weights_s)
    return Units(session[starts], starts, ends, hours, odd)


def order_units(
    units: Units, target: np.ndarray, until_hours: float, candidates: int, rng: np.random.Generator
) -> np.ndarray:
    """Unit indices in selection order, until the running total reaches ``until_hours`` (or the pool ends)."""
    n = len(units.hours)
    perm = rng.permutation(n)
    window = list(perm[:candidates])
    nxt = min(candidates, n)
    starts = LAYOUT.starts
    sizes = np.array([len(c) for c in LAYOUT.categories])
    total = np.zeros(units.odd.shape[1])
    hours = 0.0
    order = []
    while window and hours < until_hours:
        cand = np.asarray(window)
        mix = total[None, :] + units.odd[cand]
        tot = np.add.reduceat(mix, starts, axis=1)
        shares = mix / np.repeat(np.where(tot > 0, tot, 1.0), sizes, axis=1)
        tv = 0.5 * np.add.reduceat(np.abs(shares - target), starts, axis=1).mean(axis=1)
        j = int(np.argmin(tv))
        u = window[j]
        order.append(u)
        total += units.odd[u]
        hours += units.hours[u]
        if nxt < n:
            window[j] = perm[nxt]
            nxt += 1
        else:
            window.pop(j)
    return np.asarray(order, dtype=np.int64)


@dataclass(frozen=True)
class Rung:
    name: str
    nominal_hours: float
    hours: float
    table: pd.DataFrame  # one row per unit: session code, start/end global state, hours
    odd: np.ndarray  # (columns,) hours


def cut_rungs(
    units: Units,
    order: np.ndarray,
    sizes: Sequence[float],
    session: np.ndarray,
    weights_s: np.ndarray,
    codes: np.ndarray,
) -> list[Rung]:
    """Each rung: the prefix of ``order`` holding its size, the last unit cut to a prefix of its states."""
    cum = np.cumsum(units.hours[order])
    rungs = []
    for size in sizes:
        k = int(np.searchsorted(cum, size - 1e-12))  # units order[:k] fully, order[k] partly or fully
        if k >= len(order):
            raise UserError(
                f"ladder needs {size:g} h but the train pool holds {cum[-1] if len(cum) else 0:.3f} h"
            )
        chosen = order[: k + 1]
        start = units.start[chosen].copy()
        end = units.end[chosen].copy()
        need_s = (size - (cum[k - 1] if k else 0.0)) * 3600.0
        last = order[k]
        w = np.cumsum(weights_s[units.start[last] : units.end[last]])
        cut = int(np.searchsorted(w, need_s - 1e-9)) + 1  # states kept so their time covers need_s
        end[-1] = units.start[last] + min(cut, units.end[last] - units.start[last])
        hours = units.hours[chosen].copy()
        hours[-1] = weights_s[start[-1] : end[-1]].sum() / 3600.0
        odd = (
            units.odd[chosen[:-1]].sum(axis=0)
            + odd_hours(
                np.zeros(end[-1] - start[-1], dtype=np.int64),
                1,
                codes[start[-1] : end[-1]],
                weights_s[start[-1] : end[-1]],
            )[0]
        )
        table = pd.DataFrame(
            {"unit": chosen, "session": session[start], "start": start, "end": end, "hours": hours}
        )
        rungs.append(Rung(rung_name(size), float(size), float(hours.sum()), table, odd))
    return rungs


def load_rung(artifact_path: Path, name: str) -> pd.DataFrame:
    """The segments of one rung of a finished make-splits artifact (session_id, start/end state, hours).

    ``start_state``/``end_state`` are ``ego_states.state_index`` values, end exclusive.
    """
    path = Path(artifact_path) / RUNGS_DIR / f"{name}.parquet"
    if not path.is_file():
        names = json.loads((Path(artifact_path) / "manifest.json").read_text())["summary"]["rungs"]
        raise UserError(f"dataset={name} is not a rung of {artifact_path}; sizes: {', '.join(names)}")
    return pd.read_parquet(path)
