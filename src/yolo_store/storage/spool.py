"""Append-only durable spool of documents waiting for the database (no rospy).

While the server is unreachable the database node appends each array here before it
acknowledges it, so an acknowledged array survives a crash of the node.  Records are
``<length u32><crc32 u32><BSON>``; every append is fsync'd.  Replay returns the
records in the order they were appended and stops at a torn tail (a record whose
append was cut off by a crash, and so was never acknowledged).  After everything has
reached the server the file is truncated.

One process at a time: ``Spool`` takes an exclusive ``flock`` on ``<path>.lock`` (which
also names the holder: pid, owner, since when) for as long as it is open, because a
second process appending to or truncating the same file would lose the other's
records.  A spool held by someone else raises ``SpoolLockedError`` naming the path and
the holder.  The kernel drops the lock when the holder exits, ``kill -9`` included.
"""
import datetime
import fcntl
import logging
import os
import struct
import time
import zlib

import bson

log = logging.getLogger(__name__)

_HEADER = struct.Struct('<II')


class SpoolLockedError(OSError):
    """The spool is held by another process (or another open ``Spool`` of this one)."""


class Spool:
    """``owner`` is written into the lock file (e.g. the node's name); ``lock_wait_s`` is
    how long to wait for a spool held by someone else before ``SpoolLockedError``."""

    def __init__(self, path, logger=None, owner='', lock_wait_s=0.0):
        self.path = os.path.abspath(os.path.expanduser(path))
        self.lock_path = self.path + '.lock'
        self.log = logger or log
        directory = os.path.dirname(self.path)
        os.makedirs(directory, exist_ok=True)
        self._lock_fd = _lock(self.lock_path, self.path, owner, lock_wait_s)
        try:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        except BaseException:
            os.close(self._lock_fd)
            raise
        _fsync_dir(directory)
        self._valid_end = None

    def close(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def size(self):
        return os.fstat(self._fd).st_size

    def append(self, doc):
        """Append one document and fsync; when this returns the record is on disk."""
        if self._valid_end is None:
            self.replay()  # find where intact records end before writing after them
        if self._valid_end != self.size():
            # Drop a torn tail so new records are not hidden behind it.
            os.ftruncate(self._fd, self._valid_end)
        data = bson.encode(doc)
        record = _HEADER.pack(len(data), zlib.crc32(data)) + data
        written = os.write(self._fd, record)
        if written != len(record):
            os.ftruncate(self._fd, self._valid_end)
            raise OSError('short write to spool %s (%d of %d bytes)' % (self.path, written, len(record)))
        os.fsync(self._fd)
        self._valid_end += len(record)

    def replay(self):
        """All intact records, oldest first."""
        docs = []
        offset = 0
        size = self.size()
        with open(self.path, 'rb') as f:
            while offset < size:
                f.seek(offset)
                header = f.read(_HEADER.size)
                if len(header) < _HEADER.size:
                    self.log.warning('spool %s: torn record header at byte %d ignored', self.path, offset)
                    break
                length, crc = _HEADER.unpack(header)
                data = f.read(length)
                if len(data) < length or zlib.crc32(data) != crc:
                    self.log.warning('spool %s: incomplete or damaged record at byte %d ignored '
                                     '(%d bytes after it dropped)', self.path, offset, size - offset)
                    break
                try:
                    docs.append(bson.decode(data))
                except Exception as e:  # bson raises several types for bad data
                    self.log.warning('spool %s: undecodable record at byte %d ignored: %s', self.path, offset, e)
                    break
                offset += _HEADER.size + length
        self._valid_end = offset
        return docs

    def truncate(self):
        """Empty the spool (everything in it is stored on the server)."""
        os.ftruncate(self._fd, 0)
        os.fsync(self._fd)
        self._valid_end = 0


def _lock(lock_path, path, owner, wait_s):
    """An fd holding an exclusive flock on ``lock_path`` (never deleted, so that two
    processes always lock the same inode), with the holder written into it."""
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + max(0.0, wait_s)
    try:
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise SpoolLockedError(
                        'spool %s is in use by %s (lock file %s); two processes must never share a spool: '
                        'give each database node its own ~spool_path (the default is one per node name)'
                        % (path, _holder(lock_path), lock_path))
                time.sleep(0.05)
        since = datetime.datetime.now().astimezone().isoformat(timespec='seconds')
        info = ('pid %d%s, since %s\n' % (os.getpid(), ', ' + owner if owner else '', since)).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, info, 0)
        return fd
    except BaseException:
        os.close(fd)
        raise


def _holder(lock_path):
    try:
        with open(lock_path, errors='replace') as f:
            text = f.read(300).strip()
    except OSError:
        text = ''
    return text or 'another process (holder unknown)'


def _fsync_dir(directory):
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
