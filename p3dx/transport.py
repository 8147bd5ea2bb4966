"""Byte pipe to a robot, picked by URL (transport layer, below :mod:`p3dx.client`).

``open_transport(url)`` hands the URL to :func:`serial.serial_for_url`, so the same client
runs on ``/dev/ttyUSB0``, an emulator's pty ``/dev/pts/N``, ``socket://127.0.0.1:8101``
(MobileSim/emulator TCP) and ``rfc2217://host:port`` (a networked serial server). The link is
8N1, raw, without flow control.

pyserial and OS errors are translated here, once, into :class:`~p3dx.errors.TransportError`
naming the port and the OS reason (with a hint for the usual causes), so nothing above this
layer sees a ``serial.SerialException``.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import re
import select
import time
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, Protocol

import serial

from p3dx.errors import TransportError

log = logging.getLogger(__name__)

#: Rates a Pioneer's host port can run at (HOSTBAUD codes 0-4).
SUPPORTED_BAUDS: tuple[int, ...] = (9600, 19200, 38400, 57600, 115200)

_HINTS: Mapping[int, str] = MappingProxyType(
    {
        errno.ENOENT: (
            "no such device; check the cable and the port name (ls /dev/ttyUSB* /dev/ttyACM*)"
        ),
        errno.ENODEV: "no such device; check the cable and the port name",
        errno.ENXIO: "no such device; check the cable and the port name",
        errno.EACCES: (
            "permission denied; add yourself to the dialout group "
            "(sudo usermod -aG dialout $USER, then log in again)"
        ),
        errno.EPERM: "permission denied; add yourself to the dialout group",
        errno.EBUSY: "port busy; another program has it open",
        errno.ECONNREFUSED: "connection refused; is the emulator or robot server running?",
        errno.EHOSTUNREACH: "host unreachable",
        errno.ETIMEDOUT: "connection timed out",
        errno.ENOTTY: "not a serial port",
    }
)


_POLL_IN = select.POLLIN | select.POLLPRI
_CLOSED_TEXT = "link closed by the other end (device disconnected or emulator stopped)"
_TAIL_BYTES = 256  # what reset_input keeps of the bytes it drops (a server's last words)


class Transport(Protocol):
    """What :class:`p3dx.client.ArcosClient` needs from a link (all errors TransportError)."""

    @property
    def url(self) -> str: ...

    @property
    def is_serial(self) -> bool: ...

    @property
    def baud(self) -> int: ...

    def set_baud(self, baud: int) -> None: ...

    def read(self, max_bytes: int, timeout_s: float) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def reset_input(self) -> None: ...

    def close(self) -> None: ...

    @property
    def closed(self) -> bool: ...


def _reason(exc: BaseException) -> tuple[int | None, str]:
    """The errno and a short OS reason hidden inside a pyserial/socket exception chain."""
    seen: BaseException | None = exc
    code: int | None = None
    while seen is not None:
        err = getattr(seen, "errno", None)
        if isinstance(err, int) and code is None:
            code = err
        if (
            isinstance(seen, OSError)
            and not isinstance(seen, serial.SerialException)
            and seen.strerror
        ):
            return seen.errno, seen.strerror
        seen = seen.__cause__ or seen.__context__
    text = str(exc)
    if "returned no data" in text or "socket disconnected" in text:
        return errno.EIO, "link closed by the other end (device disconnected or emulator stopped)"
    m = re.search(r"\((\d+), '([^']*)'\)", text)  # "Could not configure port: (25, '...')"
    if m:
        return int(m.group(1)), m.group(2)
    # "could not open port /dev/x: [Errno 2] No such file or directory: '/dev/x'"
    if "[Errno " in text:
        tail = text.rsplit("[Errno ", 1)[1]
        num, _, rest = tail.partition("]")
        if num.strip().isdigit():
            code = int(num)
            rest = rest.strip().split(": '")[0]
            return code, rest
    return code, text


def _describe(url: str, exc: BaseException, action: str) -> str:
    code, reason = _reason(exc)
    hint = _HINTS.get(code) if code is not None else None
    if hint is None and "exclusively lock" in str(exc):
        hint = "port busy; another program has it open"
    if hint is None and ("refused" in reason.lower()):
        hint = _HINTS[errno.ECONNREFUSED]
    text = f"cannot {action} {url}: {reason}"
    if hint and hint not in reason:
        text += f" ({hint})"
    return text


class SerialTransport:
    """A pyserial port (device, pty, ``socket://``, ``rfc2217://``) with our error types.

    Reads never block longer than asked and return what is waiting (not a fixed count), so a
    SIP is handed on the moment its last byte arrives. Writes time out after
    ``write_timeout_s`` instead of hanging when the far end stops reading.

    Ports with a file descriptor (devices, ptys, sockets) do their I/O on it directly: one
    ``poll`` and one ``read`` per wake-up, one ``write`` per packet group (pyserial would
    select again before each read and after each write). :meth:`wakeup` ends a pending
    :meth:`read` at once (a self-pipe in the same poll), so a reader may wait long.
    """

    def __init__(self, port: Any, url: str, *, is_serial: bool) -> None:
        """Wrap an *open* pyserial port; use :func:`open_transport` rather than this."""
        self._port = port
        self._url = url
        self._is_serial = is_serial
        self._closed = False
        fileno = getattr(port, "fileno", None)
        self._fd: int | None = None
        if fileno is not None:
            try:
                self._fd = int(fileno())
            except Exception:  # rfc2217 and others have no usable descriptor
                self._fd = None
        self._wake_r: int | None = None
        self._wake_w: int | None = None
        self._poll: Any = None
        self.read_calls = 0
        """``read`` calls that took bytes from the kernel (counted before they do)."""
        self.dropped_tail = b""
        """The last bytes :meth:`reset_input` dropped on a TCP link (see there)."""
        wt = getattr(port, "write_timeout", None)
        self._write_timeout_s: float | None = None if wt is None else float(wt)
        if self._fd is not None:
            port.timeout = 0
            os.set_blocking(self._fd, False)  # pyserial's ports are; a socket may not be
            self._wake_r, self._wake_w = os.pipe()
            os.set_blocking(self._wake_r, False)
            os.set_blocking(self._wake_w, False)
            self._poll = select.poll()
            self._poll.register(self._fd, _POLL_IN)
            self._poll.register(self._wake_r, select.POLLIN)

    @property
    def url(self) -> str:
        """The URL this transport was opened with."""
        return self._url

    @property
    def is_serial(self) -> bool:
        """True for a real or pseudo serial line (baud matters), False for TCP."""
        return self._is_serial

    @property
    def baud(self) -> int:
        """The local line rate in bit/s (meaningless but harmless on TCP)."""
        return int(self._port.baudrate)

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran (or the port failed and was closed)."""
        return self._closed

    def in_waiting(self) -> int:
        """Bytes received by the OS but not read yet. Raises TransportError."""
        self._check_open()
        try:
            return int(self._port.in_waiting)
        except (serial.SerialException, OSError, ValueError, TypeError) as exc:
            raise TransportError(_describe(self._url, exc, "query")) from exc

    @property
    def can_wake(self) -> bool:
        """True when :meth:`wakeup` ends a pending :meth:`read` (so a reader may wait long)."""
        return self._wake_w is not None

    def wakeup(self) -> None:
        """Make a :meth:`read` blocked in another thread return ``b""`` now; never raises."""
        w = self._wake_w
        if w is not None:
            with contextlib.suppress(OSError):
                os.write(w, b"!")

    def set_baud(self, baud: int) -> None:
        """Change the local line rate (bit/s). Raises TransportError, ValueError for bad rates."""
        if baud not in SUPPORTED_BAUDS:
            raise ValueError(f"baud {baud} not one of {SUPPORTED_BAUDS}")
        self._check_open()
        try:
            self._port.baudrate = baud
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(_describe(self._url, exc, f"set {baud} baud on")) from exc

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        """Up to ``max_bytes`` already waiting, else wait up to ``timeout_s`` s for some.

        Returns ``b""`` on timeout or after :meth:`wakeup`. Raises TransportError when the
        port is closed or fails (pty master gone, socket closed by the peer, USB adapter
        unplugged). On a serial line a wake-up without data (another process read the
        bytes first) is not an end of file: only a hang-up (POLLHUP, POLLERR) or EIO is.
        """
        poller = self._poll
        if poller is None or self._closed:
            self._check_open()
            return self._read_pyserial(max_bytes, timeout_s)
        fd = self._fd
        try:
            revents = 0
            # (nothing between the caller and the poll: it may just have woken a thread
            # that now waits for the GIL this one gives up in poll)
            for efd, ev in poller.poll(timeout_s * 1000.0 if timeout_s > 0 else 0):
                if efd == fd:
                    revents = ev
                else:  # the wake-up pipe
                    with contextlib.suppress(OSError):
                        os.read(efd, 64)
            if not revents:
                if self._closed:
                    raise TransportError(f"{self._url}: port is closed")
                return b""
            if revents & select.POLLNVAL:
                raise TransportError(f"{self._url}: port is closed")
            self.read_calls += 1  # before the bytes leave the kernel (ArcosClient.switch_baud)
            try:
                data = os.read(fd, max_bytes)  # type: ignore[arg-type]
            except BlockingIOError:
                data = b""
            if data:
                return data
            if revents & (select.POLLHUP | select.POLLERR) or not self._is_serial:
                # a hang-up on a line, or the end of a TCP stream
                raise TransportError(f"cannot read from {self._url}: {_CLOSED_TEXT}")
            return b""  # readable, but another reader took the bytes: not an end of file
        except TransportError:
            raise
        except OSError as exc:
            if exc.errno == errno.EIO and self._is_serial:
                raise TransportError(f"cannot read from {self._url}: {_CLOSED_TEXT}") from exc
            raise TransportError(_describe(self._url, exc, "read from")) from exc
        except (ValueError, TypeError) as exc:
            # the port closed under a poll() in another thread
            raise TransportError(_describe(self._url, exc, "read from")) from exc

    def _read_pyserial(self, max_bytes: int, timeout_s: float) -> bytes:
        """Ports without a descriptor (rfc2217://, loop://): pyserial's timed read."""
        try:
            self._port.timeout = max(0.0, timeout_s)
            waiting = int(self._port.in_waiting)
            data = self._port.read(min(max_bytes, max(1, waiting)))
            if data:
                more = int(self._port.in_waiting)
                if more:
                    self._port.timeout = 0
                    data += self._port.read(min(more, max_bytes - len(data)))
            return bytes(data)
        except (serial.SerialException, OSError, ValueError, TypeError) as exc:
            raise TransportError(_describe(self._url, exc, "read from")) from exc

    def write(self, data: bytes) -> None:
        """Write all of ``data``. Raises TransportError on failure or write timeout."""
        if self._closed:  # _check_open() inlined (a call per command)
            raise TransportError(f"{self._url}: port is closed")
        fd = self._fd
        try:
            if fd is None:
                n = self._port.write(data)
                if n is not None and n != len(data):
                    raise TransportError(f"{self._url}: short write ({n} of {len(data)} bytes)")
                return
            try:  # the usual case first: all of it in one write (no view, no loop)
                n = os.write(fd, data)
            except BlockingIOError:
                n = 0
            if n == len(data):
                return
            view = memoryview(data)[n:]
            deadline: float | None = None
            while view:
                try:
                    n = os.write(fd, view)
                except BlockingIOError:
                    n = 0
                if n:
                    view = view[n:]
                    continue
                # the kernel's buffer is full: wait for room, write_timeout_s in all
                if deadline is None:
                    wt = self._write_timeout_s
                    deadline = math.inf if wt is None else time.monotonic() + wt
                left = deadline - time.monotonic()
                if left <= 0:
                    raise serial.SerialTimeoutException("Write timeout")
                room = select.poll()
                room.register(fd, select.POLLOUT)
                room.poll(None if math.isinf(left) else left * 1000.0)
        except TransportError:
            raise
        except serial.SerialTimeoutException as exc:
            raise TransportError(
                f"cannot write to {self._url}: write timed out (the other end stopped reading)"
            ) from exc
        except (serial.SerialException, OSError, ValueError, TypeError) as exc:
            raise TransportError(_describe(self._url, exc, "write to")) from exc

    def reset_input(self) -> None:
        """Drop bytes already received but not read. Raises TransportError.

        On TCP the last of them are kept in :attr:`dropped_tail`: a server that refuses a
        client says why in a text line before it closes (the p3dx emulator does), and that
        line must not be lost to the flush.
        """
        self._check_open()
        if not self._is_serial and self._fd is not None:
            dropped = bytearray()
            with contextlib.suppress(OSError):
                while select.select([self._fd], [], [], 0)[0]:
                    chunk = os.read(self._fd, 4096)
                    if not chunk:
                        break  # the end of the stream: the next read reports it
                    dropped += chunk
            self.dropped_tail = bytes(dropped[-_TAIL_BYTES:])
            return
        try:
            self._port.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(_describe(self._url, exc, "flush")) from exc

    def close(self) -> None:
        """Close the port; idempotent, never raises."""
        if self._closed:
            return
        self._closed = True
        self.wakeup()  # a reader blocked in read() sees the close at once
        try:
            self._port.close()
        except Exception as exc:  # closing a dead port must not mask the real error
            log.debug("closing %s: %s", self._url, exc)
        for fd in (self._wake_r, self._wake_w):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._wake_r = self._wake_w = None

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError(f"{self._url}: port is closed")

    def __enter__(self) -> SerialTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{self.baud} baud"
        return f"<SerialTransport {self._url} {state}>"


class TimedTransport:
    """Any :class:`Transport`, with a monotonic time stamp on every read, write and rate change.

    pyserial's ``spy://`` idea as a wrapper: line measurements (wire time, latency, baud
    switch timing) need to know *when* bytes moved, which a capture tap alone cannot say.
    ``reads``/``writes`` hold ``(t_s, bytes)`` stamped after the call returned, ``rates``
    ``(t_s, baud)``; they are appended from the client's threads (``list.append`` is atomic)
    and meant to be read once the session is over.
    """

    def __init__(self, inner: Transport, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.inner = inner
        self._clock = clock
        self.reads: list[tuple[float, bytes]] = []
        self.writes: list[tuple[float, bytes]] = []
        self.rates: list[tuple[float, int]] = []

    @property
    def url(self) -> str:
        return self.inner.url

    @property
    def is_serial(self) -> bool:
        return self.inner.is_serial

    @property
    def baud(self) -> int:
        return self.inner.baud

    @property
    def closed(self) -> bool:
        return self.inner.closed

    @property
    def can_wake(self) -> bool:
        return bool(getattr(self.inner, "can_wake", False))

    @property
    def read_calls(self) -> int | None:
        return getattr(self.inner, "read_calls", None)

    def in_waiting(self) -> int:
        return int(self.inner.in_waiting())  # type: ignore[attr-defined]

    def wakeup(self) -> None:
        wake = getattr(self.inner, "wakeup", None)
        if wake is not None:
            wake()

    def set_baud(self, baud: int) -> None:
        self.inner.set_baud(baud)
        self.rates.append((self._clock(), baud))

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        data = self.inner.read(max_bytes, timeout_s)
        if data:
            self.reads.append((self._clock(), data))
        return data

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        self.writes.append((self._clock(), data))

    def reset_input(self) -> None:
        self.inner.reset_input()

    def close(self) -> None:
        self.inner.close()


def is_serial_url(url: str) -> bool:
    """True when ``url`` names a serial line (a device path or ``rfc2217://``), not TCP."""
    if "://" not in url:
        return True
    return url.split("://", 1)[0].lower() == "rfc2217"


def open_transport(
    url: str, *, baud: int = 9600, timeout: float = 0.05, write_timeout: float = 1.0
) -> SerialTransport:
    """Open ``url`` as an 8N1 raw link without flow control.

    Args:
        url: anything :func:`serial.serial_for_url` opens: ``/dev/ttyUSB0``, ``/dev/pts/5``,
            ``socket://127.0.0.1:8101``, ``rfc2217://host:port``.
        baud: line rate in bit/s (one of 9600, 19200, 38400, 57600, 115200).
        timeout: default read wait in s for transports without a selectable descriptor.
        write_timeout: s a write may block before TransportError (a peer that stopped reading).

    Raises:
        TransportError: the port cannot be opened: missing device (at once, no retry),
            permission denied (with the dialout-group hint), busy, refused, bad URL.
        ValueError: ``baud`` is not a Pioneer rate.
    """
    if not isinstance(url, str) or not url.strip():
        raise TransportError("no port given (expected e.g. /dev/ttyUSB0 or socket://host:8101)")
    if baud not in SUPPORTED_BAUDS:
        raise ValueError(f"baud {baud} not one of {SUPPORTED_BAUDS}")
    serial_line = is_serial_url(url)
    try:
        port = serial.serial_for_url(
            url,
            baudrate=baud,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            xonxoff=False,
            rtscts=False,
            dsrdtr=False,
            timeout=timeout,
            write_timeout=write_timeout,
            do_not_open=True,
        )
        if "://" not in url:
            port.exclusive = True  # a second program on the same robot port fails clearly
        if not serial_line:
            # pyserial's socket:// open() discards what the server sent at once; a server's
            # refusal line is in that (SerialTransport.reset_input keeps it, see there)
            port.reset_input_buffer = lambda: None
        port.open()
        if not serial_line:
            del port.reset_input_buffer
    except ValueError as exc:
        raise TransportError(f"cannot open {url}: {exc}") from exc
    except (serial.SerialException, OSError) as exc:
        raise TransportError(_describe(url, exc, "open")) from exc
    log.debug("opened %s at %d baud", url, baud)
    return SerialTransport(port, url, is_serial=serial_line)


__all__ = [
    "SUPPORTED_BAUDS",
    "SerialTransport",
    "TimedTransport",
    "Transport",
    "is_serial_url",
    "open_transport",
]
