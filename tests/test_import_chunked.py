"""Import in bounded memory (issue #29): a unit's states made and written in chunks equal the one pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from e2e_scale.importers.gnss import GnssFormat
from e2e_scale.importers.tracks import resample_chunks, resample_track
from e2e_scale.importers.writer import EGO_PARTS, ImportTask, run_task, write_ego_states, write_log


def _traces(folder: Path) -> Path:
    """Traces that exercise every branch of the resampling: 1 Hz and 5 Hz fixes, a receiver's speed and
    course, a standstill at the start, a dropout (two sessions), far fixes (chords) and a two-fix run."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(3)
    for k, (n, dt) in enumerate([(80, 1.0), (150, 0.2), (40, 4.0), (90, 1.0), (2, 1.0)]):
        t = 1.7e9 + np.cumsum(rng.uniform(0.5, 1.5, n) * dt)
        if k == 3:
            t[50:] += 30.0  # a dropout longer than max_gap_s below: two sessions
        lat = 52.5 + np.cumsum(rng.normal(0, 2e-5 * (20 if k == 2 else 1), n))
        lon = 13.4 + np.cumsum(rng.normal(1e-5, 2e-5, n))
        if k == 0:
            lat[:20], lon[:20] = 52.5, 13.4  # standing: the first movement's heading is held back to 0
        df = pd.DataFrame({"time_s": t, "lat": lat, "lon": lon})
        if k == 1:
            df["speed"], df["course"] = np.abs(rng.normal(5, 1, n)), rng.uniform(0, 360, n)
        df.to_csv(folder / f"trace{k}.csv", index=False)
    return folder


