"""The results store never deletes finished results silently (issue 18, "data loss"): a folder whose results
belong to another config, other code, or whose resume record is corrupt is refused with an error naming
--overwrite, and left exactly as it was; `overwrite=True` (the CLI's --overwrite) replaces them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from atgjax.studies import results as R

FP = {"experiment": "socket_placement", "seed": 0, "code": {"atgjax": "0.1.0", "commit": "a" * 40}}


def _folder(tmp_path):
    store = R.TrialStore(tmp_path, FP)
    store.add("main", R.trial_rows(2, [0, 7], np.zeros((2, 5)), [0.001, 0.004], [True, False], [2, 3]))
    store.add("refined", R.trial_rows(2, [0], np.zeros((1, 5)), [0.002], [True], [1]))
    return {p.name: p.read_bytes() for p in tmp_path.iterdir()}


def _unchanged(tmp_path, before):
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("damage, message", [
    ("corrupt_state", "resume record is unusable"),
    ("state_not_object", "resume record is unusable"),
    ("no_state", "resume record is unusable"),
    ("other_config", "another config or other code"),
    ("other_code", "another config or other code"),
    ("resume_false", "run.resume is false"),
    ("edited_csv", "does not match the checksums"),
    ("unlisted_csv", "is not listed in the checksums"),
    ("deleted_csv", "results_refined.csv listed in run_state.json is missing"),
])
def test_finished_results_are_refused_not_deleted(damage, message, tmp_path):
    before = _folder(tmp_path)
    fp, resume = FP, True
    if damage == "corrupt_state":
        (tmp_path / "run_state.json").write_bytes(before["run_state.json"][:20])
    elif damage == "state_not_object":
        (tmp_path / "run_state.json").write_text("[1, 2]")
    elif damage == "no_state":
        (tmp_path / "run_state.json").unlink()
    elif damage == "other_config":
        fp = {**FP, "seed": 1}
    elif damage == "other_code":
        fp = {**FP, "code": {"atgjax": "0.1.0", "commit": "b" * 40}}
    elif damage == "resume_false":
        resume = False
    elif damage == "edited_csv":
        (tmp_path / "results.csv").write_text((tmp_path / "results.csv").read_text().replace("0.004", "0.005"))
    elif damage == "unlisted_csv":
        (tmp_path / "results_extra.csv").write_bytes(before["results.csv"])
    elif damage == "deleted_csv":
        (tmp_path / "results_refined.csv").unlink()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(R.ResultsError, match=message) as err:
        R.TrialStore(tmp_path, fp, resume=resume)
    assert "--overwrite" in str(err.value) and str(tmp_path) in str(err.value)
    _unchanged(tmp_path, before)
    with pytest.raises(R.ResultsError):  # the CLI's check before any work says the same, changing nothing
        R.check_resumable(tmp_path, fp, resume)
    _unchanged(tmp_path, before)
    # the user asked for it: replaced
    fresh = R.TrialStore(tmp_path, fp, resume=resume, overwrite=True)
    assert fresh.resumed == 0 and not list(tmp_path.glob("results*.csv"))
    assert json.loads((tmp_path / "run_state.json").read_text())["fingerprint_sha256"] == R.fingerprint_sha(fp)


def test_a_folder_without_results_starts_fresh_even_with_a_corrupt_record(tmp_path):
    (tmp_path / "run_state.json").write_text("{not json")
    store = R.TrialStore(tmp_path, FP)  # nothing to lose
    assert store.resumed == 0 and R.read_state(tmp_path)["fingerprint_sha256"] == R.fingerprint_sha(FP)


def test_same_config_and_code_resumes_every_row(tmp_path):
    _folder(tmp_path)
    again = R.TrialStore(tmp_path, FP)
    assert again.resumed == 3 and [r["trial"] for r in again.get("main")] == [0, 7]


def test_records_written_before_the_checksums_still_resume(tmp_path):
    _folder(tmp_path)
    state = json.loads((tmp_path / "run_state.json").read_text())
    (tmp_path / "run_state.json").write_text(json.dumps({k: state[k] for k in ("fingerprint_sha256", "fingerprint")}))
    assert R.TrialStore(tmp_path, FP).resumed == 3


def test_read_csv_refuses_partial_rows_and_bad_headers(tmp_path):
    _folder(tmp_path)
    text = (tmp_path / "results.csv").read_text()
    cases = {
        "truncated": text[:-5],  # the last value cut short, no final newline
        "short_row": text.rstrip("\n").rsplit(",", 3)[0] + "\n",  # a row with fields missing
        "bad_header": text.replace("socket_error_m", "socket_err"),
        "no_header": text.split("\n", 1)[1],
        "flag_2": text.replace(",1,2,", ",2,2,", 1),
        "duplicate": text + text.splitlines()[1] + "\n",
        "inf": text.replace("0.001", "inf", 1),
    }
    for name, content in cases.items():
        path = tmp_path / f"{name}.csv"
        path.write_text(content)
        with pytest.raises(R.ResultsError) as err:
            R.read_csv(path)
        msg = str(err.value)
        assert msg.startswith(f"{path}: ") and "\n" not in msg, (name, msg)
        if name in ("bad_header", "no_header"):  # says which columns it expected, and what it found
            assert f"expected the columns {','.join(R.TRIAL_COLUMNS)}, got " in msg, msg
