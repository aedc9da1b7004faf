"""Per-trial results of a sweep: CSV files written atomically after every chunk, resumable.

Layout of an output folder:

    run_state.json        fingerprint of the result-determining config (a restart resumes only if it matches)
                          and the SHA-256 of every results CSV
    results.csv           the main curve: one row per (pool, n_demos, trial)
    results_<variant>.csv extra curves (e.g. `refined`, `single_demo2`), same columns

Columns (exactly, in this order): pool, n_demos, trial, r_x_m, r_y_m, r_theta_rad, b_x_m, b_y_m,
socket_error_m, success, iterations. `pool` (0..P-1) is the demonstration pool the ATG was learned from
(`demos.n_pools`; pool 0 is the study's only pool by default). A restarted run reads these files back and skips
every (variant, pool, n_demos, trial) already present, so an interrupted run loses at most the chunk in flight.
Files of the earlier layout (no `pool` column) read back as pool 0. Finished results are never deleted
silently: a folder whose results belong to another config or code, or whose resume record is corrupt, is refused
(`ResultsError`, naming `--overwrite`) until the user passes `--overwrite` or picks another folder.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from atgjax.utils.io import atomic_write_json, atomic_write_text, sha256_bytes, sha256_file

TRIAL_COLUMNS = (
    "pool",
    "n_demos",
    "trial",
    "r_x_m",
    "r_y_m",
    "r_theta_rad",
    "b_x_m",
    "b_y_m",
    "socket_error_m",
    "success",
    "iterations",
    "seated_error_m",
    "search_needed",
    "search_found",
)
_INT_COLUMNS = ("pool", "n_demos", "trial", "success", "iterations", "search_needed", "search_found")
# Earlier layouts, read back with defaults: before the structural search's columns, and before pools (pool 0).
_NO_SEARCH_COLUMNS = TRIAL_COLUMNS[:11]
_LEGACY_COLUMNS = _NO_SEARCH_COLUMNS[1:]
_DEFAULTS = {"pool": 0, "seated_error_m": float("nan"), "search_needed": 0, "search_found": 0}
MAIN_VARIANT = "main"


def csv_name(variant: str) -> str:
    """File name of a variant's CSV (`results.csv` for the main curve)."""
    if not variant.replace("_", "").isalnum():
        raise ValueError(f"variant: expected letters, digits and '_', got {variant!r}")
    return "results.csv" if variant == MAIN_VARIANT else f"results_{variant}.csv"


def fingerprint_sha(fingerprint: dict[str, Any]) -> str:
    """SHA-256 of a config fingerprint's canonical JSON."""
    return sha256_bytes(json.dumps(fingerprint, sort_keys=True, default=str).encode("utf-8"))


class ResultsError(ValueError):
    """An output folder's results cannot be used or would be lost: a CSV or resume record that is unreadable,
    malformed or fails its checksum, or finished results of another config / code / a corrupt resume record
    that a run would replace. The message names the folder or file and what to do, on one line."""


class ResultsNotFoundError(ResultsError, FileNotFoundError):
    """A results file is missing (or is a folder); also a FileNotFoundError."""


STATE_NAME = "run_state.json"
OVERWRITE_HINT = "pass --overwrite to replace them (TrialStore(..., overwrite=True)), or choose another --out folder"


def result_files(out_dir: str | Path) -> list[Path]:
    """The results CSVs in an output folder (`results.csv`, `results_<variant>.csv`), sorted."""
    return sorted(p for p in Path(out_dir).glob("results*.csv") if _variant_of(p.name) is not None)


def _variant_of(name: str) -> str | None:
    if name == "results.csv":
        return MAIN_VARIANT
    if name.startswith("results_") and name.endswith(".csv"):
        v = name[len("results_"):-len(".csv")]
        return v if v and v.replace("_", "").isalnum() and v != MAIN_VARIANT else None
    return None


