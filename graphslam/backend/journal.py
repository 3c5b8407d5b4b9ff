"""A write-ahead journal of the measurements an online run accepted, for crash-safe resume.

GTSAM's iSAM2 and the Python factors cannot be pickled (DESIGN.md, GTSAM
facts), so a run's state cannot be saved: it is rebuilt by replaying what
went into it. The online smoother (:func:`graphslam.backend.graph.smooth_online`)
appends one record per ping to ``DIR/journal.gsj`` — the ping's
:class:`~graphslam.missionlog.pings.PingData` as every estimator reads it
(:meth:`~graphslam.missionlog.pings.PingData.to_record`) — and makes it durable
(``flush`` + ``os.fsync``) *before* the update uses it. A process killed at any
point leaves a journal of whole records, plus at most one torn record at the
end, which the reader detects (length + CRC-32 framing) and drops.

On disk: the 8-byte magic ``GSJRNL01``, then frames ``<u32 length><u32
crc32(payload)><payload>`` (little endian), each payload one JSON object
(sorted keys, floats in Python's exact round-trip ``repr``). Frame 0 is the
header (``kind = "header"``: the log's identity digest, the smoother's
configuration, the number of pings); frames 1.. are the pings
(``kind = "ping"``, ``ping = 0, 1, 2, ...`` in order, each exactly once).
A damaged frame followed by more data is corruption, not a torn write,
and is an error. The format is described for users in ``docs/journal.md``.

What the records are replayed *into* (a fresh builder and solver) is the
smoother's business; this module only frames, checks and reads.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphslam.missionlog import MissionLog

log_ = logging.getLogger(__name__)

JOURNAL_FILE = "journal.gsj"
LOCK_FILE = "journal.lock"
MAGIC = b"GSJRNL01"
FORMAT = "graphslam-journal"
VERSION = 2  # 2: a ping record is an encoded missionlog.pings.PingData
_FRAME = struct.Struct("<II")
MAX_RECORD_BYTES = 1 << 30


class JournalError(ValueError):
    """A journal that cannot be used: damaged, or from another log or configuration."""


# -- framing -------------------------------------------------------------------


def encode_record(record: dict) -> bytes:
    """The canonical JSON payload of a record (sorted keys, exact floats).

    >>> encode_record({"b": 0.1, "a": [1, 2]})
    b'{"a":[1,2],"b":0.1}'
    """
    return json.dumps(record, sort_keys=True, separators=(",", ":")).encode()


def frame(payload: bytes) -> bytes:
    """``payload`` framed as length + CRC-32 + payload.

    >>> frame(b"{}").hex()
    '0200000043bfa6a37b7d'
    """
    return _FRAME.pack(len(payload), zlib.crc32(payload)) + payload


@dataclass(frozen=True, kw_only=True)
class Frames:
    """The whole frames of a journal file and what came after them.

    Attributes
    ----------
    payloads : list of bytes
        Payloads of the valid frames, in order.
    valid_end : int
        Byte offset just past the last valid frame (where the next append goes).
    torn_bytes : int
        Bytes after ``valid_end`` (a torn last write), 0 if none.
    """

    payloads: list[bytes] = field(default_factory=list)
    valid_end: int = 0
    torn_bytes: int = 0


def split_frames(data: bytes, *, source: str = "journal") -> Frames:
    """Split a journal file's bytes into frames; a damaged last frame is dropped.

    Raises
    ------
    JournalError
        If the magic is wrong, or a damaged frame is followed by more data
        (corruption in the middle: appends never rewrite what is there).
    """
    if len(data) < len(MAGIC):
        # Killed while writing the magic itself: an empty journal.
        if MAGIC.startswith(data):
            return Frames(valid_end=0, torn_bytes=len(data))
        raise JournalError(f"{source}: not a graphslam journal (bad magic {data!r})")
    if data[: len(MAGIC)] != MAGIC:
        raise JournalError(f"{source}: not a graphslam journal (bad magic {data[:8]!r})")
    pos = len(MAGIC)
    payloads: list[bytes] = []
    while pos < len(data):
        bad = None
        if len(data) - pos < _FRAME.size:
            bad = "short frame header"
        else:
            length, crc = _FRAME.unpack_from(data, pos)
            end = pos + _FRAME.size + length
            if length > MAX_RECORD_BYTES or end > len(data):
                bad = "frame runs past the end of the file"
            else:
                payload = data[pos + _FRAME.size : end]
                if zlib.crc32(payload) != crc:
                    if end < len(data):
                        raise JournalError(
                            f"{source}: frame {len(payloads)} at byte {pos} fails its CRC-32 "
                            f"check and is followed by {len(data) - end} more bytes: the "
                            "journal is corrupt (not a torn last write)"
                        )
                    bad = "CRC-32 mismatch in the last frame"
        if bad is not None:
            log_.warning(
                "%s: dropping a torn last record (%s, %d bytes at byte %d)",
                source,
                bad,
                len(data) - pos,
                pos,
            )
            return Frames(payloads=payloads, valid_end=pos, torn_bytes=len(data) - pos)
        payloads.append(payload)
        pos = end
    return Frames(payloads=payloads, valid_end=pos, torn_bytes=0)


# -- what identifies a run ------------------------------------------------------


def log_digest(log: MissionLog) -> str:
    """SHA-256 over a log's measurement tables, metadata and sensor metadata (hex).

    The truth is left out: estimators never read it. Two logs with the same
    digest feed an estimator exactly the same numbers.
    """
    h = hashlib.sha256()
    h.update(json.dumps(_plain(log.meta), sort_keys=True).encode())
    h.update(json.dumps(_plain(log.sensors), sort_keys=True).encode())
    for name, table in log.tables().items():
        h.update(name.encode())
        for col, arr in table.columns().items():
            arr = np.ascontiguousarray(arr)
            h.update(f"{col}:{arr.dtype.str}:{arr.size}".encode())
            h.update(arr.tobytes())
    return h.hexdigest()


def _plain(value):
    if hasattr(value, "items"):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def header_record(*, log: MissionLog, config: dict, method: str) -> dict:
    """The journal's first record: the log's identity and the run's configuration."""
    return {
        "kind": "header",
        "format": FORMAT,
        "version": VERSION,
        "method": method,
        "log_digest": log_digest(log),
        "n_pings": len(log.pings),
        "config": _plain(config),
    }


