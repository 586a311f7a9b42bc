"""A MAVLink 2 endpoint on one non-blocking UDP socket (pymavlink `common` dialect).

Every datagram is parsed on its own: UDP keeps datagram boundaries and a MAVLink sender puts whole
frames in each, so a truncated or corrupt datagram can never swallow the start of the next one (a
stream parser that carries bytes over would). Whatever is not a whole, CRC-valid frame of a known
message is counted in `stats` and dropped; network input never raises and never blocks beyond the
timeout the caller gives.

MAVLink 2 signing (https://mavlink.io/en/guide/message_signing.html) is pymavlink's own: with a
`signing_key` every frame sent is signed and every frame received must carry a valid signature with a
fresh timestamp, except the message ids in `allow_unsigned` (pymavlink's allow_unsigned_callback, as
ArduPilot accepts a few unsigned ids). Refused frames are counted (unsigned, bad signature, replayed)
and dropped before anyone sees them, so they are never recorded either.
"""
from __future__ import annotations

import select
import socket
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from taipan_link.endpoint.pack import checksum, pack_frame
from taipan_link.endpoint.rx_budget import RxBudget, count_frames
from taipan_link.endpoint.signed_frames import decode_signed
# LinkStats and the signing key's helpers importable from here as they always were.
from taipan_link.endpoint.link_stats import LinkStats
from taipan_link.endpoint.signing_state import SIGNING_KEY_LEN, load_signing_key, signing_timestamp  # noqa: F401
from taipan_link.recording.schema import (HEADER_LEN_V1, HEADER_LEN_V2, INCOMPAT_FLAG_SIGNED, MAGIC_V1,
                                          MAGIC_V2, FrameError, decode_frame, frame_length)

if TYPE_CHECKING:
    from taipan_link.endpoint.peer_watch import PeerWatch

# Set on every message a link decodes from a datagram: its fields were unpacked from their C types, so
# each fits its type by construction (a receiver that checks that of messages built in-process or forged
# by a caller, autopilot.protocol.field_types, may skip these).
FROM_DATAGRAM = "_from_datagram"
MAX_DATAGRAM = 65535
# What send_all puts in one datagram at most: an Ethernet MTU (1500) less the IPv4 and UDP headers, so
# that a real network never fragments it.
MAX_SEND_BYTES = 1472
MAX_DATAGRAMS_PER_POLL = 1024   # bounds one poll() under a flood; the rest waits in the socket buffer


class _Unknown:
    """A whole frame of an id the common dialect does not define (counted, as pymavlink's MAVLink_unknown)."""


def _decode_checked(frame: bytes):
    """pymavlink's `MAVLink.decode` of one whole unsigned-link frame, message for message (header, buffer,
    fields: `taipan_link.recording.schema.decode_frame`, tests/test_link.py), with the CRC checked as
    pymavlink checks it (over the frame after the magic byte, and the type's CRC_EXTRA) but without its
    generic per-field work. FrameError (or struct.error) if the frame does not decode; `_Unknown` for an id
    outside the dialect. A signature a sender appended is neither checked nor refused, as by pymavlink
    without a key."""
    v2 = frame[0] == MAGIC_V2
    cls = mavlink.mavlink_map.get(frame[7] | frame[8] << 8 | frame[9] << 16 if v2 else frame[5])
    if cls is None:
        return _Unknown
    crc_at = (HEADER_LEN_V2 if v2 else HEADER_LEN_V1) + frame[1]
    if checksum(frame[1:crc_at], bytes((cls.crc_extra,))) != frame[crc_at] | frame[crc_at + 1] << 8:
        raise FrameError("bad CRC")
    return decode_frame(frame)


