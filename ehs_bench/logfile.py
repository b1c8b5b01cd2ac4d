"""The log file as the writer process writes it: whole records on the disk, and a damaged
file (a full disk, an I/O error) ended where its last whole record ends."""

from __future__ import annotations

import errno
import logging
import os
import struct

_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER, _OP_CHUNK, _OP_METADATA, _OP_DATA_END = 0x02, 0x06, 0x0C, 0x0F
_OPEN_CHUNK = (1 << 64) - 1  # the length of a chunk the writer has not closed yet


class LogFile:
    """The MCAP writer's file: it reaches the disk a whole record at a time, and the first
    write error (ENOSPC, EIO, ...) is kept.

    Whole records: bytes appended at the end are held here until the record they belong to
    is complete, except a chunk's, which stream to the disk while it is open (its length is
    written last, over its header). So a writer killed at any moment leaves a file that ends
    between two records or in its open chunk, never inside any other record: a file that
    ends inside a record was cut short after it was written (ehs_bench.logread tells them
    apart). The first error: the MCAP writer only logs one and fails every later write, so
    the writer process reads it here, reports it once and ends the file itself.
    """

    def __init__(self, path: str, limit: int | None = None) -> None:
        # the loop side created the file (exclusively, empty); a direct Recorder may not have
        self.fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if os.fstat(self.fd).st_size:
            os.close(self.fd)
            raise FileExistsError(errno.EEXIST, "the file exists and is not empty", path)
        self.pos = 0  # where the next write goes, in the file as the MCAP writer sees it
        self.disk = 0  # the bytes on the disk; `pending` follows them
        self.pending = bytearray()
        self.record: int | None = len(_MAGIC)  # where the next appended record starts
        self.chunk: int | None = None  # the open chunk's start, while one is open
        self.limit = limit
        self.error: OSError | None = None

    def write(self, data: bytes | bytearray) -> int:
        if self.error is not None:
            raise self.error
        try:
            n = len(data)
            pos, view = self.pos, memoryview(data)
            if pos < self.disk:  # over what is on the disk: a chunk's header, once closed
                k = min(n, self.disk - pos)
                self._pwrite(view[:k], pos)
                if pos == self.chunk and k >= 9:
                    op, length = struct.unpack_from("<BQ", data, 0)
                    if op == _OP_CHUNK and length != _OPEN_CHUNK:
                        self.record, self.chunk = pos + 9 + length, None
                pos, view = pos + k, view[k:]
            if view:
                at = pos - self.disk
                if at > len(self.pending):
                    self.pending.extend(bytes(at - len(self.pending)))
                self.pending[at : at + len(view)] = view
            self.pos += n
            self._drain()
        except OSError as exc:
            self.error = exc
            # the MCAP writer logs every later message's failure; the loop is told once
            logging.disable(logging.ERROR)
            raise
        return n

    def _drain(self) -> None:
        """Write the pending bytes that are whole records (or the open chunk's) to the disk."""
        buf = self.pending
        while self.chunk is None and self.record is not None:
            at = self.record - self.disk
            if len(buf) - at < 9:
                break
            op, length = struct.unpack_from("<BQ", buf, at)
            if op == _OP_CHUNK and length == _OPEN_CHUNK:
                self.chunk, self.record = self.record, None
            elif len(buf) - at >= 9 + length:
                self.record += 9 + length
                if op == _OP_FOOTER:
                    self.record = None  # the closing magic follows: all of it goes out
            else:
                break
        if self.chunk is not None or self.record is None:
            cut = len(buf)
        else:
            cut = self.record - self.disk
        if cut > 0:
            self._pwrite(memoryview(buf)[:cut], self.disk)
            self.disk += cut
            del buf[:cut]

    def _pwrite(self, view: memoryview, pos: int) -> None:
        while view:
            n = len(view)
            if self.limit is not None and pos + n > self.limit:  # the test hook: a full disk
                n = max(0, self.limit - pos)
                if not n:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            written = os.pwrite(self.fd, view[:n], pos)
            pos += written
            view = view[written:]

    def finish(self) -> None:
        """Write whatever is still pending (the MCAP writer has closed the file)."""
        if self.pending and self.error is None:
            self._pwrite(memoryview(self.pending), self.disk)
            self.disk += len(self.pending)
            self.pending.clear()

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence == os.SEEK_SET:
            self.pos = offset
        elif whence == os.SEEK_CUR:
            self.pos += offset
        else:
            self.pos = self.disk + len(self.pending) + offset
        return self.pos

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass  # only whole records reach the disk (see _drain)

    def reason(self, path: str) -> str:
        exc = self.error
        return f"cannot write {path}: {exc.strerror or exc}" if exc is not None else ""


def _complete_prefix(fd: int) -> int:
    """The length of the file's part that is whole records (an open or cut chunk, or a record
    cut short, ends it), stopping before a data-end record."""
    size = os.fstat(fd).st_size
    pos = len(_MAGIC)
    if os.pread(fd, pos, 0) != _MAGIC:
        return 0
    while pos + 9 <= size:
        op, length = struct.unpack("<BQ", os.pread(fd, 9, pos))
        if op == _OP_DATA_END or (op == _OP_CHUNK and length == _OPEN_CHUNK):
            break
        if pos + 9 + length > size:
            break
        pos += 9 + length
    return pos


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def end_damaged(out: LogFile, reason: str) -> None:
    """After a write error: cut the file back to its last whole record and end it there with
    the error as a `log_error` metadata record, a data-end record and a footer without a
    summary section, so the readers (and `ehs-bench replay`) open what was written. If even
    that does not fit, the file ends at the last whole record (read as an unfinished log)."""
    fd = out.fd
    good = _complete_prefix(fd)
    if good < len(_MAGIC):
        return  # not even the header was written: nothing to keep
    os.ftruncate(fd, good)
    key, value = b"error", reason.encode()
    pairs = struct.pack("<I", len(key)) + key + struct.pack("<I", len(value)) + value
    name = b"log_error"
    meta = struct.pack("<I", len(name)) + name + struct.pack("<I", len(pairs)) + pairs
    tail = (
        _record(_OP_METADATA, meta)
        + _record(_OP_DATA_END, struct.pack("<I", 0))  # 0: no CRC
        + _record(_OP_FOOTER, struct.pack("<QQI", 0, 0, 0))  # no summary section
        + _MAGIC
    )
    try:
        if os.pwrite(fd, tail, good) != len(tail):
            raise OSError(errno.ENOSPC, "short write")
        os.fsync(fd)
    except OSError:
        os.ftruncate(fd, good)
