"""The campaign's output folder: one file per finished run, written atomically.

Layout of ``OUT/``::

    campaign.json          the SPEC's fingerprint and name (a resume with another SPEC is refused)
    .lock                  flock-held while a campaign process works on OUT
    runs/run-00017.json    run 17's record {"row", "trace"}: written to a temporary file in
                           runs/, fsynced, then renamed -- a reader sees all of it or nothing
    attempts.log           one line per run started (see ground.campaign.runner)
    results.parquet        one row per run (rebuilt from runs/ at the end and on stop)
    results.csv            the same table; list values as JSON
    summary.md, plots/*.png

A run's file is keyed by its index, so a row can never be duplicated; a run is "done" when its
file exists (ok or failed), and a resume submits only the runs without one.
"""
from __future__ import annotations

import fcntl
import json
import math
import os
from pathlib import Path

from flightsw.configschema import ConfigError
from ground.timeseries import atomic_output


def atomic_write_text(path: Path, text: str) -> None:
    with atomic_output(path) as f:
        f.write(text)


def _clean(o):
    """JSON-safe: NaN/inf become null (a failed run's partial numbers are not kept as NaN)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "item"):          # numpy scalars
        return _clean(o.item())
    return o


class RunStore:
    def __init__(self, out_dir: str | Path):
        self.out = Path(out_dir)
        self.runs_dir = self.out / "runs"
        self._lock_fd = None

    def open(self, camp) -> None:
        """Create OUT, take the lock, check the SPEC fingerprint. ConfigError when refused."""
        self.out.mkdir(parents=True, exist_ok=True)
        self.runs_dir.mkdir(exist_ok=True)
        fd = os.open(self.out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(self.out, "--out", "another campaign process is working on this folder") from None
        self._lock_fd = fd
        meta = self.out / "campaign.json"
        want = {"name": camp.file.name, "fingerprint": camp.fingerprint, "runs": camp.file.runs,
                "spec": camp.source}
        if meta.exists():
            have = json.loads(meta.read_text())
            if have.get("fingerprint") != camp.fingerprint:
                self.close()
                raise ConfigError(self.out, "--out", f"holds campaign {have.get('name')!r} with another SPEC "
                                  f"(fingerprint {have.get('fingerprint')} != {camp.fingerprint}); "
                                  "use a new --out to run a changed SPEC")
        else:
            atomic_write_text(meta, json.dumps(want, indent=2) + "\n")

    def private_fds(self) -> tuple[int, ...]:
        """Descriptors of this process alone (the lock): a forked worker closes its copies."""
        return () if self._lock_fd is None else (self._lock_fd,)

    def close(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def path(self, k: int) -> Path:
        return self.runs_dir / f"run-{k:05d}.json"

    def done(self) -> set[int]:
        out = set()
        for p in self.runs_dir.glob("run-*.json"):
            try:
                out.add(int(p.stem.split("-")[1]))
            except ValueError:
                pass
        return out

    def write(self, record: dict) -> None:
        k = record["row"]["run"]
        atomic_write_text(self.path(k), json.dumps(_clean(record), allow_nan=False) + "\n")

    def read(self, k: int) -> dict:
        return json.loads(self.path(k).read_text())

    def records(self, n_runs: int) -> list[dict]:
        return [self.read(k) for k in sorted(self.done()) if k < n_runs]


def flat_row(rec: dict) -> dict:
    """One table row: run, status, error, wall_s, worker, sensor_seed, param:*, metrics, ok:*."""
    r = rec["row"]
    row = {"run": r["run"], "status": r["status"], "error": r.get("error"), "wall_s": r.get("wall_s"),
           "worker": r.get("worker"), "started_utc": r.get("started_utc"), "sensor_seed": r.get("sensor_seed")}
    for k, v in (r.get("params") or {}).items():
        row[f"param:{k}"] = v
    for k, v in (r.get("criteria") or {}).items():
        row[f"ok:{k}"] = v
    for k, v in (r.get("metrics") or {}).items():
        if k in row:
            continue
        row[k] = v
    return row


def write_tables(out_dir: Path, records: list[dict]) -> tuple[Path, Path]:
    """results.parquet and results.csv (atomic: temporary file, then rename)."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    rows = [flat_row(r) for r in records]
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    data = {c: [r.get(c) for r in rows] for c in cols}
    arrays = {}
    for c, vals in data.items():
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):       # mixed kinds: keep them as JSON text
            arrays[c] = pa.array([None if v is None else json.dumps(v) for v in vals], type=pa.string())
    table = pa.table(arrays) if arrays else pa.table({"run": pa.array([], pa.int64())})
    pq_path, csv_path = out_dir / "results.parquet", out_dir / "results.csv"
    with atomic_output(pq_path, "wb") as fh:
        pq.write_table(table, fh)
    # CSV: nested values as JSON text
    csv_arrays = {}
    for c in table.column_names:
        col = table.column(c)
        if pa.types.is_list(col.type) or pa.types.is_struct(col.type) or pa.types.is_null(col.type):
            csv_arrays[c] = pa.array([None if v is None else json.dumps(v) for v in col.to_pylist()],
                                     type=pa.string())
        else:
            csv_arrays[c] = col
    with atomic_output(csv_path, "wb") as fh:
        pcsv.write_csv(pa.table(csv_arrays), fh)
    return pq_path, csv_path
