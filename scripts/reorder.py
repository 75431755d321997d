#!/usr/bin/env python3
"""Packet reordering for the emulated hosts (scripts/hosts `reorder`).

This machine's kernel has no netem, so `tc ... netem reorder` is out. This
holds each packet the kernel hands to netfilter queue QUEUE (an iptables
rule `-m statistic --probability P -j NFQUEUE --queue-num QUEUE
--queue-bypass` picks them) for HOLD_MS before letting it go, so the
packets sent after it overtake it: P of the traffic arrives out of order.

It speaks the kernel's nfnetlink_queue protocol over a netlink socket
itself (no library: libnetfilter_queue and its Python binding are not on
these machines). Packets are let go in the order they were held; on
SIGTERM or SIGINT every held packet is let go at once. With
`--queue-bypass` on the rule, packets pass untouched while no handler is
bound, so a stopped handler never cuts a link.

    reorder.py QUEUE HOLD_MS      # run inside the host's network namespace, as root

On exit it prints how many packets it held.
"""

import heapq
import errno
import select
import signal
import socket
import struct
import sys
import time

NETLINK_NETFILTER = 12
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 0, 1, 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS = 1, 2
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_META = 1  # the packet's metadata only: its id is all we need
NFQA_PACKET_HDR, NFQA_VERDICT_HDR = 1, 2
NF_ACCEPT = 1
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2


def attribute(kind, payload):
    length = 4 + len(payload)
    return struct.pack("=HH", length, kind) + payload + b"\0" * (-length % 4)


def message(kind, queue, attributes, seq, flags=NLM_F_REQUEST):
    # nfgenmsg: family, version, resource id (the queue, big-endian).
    body = struct.pack("=BB", socket.AF_UNSPEC, 0) + struct.pack(">H", queue)
    body += b"".join(attributes)
    header = struct.pack("=IHHII", 16 + len(body), (NFNL_SUBSYS_QUEUE << 8) | kind, flags, seq, 0)
    return header + body


def packet_ids(data):
    """The ids of the queued packets in one netlink read; raises on an
    error the kernel sent back."""
    ids, off = [], 0
    while off + 16 <= len(data):
        length, kind, _flags, _seq, _pid = struct.unpack_from("=IHHII", data, off)
        if length < 16:
            break
        if kind == NLMSG_ERROR:
            (err,) = struct.unpack_from("=i", data, off + 16)
            if err != 0:
                raise OSError(-err, f"nfnetlink_queue: {errno.errorcode.get(-err, -err)}")
        elif kind == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
            a = off + 20  # past nlmsghdr and nfgenmsg
            while a + 4 <= off + length:
                alen, akind = struct.unpack_from("=HH", data, a)
                if alen < 4:
                    break
                if akind & 0x7FFF == NFQA_PACKET_HDR:
                    ids.append(struct.unpack_from(">I", data, a + 4)[0])
                a += (alen + 3) & ~3
        off += (length + 3) & ~3
    return ids


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    queue, hold = int(sys.argv[1]), float(sys.argv[2]) / 1000.0
    sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind((0, 0))
    seq = 0

    def send(kind, attributes, flags=NLM_F_REQUEST):
        nonlocal seq
        seq += 1
        sock.send(message(kind, queue, attributes, seq, flags))

    bind = struct.pack(">BBH", NFQNL_CFG_CMD_BIND, 0, 0)
    send(NFQNL_MSG_CONFIG, [attribute(NFQA_CFG_CMD, bind)], NLM_F_REQUEST | NLM_F_ACK)
    packet_ids(sock.recv(65536))  # the ack: raises if the queue is taken
    params = struct.pack(">IB", 0, NFQNL_COPY_META)
    send(NFQNL_MSG_CONFIG, [attribute(NFQA_CFG_PARAMS, params)], NLM_F_REQUEST | NLM_F_ACK)
    packet_ids(sock.recv(65536))

    def accept(pid):
        send(NFQNL_MSG_VERDICT, [attribute(NFQA_VERDICT_HDR, struct.pack(">II", NF_ACCEPT, pid))])

    held, overflows, stopping = [], 0, False
    count = 0

    def stop(*_):
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"reorder: queue {queue}, each queued packet held {hold * 1000:.0f} ms", flush=True)
    while not stopping:
        now = time.monotonic()
        while held and held[0][0] <= now:
            accept(heapq.heappop(held)[2])
        timeout = max(0.0, held[0][0] - now) if held else 0.5
        try:
            ready, _, _ = select.select([sock], [], [], timeout)
        except InterruptedError:
            continue
        if not ready:
            continue
        try:
            data = sock.recv(1 << 16)
        except OSError as e:
            if e.errno == errno.ENOBUFS:  # the kernel's queue overflowed
                overflows += 1
                continue
            raise
        at = time.monotonic() + hold
        for pid in packet_ids(data):
            count += 1
            heapq.heappush(held, (at, count, pid))
    while held:
        accept(heapq.heappop(held)[2])
    print(f"reorder: held {count} packets ({overflows} read overflows)", flush=True)


if __name__ == "__main__":
    main()