def read_state(out_dir: str | Path) -> dict:
    """The resume record of an output folder, validated.

    Returns:
      {"fingerprint_sha256": str, "fingerprint": ..., "files": {csv name: sha256}, "pending": {csv name: sha256}}
      ("files" / "pending" empty for records written before they existed).

    Raises:
      ResultsNotFoundError: no record. ResultsError: unreadable, not UTF-8 JSON, or malformed (names the file).
    """
    path = Path(out_dir) / STATE_NAME
    if not path.is_file():
        raise ResultsNotFoundError(f"{path}: {'is a folder, not a file' if path.is_dir() else 'missing'}")
    try:
        state = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as e:
        raise ResultsError(f"{path}: unreadable resume record ({type(e).__name__}: {' '.join(str(e).split())[:150]})") \
            from None
    if not isinstance(state, dict) or not isinstance(state.get("fingerprint_sha256"), str):
        raise ResultsError(f"{path}: not a resume record (no 'fingerprint_sha256')")
    for key in ("files", "pending"):
        table = state.setdefault(key, {})
        if not (isinstance(table, dict) and all(isinstance(k, str) and _variant_of(k) is not None and isinstance(v, str)
                                                for k, v in table.items())):
            raise ResultsError(f"{path}: malformed {key!r} entry (expected {{results CSV name: sha256}})")
    return state


def check_resumable(out_dir: str | Path, fingerprint: dict[str, Any], resume: bool = True) -> dict | None:
    """Decide what a run into `out_dir` may do with the results there, without changing anything.

    Returns:
      The resume record to resume from (same fingerprint, `resume`, every CSV matching its checksum), or None
      when the folder holds no results (a fresh start loses nothing).

    Raises:
      ResultsError (naming the folder and --overwrite): the folder holds results CSVs and the record is missing
        or corrupt, names another fingerprint (another config, or other code), `resume` is False, or a CSV fails
        its recorded checksum or is missing / unrecorded. Finished results are never replaced silently.
    """
    out_dir = Path(out_dir)
    csvs = result_files(out_dir)
    if not csvs:
        return None
    for p in csvs:
        if not p.is_file():
            raise ResultsError(f"{p}: is not a regular file (a folder?); {OVERWRITE_HINT}")
    names = ", ".join(p.name for p in csvs)
    where = f"{out_dir}: holds finished results ({names})"
    try:
        state = read_state(out_dir)
    except ResultsError as e:
        raise ResultsError(f"{where} but its resume record is unusable ({e}); they are kept: {OVERWRITE_HINT}") from None
    if state["fingerprint_sha256"] != fingerprint_sha(fingerprint):
        raise ResultsError(f"{where} of another config or other code (the {STATE_NAME} fingerprint differs); they "
                           f"are kept: {OVERWRITE_HINT}")
    if not resume:
        raise ResultsError(f"{where} and run.resume is false; they are kept: {OVERWRITE_HINT}")
    files, pending = state["files"], state["pending"]
    if files or pending:  # records of this format list every CSV with its checksum
        for p in csvs:
            digest = sha256_file(p)
            if digest not in (files.get(p.name), pending.get(p.name)):
                what = "is not listed in" if p.name not in files and p.name not in pending else "does not match"
                raise ResultsError(f"{p}: {what} the checksums of {STATE_NAME} (edited or corrupt); the results are "
                                   f"kept: {OVERWRITE_HINT}")
        lost = sorted(set(files) - {p.name for p in csvs})
        if lost:
            raise ResultsError(f"{out_dir}: {', '.join(lost)} listed in {STATE_NAME} is missing; {OVERWRITE_HINT}")
    return state


def discard_results(out_dir: str | Path) -> list[Path]:
    """Delete the results CSVs and the resume record of `out_dir` (what `--overwrite` asks for); returns them."""
    out_dir = Path(out_dir)
    gone = [p for p in result_files(out_dir) + [out_dir / STATE_NAME] if p.is_file() or p.is_symlink()]
    for p in gone:
        p.unlink()
    return gone


