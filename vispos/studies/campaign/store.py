"""A campaign's folder on disk: the manifest, the append-only trial records and the final files.

Files (all JSON, UTF-8):

- ``manifest.json``: the campaign's parameters and nominal poses, written first (atomically: tmp + rename).
- ``trials.jsonl``: one record per finished trial (:meth:`vispos.studies.campaign.record.TrialRecord.to_json`),
  appended by the parent process as task results arrive, flushed and fsync'ed per task batch. A torn last line
  (the process died while writing it) is dropped when the file is read, and cut off before appending
  (:meth:`CampaignStore.open_records`).
  When the campaign completes it is rewritten sorted by (pose, trial), atomically.
- ``summary.json`` (and ``primary_fit.json`` with ``--fit-primary``): written atomically at the end.
- ``installations/<k>/<name>.json``: the setup results of installation k (e.g. a camera's calibration), each
  written atomically when its task finishes (k = 0 for the nominal world).
- ``.lock``: held (``flock``) by the process running the campaign (:meth:`CampaignStore.lock`), so that a second
  run in the same folder -- a ``--resume`` or ``--force`` while the first still appends -- is refused instead of
  appending beside it or deleting its files.

A record (rounded by :mod:`vispos.studies.campaign.record`) is serialised with sorted keys, so the same trial gives
byte-identical lines whichever executor or chunking ran it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from vision.atomic import write_files_atomically
from vispos.files import json_bytes

__all__ = [
    "FINAL_FILES",
    "LOCK",
    "MANIFEST",
    "SUMMARY",
    "TRIALS",
    "CampaignStore",
    "dumps",
    "record_key",
]

LOCK = ".lock"
MANIFEST = "manifest.json"
TRIALS = "trials.jsonl"
SUMMARY = "summary.json"
PRIMARY_FIT = "primary_fit.json"
FINAL_FILES = (TRIALS, SUMMARY, PRIMARY_FIT)


def record_key(record: dict[str, Any]) -> tuple[int, int, int]:
    """(installation, pose, trial) of a record."""
    return int(record.get("installation", 0)), int(record["pose"]), int(record["trial"])


def dumps(record: dict[str, Any]) -> str:
    """One JSON line (sorted keys, no spaces): the same record always gives the same bytes."""
    return json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False)


class CampaignStore:
    """The files of one campaign folder (module docstring)."""

    def __init__(self, out_dir: str | Path) -> None:
        self.dir = Path(out_dir)
        self.manifest_path = self.dir / MANIFEST
        self.trials_path = self.dir / TRIALS
        self.summary_path = self.dir / SUMMARY
        self.primary_fit_path = self.dir / PRIMARY_FIT

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the folder's ``.lock`` for a run (module docstring); ValueError naming the folder when another
        process holds it."""
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / LOCK
        with open(path, "a+", encoding="utf-8") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.seek(0)
                holder = fh.read().strip() or "another process"
                raise ValueError(
                    f"{self.dir}: a campaign is running in this folder ({holder} holds {path}); wait for it to "
                    "finish, or give another --out"
                ) from None
            fh.seek(0)
            fh.truncate()
            fh.write(f"process {os.getpid()}\n")
            fh.flush()
            try:
                yield
            finally:
                fh.seek(0)
                fh.truncate()
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    # ----------------------------------------------------------------- manifest
    def has_manifest(self) -> bool:
        """Whether the folder holds a manifest (a campaign was started here)."""
        return self.manifest_path.is_file()

    def read_manifest(self) -> dict[str, Any]:
        """The manifest; OSError when missing, ValueError naming the file when it is not a JSON object."""
        try:
            data = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{self.manifest_path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{self.manifest_path}: expected a JSON object")
        return data

    def start(self, manifest: dict[str, Any]) -> None:
        """Begin a fresh campaign: remove this folder's campaign files (only those: the records, summaries and
        setup results), write the manifest."""
        self.dir.mkdir(parents=True, exist_ok=True)
        for name in FINAL_FILES:
            (self.dir / name).unlink(missing_ok=True)
        setup = self.dir / "installations"
        if setup.is_dir():
            for f in setup.glob("*/*.json"):
                f.unlink()
        write_files_atomically([(self.manifest_path, json_bytes(manifest))])

    # ----------------------------------------------------------------- records
    def read_records(self, repair: bool = False) -> list[dict[str, Any]]:
        """The records written so far, in file order, without duplicates (the first of an (installation, pose,
        trial) key wins). Bytes after the last newline are the torn tail of an interrupted write: dropped and, with
        ``repair``, cut off the file. A bad complete line is a ValueError naming the file and line."""
        if not self.trials_path.exists():
            return []
        raw = self.trials_path.read_bytes()
        complete, newline, _tail = raw.rpartition(b"\n")
        records: list[dict[str, Any]] = []
        seen: set[tuple[int, int, int]] = set()
        for number, line in enumerate(complete.split(b"\n") if newline else [], 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                key = record_key(rec)
            except (UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{self.trials_path}: line {number}: not a trial record: {exc}") from None
            if key not in seen:
                seen.add(key)
                records.append(rec)
        good_end = len(complete) + len(newline)
        if repair and good_end < len(raw):
            with open(self.trials_path, "r+b") as fh:
                fh.truncate(good_end)
        return records

    def open_records(self) -> IO[str]:
        """The records file opened for appending, its torn tail (if any) cut off first."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self.read_records(repair=True)
        return open(self.trials_path, "a", encoding="utf-8")

    @staticmethod
    def append(fh: IO[str], records: Iterable[dict[str, Any]]) -> None:
        """Append records (one line each) and make them durable (flush + fsync)."""
        fh.write("".join(dumps(r) + "\n" for r in records))
        fh.flush()
        os.fsync(fh.fileno())

    # ----------------------------------------------------------------- setup results
    def setup_dir(self, installation: int) -> Path:
        """``installations/<k>/``."""
        return self.dir / "installations" / str(int(installation))

    def setup_results(self, installation: int) -> dict[str, dict[str, Any]]:
        """The stored setup results of an installation, name -> content; a file that is not valid JSON (a
        write torn before its rename cannot happen, but a hand-edited file can) is a ValueError naming it."""
        d = self.setup_dir(installation)
        out: dict[str, dict[str, Any]] = {}
        if d.is_dir():
            for f in sorted(d.glob("*.json")):
                try:
                    out[f.stem] = json.loads(f.read_text(encoding="utf-8"))
                except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise ValueError(f"{f}: not valid JSON: {exc}") from None
        return out

    def write_setup_result(self, installation: int, name: str, content: dict[str, Any]) -> Path:
        """Store one setup result (atomically)."""
        path = self.setup_dir(installation) / f"{name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_files_atomically([(path, json_bytes(content))])
        return path

    # ----------------------------------------------------------------- final files
    def finish(
        self,
        records: Sequence[dict[str, Any]],
        summary: dict[str, Any],
        extra: dict[Path, dict[str, Any]] | None = None,
    ) -> None:
        """Write ``trials.jsonl`` sorted by (installation, pose, trial), ``summary.json`` and the ``extra`` JSON files
        (path -> content, e.g. ``primary_fit.json``), each atomically."""
        ordered = sorted(records, key=record_key)
        body = "".join(dumps(r) + "\n" for r in ordered).encode("utf-8")
        files = [(self.trials_path, body), (self.summary_path, json_bytes(summary))]
        files += [(path, json_bytes(data)) for path, data in (extra or {}).items()]
        write_files_atomically(files)
