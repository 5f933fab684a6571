#!/usr/bin/env python3
"""A stand-in for a Territory node, for proving the proxy's routing without building the server.

Usage: echo-node.py NAME PORTFILE [HOST [PORT]]

It binds HOST (127.0.0.1) on PORT (a free one), writes the port to PORTFILE, and answers every GET with one
line, `node=NAME path=PATH`, so a test can see which node a request reached and which path the
node was given. /health answers 200 like the real node. A request with `Upgrade: websocket` gets a
101 and then an echo of whatever bytes follow, which is enough to see that the proxy tunnels an
upgraded connection (the framing is the client's business, not the proxy's).

Like a node started with --trusted-proxy, it reads a PROXY protocol v2 header first and closes a
connection that does not start with one, so the routing test also proves that the proxy sends
the header on requests and on health checks. Only the fixed part and the length are read; the
addresses are skipped, since the stand-in has no budgets to key.
"""

import base64
import hashlib
import http.server
import os
import sys

WS_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
PROXY_V2_SIGNATURE = b"\r\n\r\n\x00\r\nQUIT\n"


def read_proxy_header(rfile):
    """Consumes a PROXY v2 header; False if the connection does not start with one."""
    fixed = rfile.read(16)
    if len(fixed) < 16 or fixed[:12] != PROXY_V2_SIGNATURE or fixed[12] >> 4 != 2:
        return False
    length = int.from_bytes(fixed[14:16], "big")
    return len(rfile.read(length)) == length


def main():
    name, port_file = sys.argv[1], sys.argv[2]
    host = sys.argv[3] if len(sys.argv) > 3 else "127.0.0.1"
    port = int(sys.argv[4]) if len(sys.argv) > 4 else 0

    class Handler(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def handle(self):
            if read_proxy_header(self.rfile):
                super().handle()

        def do_GET(self):
            if self.headers.get("Upgrade", "").lower() == "websocket":
                self.upgrade()
                return
            body = f"node={name} path={self.path} prefix={self.headers.get('X-Forwarded-Prefix', '')}\n".encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/plain")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def upgrade(self):
            key = self.headers.get("Sec-WebSocket-Key", "")
            accept = base64.b64encode(hashlib.sha1((key + WS_GUID).encode()).digest()).decode()
            self.send_response(101)
            self.send_header("Upgrade", "websocket")
            self.send_header("Connection", "Upgrade")
            self.send_header("Sec-WebSocket-Accept", accept)
            self.end_headers()
            self.wfile.write(f"hello from {name} path={self.path}\n".encode())
            self.wfile.flush()
            while True:
                chunk = self.rfile.read1(4096)
                if not chunk:
                    break
                self.wfile.write(chunk)
                self.wfile.flush()
            self.close_connection = True

        def log_message(self, fmt, *args):
            pass

    class Server(http.server.ThreadingHTTPServer):
        daemon_threads = True

        def handle_error(self, request, client_address):
            # HAProxy ends its health checks with a reset; that is not worth a traceback.
            if not isinstance(sys.exc_info()[1], ConnectionError):
                super().handle_error(request, client_address)

    server = Server((host, port), Handler)
    with open(port_file + ".tmp", "w") as f:
        f.write(str(server.server_address[1]))
    # Renamed into place so a reader never sees a half-written port.
    os.rename(port_file + ".tmp", port_file)
    server.serve_forever()


if __name__ == "__main__":
    main()