class TrialStore:
    """The finished trials of one output folder, keyed by (variant, pool, n_demos, trial).

    Args:
      out_dir: output folder (created).
      fingerprint: the result-determining part of the resolved config.
      resume: keep finished trials of an earlier run with the same fingerprint.
      overwrite: delete the folder's results CSVs and resume record first (the CLI's `--overwrite`).

    Raises:
      ResultsError: the folder holds results that this run would replace (another config or code, a corrupt or
        missing resume record, `resume=False`, a CSV that fails its checksum) and `overwrite` is False; or a
        results CSV cannot be read. Nothing is changed then.

    The resume record `run_state.json` lists every CSV's SHA-256. Each chunk is committed in three atomic writes
    (record with the new checksum as "pending", the CSV, record with it as final), so after a crash at any
    point the folder still resumes.
    """

    def __init__(self, out_dir: str | Path, fingerprint: dict[str, Any], resume: bool = True,
                 overwrite: bool = False):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.fingerprint = fingerprint
        self.sha = fingerprint_sha(fingerprint)
        self.rows: dict[str, dict[tuple[int, int, int], dict[str, Any]]] = {}
        self.files: dict[str, str] = {}
        self.resumed = 0
        if overwrite:
            discard_results(self.out_dir)
        state = check_resumable(self.out_dir, fingerprint, resume)
        if state is not None:
            for path in result_files(self.out_dir):
                variant = _variant_of(path.name)
                table = self.rows.setdefault(variant, {})
                for row in read_csv(path):
                    table[(row["pool"], row["n_demos"], row["trial"])] = row
                    self.resumed += 1
                self.files[path.name] = sha256_file(path)
        self._write_state()

    def _write_state(self, pending: dict[str, str] | None = None) -> None:
        atomic_write_json(self.out_dir / STATE_NAME, {"fingerprint_sha256": self.sha, "fingerprint": self.fingerprint,
                                                      "files": dict(self.files), "pending": dict(pending or {})})

    def done(self, variant: str, n_demos: int, trials, pool: int = 0) -> np.ndarray:
        """Bool mask over `trials`: True where (variant, pool, n_demos, trial) is already finished."""
        have = self.rows.get(variant, {})
        return np.asarray([(int(pool), int(n_demos), int(t)) in have for t in np.asarray(trials).reshape(-1)],
                          dtype=bool)

    def add(self, variant: str, rows: list[dict[str, Any]]) -> None:
        """Record finished trials and rewrite that variant's CSV atomically (checksum in the resume record)."""
        name = csv_name(variant)
        table = dict(self.rows.get(variant, {}))
        for row in rows:
            missing = [c for c in TRIAL_COLUMNS if c not in row]
            if missing:
                raise ValueError(f"rows: a row lacks the columns {missing}")
            clean = {c: (int(row[c]) if c in _INT_COLUMNS else float(row[c])) for c in TRIAL_COLUMNS}
            table[(clean["pool"], clean["n_demos"], clean["trial"])] = clean
        text = csv_text([table[k] for k in sorted(table)])
        digest = sha256_bytes(text.encode("utf-8"))
        self._write_state(pending={name: digest})
        atomic_write_text(self.out_dir / name, text)
        self.rows[variant] = table
        self.files[name] = digest
        self._write_state()

    def get(self, variant: str) -> list[dict[str, Any]]:
        """The finished rows of a variant, sorted by (pool, n_demos, trial)."""
        table = self.rows.get(variant, {})
        return [table[k] for k in sorted(table)]

    def variants(self) -> list[str]:
        return sorted(self.rows)