class LinkError(OSError):
    """The link cannot be set up (bad address, port in use)."""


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
    `poll_from` also gives each message's sender and whether it
    was signed, for a caller that chooses its remote itself (the autopilot's GCS link: the owner GCS).
    Frames whose message id is in `skip_ids` are dropped before decoding (counted in `stats.rx_skipped`,
    never checked, signed or recorded): for a receiver that wants a stream sent but not read.
    """

    def __init__(self, name: str, bind: tuple[str, int] | None = None, remote: tuple[str, int] | None = None,
                 source_system: int = 1, source_component: int = 1, recorder=None,
                 reply_to_sender: bool | None = None, peer: tuple[str, int] | None = None,
                 signing_key: bytes | None = None, allow_unsigned: frozenset[int] = frozenset()):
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
        self.skip_ids: frozenset[int] = frozenset()
        # a taipan_link.endpoint.rx_budget.RxBudget: frames and bytes decoded per period
        self.rx_budget: RxBudget | None = None
        self._peer_watch: PeerWatch | None = None   # `watch_peer`
        self.peer_gone = False    # the peer's process has exited: nothing more is read from its port
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.signing = signing_key is not None
        if self.signing:
            if not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != SIGNING_KEY_LEN:
                raise ValueError(f"signing key must be {SIGNING_KEY_LEN} bytes")
            allowed = frozenset(allow_unsigned)
            signing = self.mav.signing
            signing.secret_key = bytes(signing_key)
            signing.sign_outgoing = True
            signing.timestamp = signing_timestamp()
            signing.allow_unsigned_callback = lambda mav, msg_id: msg_id in allowed
        if bind is None and self.remote is not None:     # (one of the two is given: checked above)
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

    def send(self, msg: mavlink.MAVLink_message, to: tuple[str, int] | None = None) -> bool:
        """Encode and send one message to `to` (default: the remote); False (counted) if there is nowhere
        to send it or the socket refused it. A message that cannot be encoded (a field out of range) is
        the caller's bug: ValueError, and nothing is sent or counted."""
        remote = self.remote if to is None else to
        if remote is None:
            self.stats.tx_no_remote += 1
            return False
        mav = self.mav
        try:
            if self.signing:  # timestamps follow the wall clock (pymavlink adds one per frame between)
                mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())
                frame = msg.pack(mav)
            else:
                frame = pack_frame(msg, mav.seq, mav.srcSystem, mav.srcComponent)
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

    def send_all(self, messages: list, to: tuple[str, int] | None = None, copies=()) -> bool:
        """`send` for each message in turn, in as few datagrams as hold them (MAX_SEND_BYTES each): one
        system call, and one wake-up of the receiver, for what a step sends (MAVLink over UDP allows
        several whole frames in a datagram; receivers parse them in order). Numbered, counted and
        recorded as `send` does; a message that cannot be encoded is a ValueError and nothing is sent.
        False if a datagram could not be sent (it and those after it are not sent, counted as errors).
        `copies`: more addresses that get the same datagrams (telemetry to several ground stations),
        encoded, numbered and recorded once; a copy the socket refuses counts in `tx_copy_errors`."""
        remote = self.remote if to is None else to
        if remote is None:
            if not copies:
                self.stats.tx_no_remote += len(messages)
                return False
            remote, copies = copies[0], copies[1:]
        return self._send_frames(self.encode_ahead(messages), remote, copies)

    def _send_frames(self, frames: list[bytes], remote, copies=()) -> bool:
        mav, stats = self.mav, self.stats
        start = 0
        while start < len(frames):
            end, size = start + 1, len(frames[start])
            while end < len(frames) and size + len(frames[end]) <= MAX_SEND_BYTES:
                size += len(frames[end])
                end += 1
            datagram = b"".join(frames[start:end]) if end - start > 1 else frames[start]
            try:
                self._sock.sendto(datagram, remote)
            except OSError:
                stats.tx_errors += len(frames) - start
                return False
            for copy in copies:
                try:
                    self._sock.sendto(datagram, copy)
                except OSError:
                    stats.tx_copy_errors += 1
            mav.seq = (mav.seq + end - start) % 256
            stats.tx_messages += end - start
            stats.tx_bytes += size
            if self.recorder is not None:
                self.recorder.record_many("out", self.name, frames[start:end])
            start = end
        return True

    def encode_ahead(self, messages: list) -> list[bytes]:
        """The frames `send_all(messages)` would send now, numbered from the next sequence number, without
        sending them: a caller that sends nothing else meanwhile can hand them to `send_encoded` later
        (a lockstep simulator encodes its next frame while it waits for the answer). ValueError as
        `send_all`'s."""
        mav = self.mav
        base = mav.seq
        try:
            return [self._encode(msg, (base + i) % 256) for i, msg in enumerate(messages)]
        finally:
            mav.seq = base

    def send_encoded(self, messages: list, frames: list[bytes]) -> bool:
        """`send_all(messages)` with the frames `encode_ahead(messages)` gave, if they still carry the next
        sequence numbers and no signature (whose timestamp is the sending time's); else encoded again."""
        if (self.signing or self.remote is None or not frames
                or frames[0][4 if frames[0][0] == MAGIC_V2 else 2] != self.mav.seq):
            return self.send_all(messages)   # which also counts a send with nowhere to go
        return self._send_frames(frames, self.remote)

    def _encode(self, msg, seq: int) -> bytes:
        mav = self.mav
        try:
            if self.signing:  # pymavlink numbers the frame from mav.seq
                mav.seq = seq
                mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())
                return msg.pack(mav)
            return pack_frame(msg, seq, mav.srcSystem, mav.srcComponent)
        except Exception as exc:   # struct.error, TypeError, IndexError from the field values
            raise ValueError(f"cannot encode {msg.get_type()} on link {self.name}: {exc}") from exc

    def poll(self, timeout_s: float = 0.0) -> list[mavlink.MAVLink_message]:
        """Every valid message waiting now; if none, wait up to `timeout_s` for the first datagram."""
        return [m for m, _, _ in self.poll_from(timeout_s)]

    def poll_from(self, timeout_s: float = 0.0, limit: int = MAX_DATAGRAMS_PER_POLL
                  ) -> list[tuple[mavlink.MAVLink_message, tuple, bool]]:
        """Like `poll`, as (message, sender address, signed with our key) triples; at most `limit`
        datagrams read (the rest wait in the socket buffer)."""
        messages: list = []
        sock = self._sock
        waited = timeout_s <= 0
        for _ in range(min(limit, MAX_DATAGRAMS_PER_POLL)):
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
            if self.peer is not None and (sender != self.peer or self.peer_gone):
                self.stats.rx_foreign += 1
                continue
            if (watch := self._peer_watch) is not None and not self._peer_still_there(watch):
                self.stats.rx_foreign += 1
                continue
            first = len(messages)
            if self._parse_datagram(data, messages, sender):
                if self.reply_to_sender:
                    self.remote = sender
                messages[first:] = [(m, sender, signed) for m, signed in messages[first:]]
        return messages

    def fileno(self) -> int:
        """The socket's descriptor, so a caller can wait on several links at once (`select`)."""
        return self._sock.fileno()

    def watch_peer(self, on_gone=None) -> None:
        """From the peer's next datagram on, know which process holds its port
        (taipan_link.endpoint.peer_watch), and once that process has exited read nothing more from the port
        (counted `rx_foreign`): any process could bind it then. `on_gone(watch)` is called once, when that is
        found."""
        from taipan_link.endpoint.peer_watch import PeerWatch
        if self.peer is not None:
            self._peer_watch, self._on_peer_gone = PeerWatch(*self.peer), on_gone

    def _peer_still_there(self, watch: PeerWatch) -> bool:
        if not watch.started:
            watch.start()   # the peer has just talked: the process holding its port is the peer
            return True
        if watch.alive():
            return True
        self.peer_gone = True
        if self._on_peer_gone is not None:
            self._on_peer_gone(watch)
        return False

    def lock_peer(self) -> None:
        """From now on hear only the address this link answers (the first that talked to it), and
        answer it whoever else talks."""
        if self.remote is not None:
            self.peer = self.remote
            self.reply_to_sender = False

    def _parse_datagram(self, data: bytes, out: list, sender=None) -> bool:
        """Append the datagram's valid messages to `out`; True if there was at least one."""
        stats, budget = self.stats, self.rx_budget
        stats.rx_datagrams += 1
        stats.rx_bytes += len(data)
        skip = self.skip_ids
        found = False
        received = []   # the frames to record, handed to the recorder together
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
                break   # no way to find the next frame boundary in this datagram
            if start + length > end:
                stats.rx_truncated += 1
                break
            if budget is not None and not budget.admit(sender, length):
                dropped = count_frames(data, start)
                stats.rx_over_budget += dropped
                budget.dropped(sender, dropped, end - start)
                break
            if data[start] == MAGIC_V2 and data[start + 2] & ~INCOMPAT_FLAG_SIGNED:
                stats.rx_malformed += 1   # unknown incompat flags: MAVLink 2 says drop the frame
                start += length
                continue
            if skip and (data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
                         if data[start] == MAGIC_V2 else data[start + 5]) in skip:
                stats.rx_skipped += 1
                start += length
                continue
            if self.signing:
                msg, signed = decode_signed(self.mav, stats, bytearray(data[start:start + length]))
            else:
                try:
                    msg, signed = _decode_checked(data[start:start + length]), False
                except Exception:   # FrameError, struct.error: any decode failure of network input is a bad frame
                    msg = None
                    stats.rx_bad_crc += 1
            start += length
            if msg is None:
                continue
            if msg is _Unknown or isinstance(msg, mavlink.MAVLink_unknown):
                stats.rx_unknown_id += 1
                continue
            msg.__dict__[FROM_DATAGRAM] = True
            out.append((msg, signed))
            found = True
            stats.rx_messages += 1
            received.append(msg._msgbuf)
        if received and self.recorder is not None:
            self.recorder.record_many("in", self.name, received)
        return found

    def close(self) -> None:
        """Close the socket (the recorder belongs to the process and is closed by it)."""
        self._sock.close()
        if self._peer_watch is not None:
            self._peer_watch.close()

    def __enter__(self) -> MavlinkUdpLink:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