def check_header(stored: dict, expected: dict, *, source: str) -> None:
    """Raise :class:`JournalError` naming the first thing that differs."""
    for key in ("format", "version", "method", "log_digest", "n_pings"):
        if stored.get(key) != expected.get(key):
            what = "mission log" if key in ("log_digest", "n_pings") else key
            old, new = stored.get(key), expected.get(key)
            if key == "log_digest":  # 12 hex digits name a log well enough in a message
                old, new = str(old)[:12], str(new)[:12]
            raise JournalError(
                f"{source}: cannot resume: the journal was written for another {what} "
                f"({key} {old!r}, this run {new!r})"
            )
    old, new = stored.get("config", {}), expected["config"]
    for key in sorted(set(old) | set(new)):
        if old.get(key) != new.get(key):
            raise JournalError(
                f"{source}: cannot resume with another configuration: {key} was "
                f"{old.get(key)!r} in the journal, {new.get(key)!r} now"
            )


# -- the journal ----------------------------------------------------------------


def read_journal(directory) -> tuple[dict | None, list[dict], Frames]:
    """The header and ping records of ``DIR/journal.gsj`` (a torn last record dropped).

    Returns ``(None, [], frames)`` when there is no journal yet (or only a torn
    header). Raises :class:`JournalError` for corruption or pings out of order
    (a ping missing or recorded twice).
    """
    path = Path(directory) / JOURNAL_FILE
    if not path.exists():
        return None, [], Frames()
    frames = split_frames(path.read_bytes(), source=str(path))
    if not frames.payloads:
        return None, [], frames
    try:
        records = [json.loads(p) for p in frames.payloads]
    except ValueError as exc:
        raise JournalError(f"{path}: a record is not valid JSON ({exc})") from exc
    header, pings = records[0], records[1:]
    if header.get("kind") != "header" or header.get("format") != FORMAT:
        raise JournalError(f"{path}: the first record is not a {FORMAT} header")
    for i, rec in enumerate(pings):
        if rec.get("kind") != "ping" or rec.get("ping") != i:
            raise JournalError(
                f"{path}: record {i + 1} should be ping {i}, holds "
                f"{rec.get('kind')} {rec.get('ping')!r} (a ping missing or recorded twice)"
            )
    return header, pings, frames


