"""One results folder, many writers: atomic writes, leases and locks that work across hosts (NFS too).

Several launcher jobs, on one host or many, may write into one ``results_dir`` at the same time.

* **Atomic writes** (``atomic_write_text`` / ``_bytes`` / ``_parquet`` / ``atomic_write``): the data goes to
  ``.<name>.<host>.<pid>.<random>.tmp`` beside the target, then ``os.replace`` puts it under the final name.
  Readers see the old file or the new one, never a half-written one; two writers never share a temp name
  (the host and pid differ, and a random part covers pid reuse / containers with the same hostname).
* **Leases** (``Lease``): a file created with ``O_CREAT | O_EXCL`` (atomic on local file systems and on
  NFSv3+, no ``fcntl``/``flock``, which NFS may not have) holding its owner (host, pid, token).  Its
  holder refreshes it (``mtime``) from a daemon thread every ``ttl / 4`` seconds; a lease whose ``mtime`` is
  older than ``ttl`` belongs to a job that died (SIGKILL, a lost node) and is taken over.  Takeover renames
  the stale file to a unique name first (only one taker's ``rename`` can succeed) and checks it renamed
  the lease it judged stale, so two takers never both win.  Clocks of the hosts must agree to well within
  ``ttl`` (NTP); the default ``ttl`` is two minutes (``LADDER_LEASE_TTL`` overrides it).
* **Locks** (``file_lock``): a lease that waits (polling) until it is free: the reference build and the
  carries file use it.
* ``RunQueue``: the runner's loop over its runs.  A run whose lease another job holds goes to the back of
  the queue; when it comes round again, its record (written by the other job) is reused as it is.
"""
from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import secrets
import socket
import threading
import time
import weakref
from collections import deque
from pathlib import Path
from typing import Callable, Iterable, Iterator

log = logging.getLogger("ladder")

DEFAULT_TTL = float(os.environ.get("LADDER_LEASE_TTL", "120"))
HOST = socket.gethostname()


def unique_tag() -> str:
    """``<host>.<pid>.<random>``: unique across hosts, processes and pid reuse."""
    return f"{HOST}.{os.getpid()}.{secrets.token_hex(4)}"


def temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{unique_tag()}.tmp")


# ---------------------------------------------------------------------------------------------------
# Atomic writes


