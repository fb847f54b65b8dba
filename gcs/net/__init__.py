"""Sockets and byte transports (UDP, TCP client and server, serial), shared by the GCS's links
and the simulator's vehicles. No MAVLink here: bytes in, bytes out, peers."""