class Journal:
    """An open journal: append records durably; one writer at a time (``flock``).

    Use :meth:`open`; close it (or use it as a context manager) when done.
    """

    def __init__(self, path: Path, handle, lock_fd: int) -> None:
        self.path = path
        self._f = handle
        self._lock_fd = lock_fd

    @classmethod
    def open(cls, directory, *, header: dict, resume: bool) -> tuple[Journal, list[dict], dict]:
        """Open (or create) the journal in ``directory`` for a run with ``header``.

        Parameters
        ----------
        directory : path
            Created if needed.
        header : dict
            From :func:`header_record`.
        resume : bool
            True: continue an existing journal (its header must match
            ``header``; a torn last record is cut off); with no journal yet
            a new one is started. False: the directory must not hold a
            journal with records already.

        Returns
        -------
        journal : Journal
        pings : list of dict
            The ping records already journaled, to replay (empty for a new one).
        info : dict
            ``replayed_pings``, ``torn_bytes_dropped``, ``path``.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        lock_fd = _lock(directory)
        try:
            path = directory / JOURNAL_FILE
            stored, pings, frames = read_journal(directory)
            if stored is not None and not resume:
                raise JournalError(
                    f"{path}: a journal of {len(pings)} pings is already there; pass "
                    "--resume (resume=True) to continue it or use another directory"
                )
            if stored is None:
                handle = _create(path, header)
                pings, torn = [], frames.torn_bytes
            else:
                check_header(stored, header, source=str(path))
                handle = open(path, "r+b")  # noqa: SIM115 (kept open for appends)
                if frames.torn_bytes:
                    handle.truncate(frames.valid_end)
                handle.seek(frames.valid_end)
                _sync(handle)
                torn = frames.torn_bytes
        except BaseException:
            os.close(lock_fd)
            raise
        info = {"path": str(path), "replayed_pings": len(pings), "torn_bytes_dropped": torn}
        return cls(path, handle, lock_fd), pings, info

    def append(self, record: dict) -> None:
        """Write one record and make it durable (flush + fsync) before returning."""
        self._f.write(frame(encode_record(record)))
        _sync(self._f)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
            os.close(self._lock_fd)

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sync(handle) -> None:
    handle.flush()
    os.fsync(handle.fileno())


def _create(path: Path, header: dict):
    # A fresh file (a torn header from a killed start is simply replaced);
    # the directory is synced too so that the new name itself is durable.
    handle = open(path, "wb")  # noqa: SIM115 (kept open for appends)
    handle.write(MAGIC + frame(encode_record(header)))
    _sync(handle)
    with contextlib.suppress(OSError):
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    return handle


def lock_exclusive(path) -> int | None:
    """Take an exclusive ``flock`` on ``path`` (created if needed) without waiting.

    Returns the open descriptor (the lock lasts until it is closed, or until
    the process ends, however it ends: a lock never outlives its holder), or
    None when another open file holds the lock. Shared by the journal and
    the output folders of :mod:`graphslam.studies.outputs`.
    """
    import fcntl

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return None
        raise
    return fd


def _lock(directory: Path) -> int:
    fd = lock_exclusive(directory / LOCK_FILE)
    if fd is None:
        raise JournalError(f"{directory}: the journal is in use by another running process")
    return fd