def trial_rows(n_demos: int, trials, perturbations, socket_error_m, success, iterations,
               pool: int = 0, seated_error_m=None, search_needed=None, search_found=None) -> list[dict[str, Any]]:
    """Rows for a chunk of trials of one ATG.

    Args:
      n_demos: demonstrations the ATG was built from (the first n of its pool).
      trials: (T,) trial indices into the grid.
      perturbations: (T, 5) rows (r_x, r_y, r_theta, b_x, b_y), metres / radians.
      socket_error_m: (T,) metres (after the a_VV, before seating: Fig. 11's metric). success: (T,) bool seated
        (simulator truth). iterations: (T,) a_VV iterations used.
      pool: the demonstration pool the ATG was learned from.
      seated_error_m: (T,) socket tip to its seated pose at the end, metres (None: NaN).
      search_needed, search_found: (T,) bool the structural search ran / the robot's own check found the socket
        seated (None: 0, no search).
    """
    trials = np.asarray(trials).reshape(-1)
    pert = np.asarray(perturbations, dtype=np.float64).reshape(trials.size, 5)
    err = np.asarray(socket_error_m, dtype=np.float64).reshape(-1)
    ok = np.asarray(success).reshape(-1)
    its = np.asarray(iterations).reshape(-1)
    seated = np.full(trials.size, np.nan) if seated_error_m is None else np.asarray(seated_error_m, np.float64).reshape(-1)
    needed = np.zeros(trials.size, bool) if search_needed is None else np.asarray(search_needed, bool).reshape(-1)
    found = np.zeros(trials.size, bool) if search_found is None else np.asarray(search_found, bool).reshape(-1)
    return [
        {
            "pool": int(pool),
            "n_demos": int(n_demos),
            "trial": int(trials[i]),
            "r_x_m": float(pert[i, 0]),
            "r_y_m": float(pert[i, 1]),
            "r_theta_rad": float(pert[i, 2]),
            "b_x_m": float(pert[i, 3]),
            "b_y_m": float(pert[i, 4]),
            "socket_error_m": float(err[i]),
            "success": int(bool(ok[i])),
            "iterations": int(its[i]),
            "seated_error_m": float(seated[i]),
            "search_needed": int(bool(needed[i])),
            "search_found": int(bool(found[i])),
        }
        for i in range(trials.size)
    ]