def atomic_write(path, writer: Callable[[Path], None]) -> Path:
    """``writer(tmp)`` writes the file; it then replaces ``path`` atomically.  The temp file is removed
    on any error (the target is untouched)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path)
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path, data: bytes) -> Path:
    def w(tmp: Path):
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            with contextlib.suppress(OSError):
                os.fsync(f.fileno())  # NFS: the data reaches the server before the rename makes it visible

    return atomic_write(path, w)


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_parquet(path, df) -> Path:
    return atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))


# ---------------------------------------------------------------------------------------------------
# Leases

_LIVE: "weakref.WeakSet[Lease]" = weakref.WeakSet()


class Lease:
    """An exclusive claim on ``path`` (the lease file) with expiry; see the module docstring.

    ``acquire()`` returns True when this process now holds it; ``release()`` removes it (only if it is
    still ours).  ``held()`` says whether the file still names us (a lease can be lost if it was taken
    over while we were stopped for longer than ``ttl``).
    """

    def __init__(self, path, ttl: float | None = None, what: str = ""):
        self.path = Path(path)
        self.ttl = float(DEFAULT_TTL if ttl is None else ttl)
        self.what = what
        self.token = unique_tag()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.acquired = False

    # -- the lease file
    def _payload(self) -> bytes:
        return json.dumps({"host": HOST, "pid": os.getpid(), "token": self.token, "what": self.what,
                           "ttl": self.ttl, "created": time.time()}).encode()

    def _create(self) -> bool:
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "wb") as f:
            f.write(self._payload())
        return True

    @staticmethod
    def read(path) -> dict | None:
        """The lease's owner (``host``, ``pid``, ``token``…) and ``age_s``; None when there is none."""
        path = Path(path)
        try:
            st = path.stat()
            text = path.read_text()
        except (FileNotFoundError, NotADirectoryError):
            return None
        try:
            info = json.loads(text) if text else {}
        except ValueError:
            info = {}  # a lease being written (or torn): judged by its age alone
        if not isinstance(info, dict):
            info = {}
        info["age_s"] = time.time() - st.st_mtime
        info["mtime_ns"] = st.st_mtime_ns
        return info

    def _stale(self, info: dict) -> bool:
        ttl = float(info.get("ttl") or self.ttl)
        if info["age_s"] > ttl:
            return True
        # same host: a dead owner is known at once (no need to wait for its lease to expire)
        if info.get("host") == HOST and isinstance(info.get("pid"), int) and info["pid"] != os.getpid():
            try:
                os.kill(info["pid"], 0)
            except ProcessLookupError:
                return True
            except PermissionError:
                pass
        return False

    def _take_over(self, info: dict) -> bool:
        """Move the stale lease aside; True when the one we moved is the one we judged stale."""
        aside = self.path.with_name(f"{self.path.name}.stale.{self.token}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return False  # someone else took it over (or its owner released it): try to create again
        moved = Lease.read(aside) or {}
        if moved.get("token") == info.get("token") and moved.get("mtime_ns") == info.get("mtime_ns"):
            with contextlib.suppress(OSError):
                os.unlink(aside)
            log.warning("%s: took over a stale lease of %s pid %s (%.0f s old)", self.path, info.get("host"),
                        info.get("pid"), info["age_s"])
            return True
        # we moved a fresh lease (someone renewed or re-created it in between): put it back, unless a third
        # job has created one since (then its first owner finds out on its next refresh)
        try:
            os.link(aside, self.path)
        except OSError:
            pass
        with contextlib.suppress(OSError):
            os.unlink(aside)
        return False

    def try_acquire(self) -> bool:
        """One attempt: True when we now hold the lease."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            if self._create():
                self._started()
                return True
            info = Lease.read(self.path)
            if info is None:
                continue  # released in between
            if info.get("token") == self.token:
                return True
            if not self._stale(info):
                return False
            self._take_over(info)
        return False

    def acquire(self, wait: bool = True, timeout: float | None = None, poll: float = 0.2) -> bool:
        """Take the lease; ``wait``: poll until it is free (or ``timeout`` seconds passed)."""
        t0 = time.monotonic()
        delay = poll
        said = False
        while True:
            if self.try_acquire():
                return True
            if not wait or (timeout is not None and time.monotonic() - t0 > timeout):
                return False
            if not said and time.monotonic() - t0 > 5:
                o = Lease.read(self.path) or {}
                log.info("waiting for %s (held by %s pid %s)", self.path, o.get("host"), o.get("pid"))
                said = True
            time.sleep(delay)
            delay = min(delay * 1.5, 2.0)

    def _started(self):
        self.acquired = True
        _LIVE.add(self)
        self._stop.clear()
        self._thread = threading.Thread(target=self._beat, name=f"lease:{self.path.name}", daemon=True)
        self._thread.start()

    def _beat(self):
        period = max(self.ttl / 4, 0.05)
        while not self._stop.wait(period):
            try:
                if not self.held():
                    log.error("%s: lease lost (taken over by another job after more than %.0f s without a "
                              "refresh)", self.path, self.ttl)
                    return
                os.utime(self.path)
            except OSError:
                pass

    def held(self) -> bool:
        info = Lease.read(self.path)
        return info is not None and info.get("token") == self.token

    def release(self):
        if not self.acquired:
            return
        self.acquired = False
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        with contextlib.suppress(OSError):
            if self.held():
                # rename first so that a concurrent takeover never deletes a lease that is not ours
                aside = self.path.with_name(f"{self.path.name}.done.{self.token}")
                os.rename(self.path, aside)
                moved = Lease.read(aside) or {}
                if moved.get("token") == self.token:
                    os.unlink(aside)
                else:
                    with contextlib.suppress(OSError):
                        os.link(aside, self.path)
                    os.unlink(aside)
        _LIVE.discard(self)

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()


@atexit.register
def _release_all():  # an orderly exit never leaves a lease behind
    for lease in list(_LIVE):
        with contextlib.suppress(Exception):
            lease.release()


@contextlib.contextmanager
def file_lock(path, ttl: float | None = None, what: str = ""):
    """An exclusive lock across processes and hosts (waits until it is free); a lock whose holder died
    is taken over after ``ttl`` (at once on the same host)."""
    lease = Lease(path, ttl, what or Path(path).name)
    lease.acquire(wait=True)
    try:
        yield lease
    finally:
        lease.release()


# ---------------------------------------------------------------------------------------------------
# The runner's queue of runs


LATER = object()  # RunQueue.reuse: another job renders this run now; it comes round again


def _as_record(rec, h: str):
    return rec if isinstance(rec, dict) and rec.get("config_hash") == h and "status" in rec else None


class RunQueue:
    """Iterates over ``runs``; ``reuse`` / ``claim`` take the run's lease (``<record>.json.lease``) or,
    when another live job holds it, send the run to the back of the queue.

    A run that came back after waiting for another job is ``waited_for(h)``: its record, once there, is
    that job's result and is used as it is (whatever its status, even with ``force``).  The lease of the
    run in hand is released when the next run is taken from the queue (its record is written by then)
    and when the queue ends.  A run that comes round again less than ``poll`` seconds after it was sent
    back waits for the rest of that time; a holder that dies is taken over after the lease's ``ttl``.
    """

    def __init__(self, runs: Iterable, ttl: float | None = None, poll: float = 0.5):
        self._q = deque((r, None) for r in runs)
        self.ttl, self.poll = ttl, poll
        self._lease: Lease | None = None
        self._waited: set[str] = set()
        self._current = None
        self.deferred = 0  # runs that another job was rendering when this one reached them

    def __iter__(self) -> Iterator:
        try:
            while self._q:
                self._release()
                run, t_back = self._q.popleft()
                if t_back is not None:
                    time.sleep(max(0.0, t_back + self.poll - time.monotonic()))
                self._current = run
                yield run
        finally:
            self._release()

    def _release(self):
        if self._lease is not None:
            self._lease.release()
            self._lease = None

    release = _release

    def claim(self, rec_path, h: str = "") -> bool:
        """Take the lease of the current run; False (and the run goes to the back) when another job has
        it."""
        lease = Lease(Path(str(rec_path) + ".lease"), self.ttl, what=h or Path(rec_path).stem)
        if lease.try_acquire():
            self._lease = lease
            return True
        owner = Lease.read(lease.path) or {}
        if h not in self._waited:
            log.info("run %s is being rendered by %s pid %s: taking it up after the others", h,
                     owner.get("host"), owner.get("pid"))
            self.deferred += 1
        self._waited.add(h)
        self._q.append((self._current, time.monotonic()))
        return False

    def waited_for(self, h: str) -> bool:
        return h in self._waited

    def reuse(self, rec_path, h: str, load: Callable[[], dict | None], force: bool = False):
        """The record to use for run ``h`` instead of rendering it, ``LATER`` (another job is rendering it:
        ``continue``), or None: render it (this job now holds its lease).

        ``load()`` reads and checks an earlier record (``runner.load_record``); a record written by another
        job of this sweep (after this one waited for it, or just before this one's claim) is used as it is.
        """
        rec_path = Path(rec_path)
        existed = rec_path.exists()
        if existed and self.waited_for(h):
            rec = _as_record(read_record_anyway(rec_path), h)
            if rec is not None:
                return rec
        if existed and not force:
            rec = load()
            if rec is not None:
                return rec
        if not self.claim(rec_path, h):
            return LATER
        if not existed and rec_path.exists():  # another job finished it between our look and our claim
            rec = _as_record(read_record_anyway(rec_path), h)
            if rec is not None:
                self._release()
                return rec
        return None


def read_record_anyway(path) -> dict | None:
    """A record written by another job while this one waited: used as it is (None when unreadable)."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_write_parquet", "Lease",
           "file_lock", "RunQueue", "LATER", "read_record_anyway", "unique_tag", "HOST", "DEFAULT_TTL"]

