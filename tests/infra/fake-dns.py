#!/usr/bin/env python3
"""A stand-in for the cluster DNS, for proving the Kubernetes proxy config on loopback.

Usage: fake-dns.py PORTFILE NAME=IP[,IP...] ...

It answers A queries over UDP on 127.0.0.1 (a free port, written to PORTFILE) from the table
given on the command line, NXDOMAIN for any other name, and an empty answer for other types
(such as AAAA), as a cluster DNS does for an IPv4-only Service.
"""

import os
import socket
import struct
import sys


def parse_question(packet):
    """The query name (lower case, no trailing dot), type, and where the question ends."""
    labels, pos = [], 12
    while packet[pos] != 0:
        length = packet[pos]
        labels.append(packet[pos + 1 : pos + 1 + length].decode().lower())
        pos += 1 + length
    qtype, _qclass = struct.unpack("!HH", packet[pos + 1 : pos + 5])
    return ".".join(labels), qtype, pos + 5


def answer(packet, table):
    (ident,) = struct.unpack("!H", packet[:2])
    name, qtype, end = parse_question(packet)
    question = packet[12:end]
    if name not in table:
        flags, records = 0x8183, []  # response, recursion available, NXDOMAIN
    else:
        flags, records = 0x8180, table[name] if qtype == 1 else []
    body = b"".join(
        # A pointer to the name in the question, type A, class IN, TTL 5 s, 4 bytes of address.
        struct.pack("!HHHIH", 0xC00C, 1, 1, 5, 4) + socket.inet_aton(ip)
        for ip in records
    )
    return struct.pack("!HHHHHH", ident, flags, 1, len(records), 0, 0) + question + body


def main():
    port_file = sys.argv[1]
    table = {}
    for entry in sys.argv[2:]:
        name, ips = entry.split("=", 1)
        table[name.lower().rstrip(".")] = ips.split(",")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    with open(port_file + ".tmp", "w") as f:
        f.write(str(sock.getsockname()[1]))
    os.rename(port_file + ".tmp", port_file)
    while True:
        packet, peer = sock.recvfrom(4096)
        try:
            sock.sendto(answer(packet, table), peer)
        except (IndexError, struct.error, UnicodeDecodeError):
            pass  # Not a query we understand: a real server would say FORMERR; silence will do.


if __name__ == "__main__":
    main()