def csv_text(rows: list[dict[str, Any]]) -> str:
    """The CSV text of rows with exactly `TRIAL_COLUMNS` (floats with full precision)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(TRIAL_COLUMNS)
    for row in rows:
        writer.writerow([row[c] if c in _INT_COLUMNS else repr(float(row[c])) for c in TRIAL_COLUMNS])
    return buf.getvalue()


def write_csv(path: str | Path, rows: list[dict[str, Any]]) -> Path:
    """Write rows with exactly `TRIAL_COLUMNS`, atomically (floats with full precision)."""
    return atomic_write_text(path, csv_text(rows))


_INT_RE = re.compile(r"-?[0-9]{1,18}")
_FLOAT_RE = re.compile(r"-?(?:[0-9]+\.[0-9]*(?:[eE][-+]?[0-9]+)?|[0-9]+(?:[eE][-+]?[0-9]+)?|inf|nan)")
_FLAGS = ("success", "search_needed", "search_found")
_MEASURED = ("socket_error_m", "seated_error_m")  # may be NaN (not measured, or a diverged simulation)


def read_csv(path: str | Path) -> list[dict[str, Any]]:
    """Read a results CSV back (plain csv module, no pickles), checking every row.

    Raises:
      ResultsNotFoundError: no such file (or a folder).
      ResultsError (naming the file and line): not UTF-8; a header that is neither `TRIAL_COLUMNS` nor one of
        the earlier layouts (without the search columns; without `pool`, read as pool 0); a row with the wrong
        number of fields; a value that is not a plain integer / float; negative counts or ids, flags other than
        0 / 1, inf, or NaN outside the measured error columns; a duplicated (pool, n_demos, trial); a last line
        without its newline (a truncated file).
    """
    path = Path(path)
    if not path.is_file():
        raise ResultsNotFoundError(f"{path}: {'is a folder, not a results CSV' if path.is_dir() else 'missing'}")
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ResultsError(f"{path}: unreadable results CSV ({type(e).__name__}: {e})") from None
    if not text.endswith("\n"):
        raise ResultsError(f"{path}: does not end with a newline (truncated?)")
    try:
        records = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as e:
        raise ResultsError(f"{path}: not a CSV ({e})") from None
    header = tuple(records[0]) if records else ()
    if header not in (TRIAL_COLUMNS, _NO_SEARCH_COLUMNS, _LEGACY_COLUMNS):
        raise ResultsError(f"{path}: expected the columns {','.join(TRIAL_COLUMNS)}, got {','.join(header)[:200]!r}")
    out, seen = [], set()
    for line, rec in enumerate(records[1:], start=2):
        if not rec:
            continue
        if len(rec) != len(header):
            raise ResultsError(f"{path}: line {line} has {len(rec)} fields, expected {len(header)}")
        row = {}
        for c, v in zip(header, rec):
            if c in _INT_COLUMNS:
                if not _INT_RE.fullmatch(v) or int(v) < 0 or (c in _FLAGS and int(v) > 1):
                    raise ResultsError(f"{path}: line {line}: {c} = {v[:30]!r} is not "
                                       f"{'0 or 1' if c in _FLAGS else 'an integer >= 0'}")
                row[c] = int(v)
            else:
                x = float(v) if _FLOAT_RE.fullmatch(v) else None
                if x is None or math.isinf(x) or (math.isnan(x) and c not in _MEASURED):
                    raise ResultsError(f"{path}: line {line}: {c} = {v[:30]!r} is not a finite number")
                row[c] = x
        row = {**_DEFAULTS, **row}
        key = (row["pool"], row["n_demos"], row["trial"])
        if key in seen:
            raise ResultsError(f"{path}: line {line} repeats (pool, n_demos, trial) = {key}")
        seen.add(key)
        out.append(row)
    return out


def summarize_errors(rows: list[dict[str, Any]]) -> dict[int, dict[str, float]]:
    """Per n_demos: mean, median, std of socket_error_m, success rate and count over every row (all pools).

    When the rows come from more than one demonstration pool (`pool` column), each entry also has
    "n_pools", "per_pool_mean_error_m" (list, pools in ascending order), "per_pool_success_rate" (list) and
    "pool_std_of_mean_error_m": the sample standard deviation (ddof = 1) of the per-pool mean errors, i.e.
    the spread of the curve over independently drawn demonstration pools (the error bars of Fig. 11).
    """
    by_n: dict[int, list[dict[str, Any]]] = {}
    for row in rows:
        by_n.setdefault(int(row["n_demos"]), []).append(row)
    out = {}
    for n in sorted(by_n):
        err = np.asarray([r["socket_error_m"] for r in by_n[n]], dtype=np.float64)
        ok = np.asarray([r["success"] for r in by_n[n]], dtype=np.float64)
        its = np.asarray([r["iterations"] for r in by_n[n]], dtype=np.float64)
        needed = np.asarray([r.get("search_needed", 0) for r in by_n[n]], dtype=bool)
        found = np.asarray([r.get("search_found", 0) for r in by_n[n]], dtype=bool)
        out[n] = {
            "n_trials": int(err.size),
            "mean_error_m": float(np.mean(err)),
            "median_error_m": float(np.median(err)),
            "std_error_m": float(np.std(err)),
            "max_error_m": float(np.max(err)),
            "success_rate": float(np.mean(ok)),
            "successes": int(np.sum(ok)),
            "mean_iterations": float(np.mean(its)),
            # the structural search: how often it was needed, what the robot's check reported, and reports of a
            # seated socket that the simulator contradicts
            "search_needed_fraction": float(np.mean(needed)),
            "reported_seated": int(np.sum(found)),
            "false_seated_reports": int(np.sum(found & (ok < 0.5))),
        }
        pools = np.asarray([int(r.get("pool", 0)) for r in by_n[n]])
        ids = sorted(set(pools.tolist()))
        if len(ids) > 1:
            means = [float(np.mean(err[pools == p])) for p in ids]
            out[n].update({
                "n_pools": len(ids),
                "per_pool_mean_error_m": means,
                "per_pool_success_rate": [float(np.mean(ok[pools == p])) for p in ids],
                "pool_std_of_mean_error_m": float(np.std(np.asarray(means), ddof=1)),
            })
    return out