@pytest.mark.parametrize("chunk", [1, 7, 64])
def test_resample_chunks_equal_one_pass(chunk: int) -> None:
    rng = np.random.default_rng(chunk)
    t = np.cumsum(rng.uniform(0.3, 1.7, 60))
    x, y = np.cumsum(rng.normal(1, 2, 60)), np.cumsum(rng.normal(0, 2, 60))
    x[:15], y[:15] = 0.0, 0.0  # a standstill first: its heading comes from a later chunk
    for heading, speed, chord in ((None, None, None), (rng.uniform(-3, 3, 60), rng.uniform(0, 9, 60), 3.0)):
        whole = resample_track(t, x, y, heading, speed, 10.0, chord)
        parts = list(resample_chunks(t, x, y, heading, speed, 10.0, chord, chunk))
        assert len(parts) == -(-len(whole) // chunk)
        for name in ("timestamp_s", "x", "y", "heading", "speed_mps", "accel_mps2", "jerk_mps3"):
            joined = np.concatenate([getattr(p, name) for p in parts])
            assert np.array_equal(joined, getattr(whole, name)), name


def _import(source: Path, out: Path, chunk: int, tasks: int, rows: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    fmt = GnssFormat(max_gap_s=10.0)
    units = fmt.units(source)
    out.mkdir(parents=True)
    cut = np.array_split(np.arange(len(units)), tasks)
    results = [
        run_task(ImportTask(fmt, str(source), [units[i] for i in c], str(out), chunk_states=chunk))
        for c in cut
    ]
    if rows:  # the merge's own row groups: any size gives the same rows
        assert write_ego_states(results, out, chunk_rows=rows) == sum(r.ego_states for r in results)
        states = pd.read_parquet(out / "ego_states.parquet")
    else:
        write_log(results, out, source)
        states = pd.read_parquet(out / "ego_states.parquet")
        assert not (out / EGO_PARTS).exists()  # the parts are gone once the table is written
    return states, pd.concat([r.sessions for r in results], ignore_index=True)


def test_import_in_tiny_chunks_equals_one_pass(tmp_path: Path) -> None:
    source = _traces(tmp_path / "src")
    ego, sessions = _import(source, tmp_path / "one", 10**9, 1, 0)
    assert len(sessions) == 6 and ego["session_id"].nunique() == 6
    assert (ego.groupby("session_id")["state_index"].diff().dropna() == 1).all()
    for i, (chunk, tasks, rows) in enumerate([(5, 5, 3), (37, 2, 0), (400, 3, 11)]):
        got, got_sessions = _import(source, tmp_path / f"c{i}", chunk, tasks, rows)
        pd.testing.assert_frame_equal(got, ego, check_exact=True)
        pd.testing.assert_frame_equal(got_sessions, sessions, check_exact=True)
    assert pq.ParquetFile(tmp_path / "c0" / "ego_states.parquet").metadata.num_row_groups > 1


def test_a_task_writes_its_states_to_a_part_not_its_result(tmp_path: Path) -> None:
    source = _traces(tmp_path / "src")
    fmt = GnssFormat(max_gap_s=10.0)
    result = run_task(ImportTask(fmt, str(source), fmt.units(source), str(tmp_path), chunk_states=100))
    part = pq.ParquetFile(tmp_path / result.ego_part)
    assert result.ego_states == part.metadata.num_rows > 500
    assert part.metadata.num_row_groups > 1 and not hasattr(result, "ego")


def _awkward_trace(path: Path, n: int = 400) -> None:
    """A trace that crosses every boundary a chunk of rows can cut: a standstill first (the heading held
    back comes from a later chunk), repeated and untimed fixes, a position out of range, a dropout (two
    sessions) and an isolated fix after it, far fixes (chords), a receiver's speed and course."""
    rng = np.random.default_rng(11)
    t = 1.7e9 + np.cumsum(rng.uniform(0.05, 0.4, n))
    t[200:] += 20.0  # a dropout: the fixes after it are a second session
    t[330:] += 20.0  # and again, leaving fix 330 alone before the next dropout
    t[331:] += 20.0
    lat = 52.5 + np.cumsum(rng.normal(0, 2e-5, n))
    lon = 13.4 + np.cumsum(rng.normal(1e-5, 2e-5, n))
    lat[:60], lon[:60] = 52.5, 13.4
    lat[120:125] += np.arange(5) * 8e-4  # fixes ~90 m apart: states on chords
    df = pd.DataFrame({"time_s": t, "lat": lat, "lon": lon, "speed": np.abs(rng.normal(5, 1, n))})
    df["course"] = rng.uniform(0, 360, n)
    df.loc[[17, 18], "time_s"] = df.loc[16, "time_s"]  # repeats
    df.loc[40, "time_s"] = np.nan  # untimed
    df.loc[77, "lat"] = 95.0  # out of range
    df.loc[250, "speed"] = np.nan  # the second session falls back to the motion's speed
    df.to_csv(path, index=False)


@pytest.mark.parametrize(("name", "read_rows"), [("a.csv", 4), ("b.parquet", 37)])
def test_streamed_trace_equals_the_whole_file(tmp_path: Path, monkeypatch, name: str, read_rows: int) -> None:
    from e2e_scale.importers import gnss_stream
    from e2e_scale.importers.base import Unit

    src = tmp_path / "src"
    src.mkdir()
    _awkward_trace(src / "a.csv")
    pd.read_csv(src / "a.csv").to_parquet(src / "b.parquet")
    fmt = GnssFormat(max_gap_s=10.0, chord_beyond_m=50.0)
    monkeypatch.setattr(gnss_stream, "READ_ROWS", read_rows)
    for _ in (1,):
        unit = Unit(id="a", path=name, weight=1.0, key="gnss")
        whole, streamed = fmt.convert_whole(src, unit), fmt.convert(src, unit)
        assert streamed.stats == whole.stats and streamed.stats["states_on_chords_between_far_fixes"] > 0
        assert streamed.sampling["median_interval_s"] == whole.sampling["median_interval_s"]
        assert streamed.sampling == whole.sampling
        assert [s.session_id for s in streamed.sessions] == ["a-0", "a-1", "a-3"]
        for s, w in zip(streamed.sessions, whole.sessions, strict=True):
            assert (s.session_id, s.n_states, s.start_time_utc) == (
                w.session_id,
                w.n_states,
                w.start_time_utc,
            )
            for chunk in (7, 10**6) if name.endswith(".csv") else (7,):
                got, want = list(s.states(chunk)), list(w.states(chunk))
                assert len(got) == len(want)
                for (gt, glat, glon), (wt, wlat, wlon) in zip(got, want, strict=True):
                    assert np.array_equal(glat, wlat) and np.array_equal(glon, wlon)
                    for f in ("timestamp_s", "x", "y", "heading", "speed_mps", "accel_mps2", "jerk_mps3"):
                        assert np.array_equal(getattr(gt, f), getattr(wt, f)), (name, s.session_id, f)


def test_streamed_trace_out_of_order_is_read_whole(tmp_path: Path, monkeypatch) -> None:
    from e2e_scale.importers import gnss_stream
    from e2e_scale.importers.base import Unit

    _awkward_trace(tmp_path / "a.csv")
    df = pd.read_csv(tmp_path / "a.csv")
    df.iloc[::-1].to_csv(tmp_path / "a.csv", index=False)  # newest fix first
    monkeypatch.setattr(gnss_stream, "READ_ROWS", 16)
    fmt = GnssFormat(max_gap_s=10.0)
    assert gnss_stream.scan(tmp_path / "a.csv", fmt, 16) is None
    unit = Unit(id="a", path="a.csv", weight=1.0, key="gnss")
    got = fmt.convert(tmp_path, unit)
    assert got.stats == fmt.convert_whole(tmp_path, unit).stats and got.sessions


def test_streamed_trace_cut_mid_record_is_detected(tmp_path: Path, monkeypatch) -> None:
    from e2e_scale.importers import gnss_stream
    from e2e_scale.importers.base import Unit, UnitError

    _awkward_trace(tmp_path / "a.csv")
    data = (tmp_path / "a.csv").read_bytes()
    (tmp_path / "a.csv").write_bytes(data[: data.rstrip().rfind(b",") - 3])  # inside the last record
    monkeypatch.setattr(gnss_stream, "READ_ROWS", 16)
    with pytest.raises(UnitError, match="cut off mid-record") as err:
        GnssFormat().convert(tmp_path, Unit(id="a", path="a.csv", weight=1.0, key="gnss"))
    assert err.value.reason == "truncated"
    (tmp_path / "a.csv").write_bytes(data.rstrip()[:-2])  # the last field shortened: that line dropped
    got = GnssFormat(max_gap_s=10.0).convert(tmp_path, Unit(id="a", path="a.csv", weight=1.0, key="gnss"))
    assert got.stats["csv_last_lines_without_newline_dropped"] == 1 and got.sampling["fixes"] == 399


def test_streamed_trace_names_a_bad_value_by_its_row_in_the_file(tmp_path: Path, monkeypatch) -> None:
    from e2e_scale.importers import gnss_stream
    from e2e_scale.importers.base import Unit, UnitError

    _awkward_trace(tmp_path / "a.csv")
    df = pd.read_csv(tmp_path / "a.csv")
    df["lat"] = df["lat"].astype(object)
    df.loc[29, "lat"] = "52.5x"
    df.to_csv(tmp_path / "a.csv", index=False)
    monkeypatch.setattr(gnss_stream, "READ_ROWS", 8)
    with pytest.raises(UnitError, match=r"column lat holds '52.5x' \(row 30\)") as err:
        GnssFormat().convert(tmp_path, Unit(id="a", path="a.csv", weight=1.0, key="gnss"))
    assert err.value.reason == "bad_values"
