"""A MAVLink 2 endpoint on one non-blocking UDP socket (pymavlink `common` dialect).

Every datagram is parsed on its own: UDP keeps datagram boundaries and a MAVLink sender puts whole
frames in each, so a truncated or corrupt datagram can never swallow the start of the next one (a
stream parser that carries bytes over would). Whatever is not a whole, CRC-valid frame of a known
message is counted in `stats` and dropped; network input never raises and never blocks beyond the
timeout the caller gives.
"""
from __future__ import annotations

import select
import socket
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mavlink

from taipan_link.schema import INCOMPAT_FLAG_SIGNED, MAGIC_V1, MAGIC_V2, FrameError, frame_length

MAX_DATAGRAM = 65535
MAX_DATAGRAMS_PER_POLL = 1024   # bounds one poll() under a flood; the rest waits in the socket buffer


class LinkError(OSError):
    """The link cannot be set up (bad address, port in use)."""


@dataclass
class LinkStats:
    """Counters; `rx_*` errors are datagrams or frames dropped, never raised."""
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bytes: int = 0
    rx_malformed: int = 0      # no MAVLink start marker where a frame should begin, bad header flags
    rx_truncated: int = 0      # a frame cut short by the end of its datagram
    rx_bad_crc: int = 0        # whole frame, checksum wrong (or undecodable payload)
    rx_unknown_id: int = 0     # whole frame of a message id the common dialect does not define
    rx_errors: int = 0         # socket errors on receive
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0         # socket errors on send (buffer full, network unreachable)
    tx_no_remote: int = 0      # send() before anyone talked to a link without a fixed remote
    rx_foreign: int = 0        # datagrams from an address other than the link's peer, dropped unread

    @property
    def bad_datagrams(self) -> int:
        """Everything received and dropped as not a whole, valid frame of a known message."""
        return self.rx_malformed + self.rx_truncated + self.rx_bad_crc + self.rx_unknown_id

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _check_address(what: str, address) -> tuple[str, int]:
    try:
        host, port = address
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be (host, port), not {address!r}") from None
    if not isinstance(host, str) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"{what} must be (host: str, port: 0..65535), not {address!r}")
    return host, port


