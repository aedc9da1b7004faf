"""Fuzzing the results store's readers (atgjax.studies.results): results CSVs (`read_csv`), the resume record
`run_state.json` (`read_state`), and resuming a folder (`TrialStore`). Every case ends in `ResultsError` naming
the file or folder, or loads rows that make sense -- and a resumed folder, whose CSVs are checksummed in the
resume record, resumes exactly the original rows or nothing.
"""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
from atgjax.studies import results as R

FP = {"experiment": "socket_placement", "seed": 0, "code": {"version": "x", "commit": "y"}}


def _rows(n_demos: int, trials, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    t = np.asarray(trials)
    seated = rng.uniform(0, 0.01, t.size)
    seated[0] = np.nan  # not measured: a legitimate NaN
    return R.trial_rows(n_demos, t, rng.uniform(-0.03, 0.03, (t.size, 5)), rng.uniform(0, 0.05, t.size),
                        rng.random(t.size) < 0.5, rng.integers(1, 5, t.size), pool=seed % 2,
                        seated_error_m=seated, search_needed=rng.random(t.size) < 0.5,
                        search_found=rng.random(t.size) < 0.3)


def _sensible(rows: list[dict]) -> None:
    """Independent check of rows a reader returned: every column, typed, in range, keys unique."""
    keys = set()
    for r in rows:
        assert set(r) == set(R.TRIAL_COLUMNS)
        for c in R.TRIAL_COLUMNS:
            v = r[c]
            if c in ("pool", "n_demos", "trial", "iterations", "success", "search_needed", "search_found"):
                assert type(v) is int and v >= 0
                if c in ("success", "search_needed", "search_found"):
                    assert v in (0, 1)
            else:
                assert type(v) is float and not math.isinf(v)
                assert c in ("socket_error_m", "seated_error_m") or not math.isnan(v)
        k = (r["pool"], r["n_demos"], r["trial"])
        assert k not in keys
        keys.add(k)


def _equal_rows(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            assert x[k] == y[k] or (isinstance(x[k], float) and math.isnan(x[k]) and math.isnan(y[k])), k


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_results")


@pytest.fixture(scope="module")
def original(work):
    out = work / "original"
    store = R.TrialStore(out, FP)
    store.add("main", _rows(1, [0, 3, 7], 0) + _rows(2, [0, 3, 7], 1))
    store.add("refined", _rows(2, [1, 2], 2))
    files = {p.name: p.read_bytes() for p in out.iterdir()}
    return {"main": store.get("main"), "refined": store.get("refined")}, files


@st.composite
def csv_edit(draw, text: str) -> str:
    """Well-formed-looking CSV text with one structural fault (header, field count, a value, a duplicate)."""
    rows = list(csv.reader(io.StringIO(text)))
    header, body = rows[0], rows[1:]
    how = draw(st.sampled_from(["header_drop", "header_rename", "header_swap", "header_extra", "header_bom",
                                "header_case", "no_header", "fields_short", "fields_long", "value", "value",
                                "value", "duplicate", "blank_lines", "crlf", "only_header"]))
    col = draw(st.integers(0, len(header) - 1))
    r = draw(st.integers(0, len(body) - 1))
    if how == "header_drop":
        header = header[:col] + header[col + 1:]
    elif how == "header_rename":
        header = header[:col] + [header[col] + "_x"] + header[col + 1:]
    elif how == "header_swap" and col + 1 < len(header):
        header[col], header[col + 1] = header[col + 1], header[col]
    elif how == "header_extra":
        header = header + ["extra"]
    elif how == "header_bom":
        header = ["\ufeff" + header[0]] + header[1:]
    elif how == "header_case":
        header = [h.upper() for h in header]
    elif how == "no_header":
        header = None
    elif how == "fields_short":
        body[r] = body[r][:col]
    elif how == "fields_long":
        body[r] = body[r] + ["0"]
    elif how == "value":
        body[r][col] = draw(st.sampled_from(["", "nan", "inf", "-inf", "-1", "1.5", "1e400", "x", " 1", "1_0",
                                             "2", "0x10", "99999999999999999999", "NaN", "--1", "1.0.0", "True"])
                            | st.text(max_size=6))
    elif how == "duplicate":
        body.append(list(body[r]))
    elif how == "blank_lines":
        body.insert(r, [])
    elif how == "crlf":
        return text.replace("\n", "\r\n")
    elif how == "only_header":
        body = []
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if header is not None:
        w.writerow(header)
    for row in body:
        w.writerow(row)
    return buf.getvalue()


def test_fuzz_results_csv(work, original):
    _, files = original
    raw = files["results.csv"]
    loader = "results CSV"

    @F.FUZZ
    @given(data=st.data(), family=st.sampled_from(["bytes", "edit", "edit"]), odd_name=st.booleans())
    def run(data, family, odd_name):
        path = work / (("results_" + F.NON_UTF8 if odd_name else "results") + ".csv")
        if family == "bytes":
            F.apply_bytes(path, raw, data.draw(F.byte_corruption()))
        else:
            F.place(path, data.draw(csv_edit(raw.decode())).encode("utf-8"))
        # no checksum here: what loads must make sense (a flipped digit is a plausible value)
        F.check_case(loader, lambda: R.read_csv(path), R.ResultsError, path, _sensible)

    run()
    F.assert_counted(loader)


def test_fuzz_resume(work, original):
    rows0, files = original
    loader = "results folder (TrialStore resume, run_state.json)"

    @F.FUZZ
    @given(data=st.data(), target=st.sampled_from(["results.csv", "results_refined.csv", "run_state.json"]),
           family=st.sampled_from(["bytes", "edit", "edit", "fs"]), odd_name=st.booleans())
    def run(data, target, family, odd_name):
        out = F.fresh_dir(work, F.NON_UTF8 if odd_name else "out")
        for name, content in files.items():
            (out / name).write_bytes(content)
        path = out / target
        if family == "bytes":
            F.apply_bytes(path, files[target], data.draw(F.byte_corruption()))
        elif family == "fs":
            F.place(path, None, data.draw(st.sampled_from(["directory", "missing"])))
        elif target == "run_state.json":
            state = json.loads(files[target])
            F.place(path, json.dumps(data.draw(F.json_edit(state))).encode())
        else:
            F.place(path, data.draw(csv_edit(files[target].decode())).encode("utf-8"))

        def ok(store):  # resumed: exactly the original rows (the CSVs are checksummed in the record)
            _equal_rows(store.get("main"), rows0["main"])
            _equal_rows(store.get("refined"), rows0["refined"])

        if target == "run_state.json" and family == "fs":
            # no resume record beside finished results: refused (never a silent fresh start)
            ok = None
        F.check_case(loader, lambda: R.TrialStore(out, FP), R.ResultsError, out, ok)

    run()
    F.assert_counted(loader)


def test_fuzz_run_state(work, original):
    _, files = original
    raw = files["run_state.json"]
    loader = "run_state.json"

    @F.FUZZ
    @given(data=st.data(), family=st.sampled_from(["bytes", "edit", "edit", "fs"]))
    def run(data, family):
        out = F.fresh_dir(work, "state")
        path = out / "run_state.json"
        if family == "bytes":
            F.apply_bytes(path, raw, data.draw(F.byte_corruption()))
        elif family == "fs":
            F.place(path, None, data.draw(st.sampled_from(["directory", "missing"])))
        else:
            F.place(path, json.dumps(data.draw(F.json_edit(json.loads(raw)))).encode())

        def ok(state):
            assert isinstance(state["fingerprint_sha256"], str)
            for key in ("files", "pending"):
                assert all(isinstance(k, str) and isinstance(v, str) for k, v in state[key].items())

        F.check_case(loader, lambda: R.read_state(out), R.ResultsError, path, ok)

    run()
    F.assert_counted(loader)


def test_unedited_folder_resumes_exactly(work, original):
    rows0, files = original
    out = F.fresh_dir(work, "same")
    for name, content in files.items():
        (out / name).write_bytes(content)
    store = R.TrialStore(out, FP)
    assert store.resumed == 8
    _equal_rows(store.get("main"), rows0["main"])
    _sensible(R.read_csv(out / "results.csv"))