class MavlinkUdpLink:
    """`send(msg)`, `poll(timeout_s) -> [msg]`, `close()`; every frame sent or received goes to the
    recorder (if any) with direction, this link's name and the frame's own sysid/compid/seq.

    `bind=(host, 0)` takes an ephemeral port (see `port`). With `remote=None` the link answers whoever
    last sent it a valid message, as a vehicle's GCS port does; `reply_to_sender=True` does the same
    with a default remote to start from (the autopilot's GCS link: 127.0.0.1:14550 until a GCS talks).
    `peer=(host, port)` ties the link to one address: datagrams from any other are counted
    (`stats.rx_foreign`) and dropped unread, so they are neither decoded nor recorded (the sim link,
    whose two ends know each other's ports). `lock_peer()` ties it to whoever it answers now.
    """

    def __init__(self, name: str, bind: tuple[str, int] | None = None, remote: tuple[str, int] | None = None,
                 source_system: int = 1, source_component: int = 1, recorder=None,
                 reply_to_sender: bool | None = None, peer: tuple[str, int] | None = None):
        if not isinstance(name, str) or not name or "/" in name or " " in name:
            raise ValueError(f"link name {name!r} must be non-empty, without '/' or spaces (it names topics)")
        for what, value in (("source_system", source_system), ("source_component", source_component)):
            if not isinstance(value, int) or not 0 <= value <= 255:
                raise ValueError(f"{what} must be 0..255, not {value!r}")
        if bind is None and remote is None:
            raise ValueError("a link needs a local address to bind, a remote to send to, or both")
        self.name = name
        self.remote = None if remote is None else _check_address("remote", remote)
        self.reply_to_sender = remote is None if reply_to_sender is None else bool(reply_to_sender)
        self.peer = None if peer is None else _check_address("peer", peer)
        self.recorder = recorder
        self.stats = LinkStats()
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        if bind is None:
            # Bind now, on the interface that reaches the remote, so `port` is known before any send.
            loopback = self.remote[0] in ("localhost", "::1") or self.remote[0].startswith("127.")
            bind = ("127.0.0.1" if loopback else "0.0.0.0", 0)
        bind = _check_address("bind", bind)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            self._sock.bind(bind)
        except OSError as exc:
            self._sock.close()
            raise LinkError(exc.errno, f"link {name}: cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror}") from exc

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    @property
    def port(self) -> int:
        return self._sock.getsockname()[1]

    def send(self, msg: mavlink.MAVLink_message) -> bool:
        """Encode and send one message; False (counted) if there is nowhere to send it or the socket
        refused it. A message that cannot be encoded (a field out of range) is the caller's bug:
        ValueError, and nothing is sent or counted."""
        remote = self.remote
        if remote is None:
            self.stats.tx_no_remote += 1
            return False
        mav = self.mav
        try:
            frame = msg.pack(mav)
        except Exception as exc:   # struct.error, TypeError, IndexError from the field values
            raise ValueError(f"cannot encode {msg.get_type()} on link {self.name}: {exc}") from exc
        try:
            self._sock.sendto(frame, remote)
        except OSError:
            self.stats.tx_errors += 1
            return False
        mav.seq = (mav.seq + 1) % 256
        stats = self.stats
        stats.tx_messages += 1
        stats.tx_bytes += len(frame)
        if self.recorder is not None:
            self.recorder.record("out", self.name, frame)
        return True

    def poll(self, timeout_s: float = 0.0) -> list[mavlink.MAVLink_message]:
        """Every valid message waiting now; if none, wait up to `timeout_s` for the first datagram."""
        messages: list[mavlink.MAVLink_message] = []
        sock = self._sock
        waited = timeout_s <= 0
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, sender = sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                if messages or waited:
                    break
                waited = True
                if not select.select((sock,), (), (), timeout_s)[0]:
                    break
                continue
            except OSError:
                self.stats.rx_errors += 1
                break
            if self.peer is not None and sender != self.peer:
                self.stats.rx_foreign += 1
                continue
            if self._parse_datagram(data, messages) and self.reply_to_sender:
                self.remote = sender
        return messages

    def lock_peer(self) -> None:
        """From now on hear only the address this link answers (the first that talked to it), and
        answer it whoever else talks."""
        if self.remote is not None:
            self.peer = self.remote
            self.reply_to_sender = False

    def _parse_datagram(self, data: bytes, out: list) -> bool:
        """Append the datagram's valid messages to `out`; True if there was at least one."""
        stats = self.stats
        stats.rx_datagrams += 1
        stats.rx_bytes += len(data)
        decode = self.mav.decode
        found = False
        start, end = 0, len(data)
        while start < end:
            try:
                length = frame_length(data, start)
            except FrameError:
                # Too short for a header counts as truncated only if it starts like a frame.
                if data[start] in (MAGIC_V1, MAGIC_V2):
                    stats.rx_truncated += 1
                else:
                    stats.rx_malformed += 1
                return found   # no way to find the next frame boundary in this datagram
            if start + length > end:
                stats.rx_truncated += 1
                return found
            if data[start] == MAGIC_V2 and data[start + 2] & ~INCOMPAT_FLAG_SIGNED:
                stats.rx_malformed += 1   # unknown incompat flags: MAVLink 2 says drop the frame
                start += length
                continue
            try:
                msg = decode(bytearray(data[start:start + length]))
            except Exception:   # MAVError mostly; any decode failure of network input is a bad frame
                stats.rx_bad_crc += 1
                start += length
                continue
            start += length
            if isinstance(msg, mavlink.MAVLink_unknown):
                stats.rx_unknown_id += 1
                continue
            out.append(msg)
            found = True
            stats.rx_messages += 1
            if self.recorder is not None:
                self.recorder.record("in", self.name, msg._msgbuf)
        return found

    def close(self) -> None:
        """Close the socket (the recorder belongs to the process and is closed by it)."""
        self._sock.close()

    def __enter__(self) -> MavlinkUdpLink:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
