"""A loopback UDP relay that drops a share of the datagrams both ways (a lossy radio link)."""

from __future__ import annotations

import random
import socket
import threading


class LossyRelay:
    """Listens on `vehicle_side_port` (where the vehicle sends) and forwards to `client_port`;
    answers from the client go back to the vehicle. Each datagram is dropped with `loss`."""

    def __init__(self, vehicle_side_port: int, client_port: int, loss: float, seed: int = 1) -> None:
        self.loss = loss
        self.rng = random.Random(seed)
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", vehicle_side_port))
        self.client_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client_side.bind(("127.0.0.1", 0))
        self.client = ("127.0.0.1", client_port)
        self.vehicle: tuple[str, int] | None = None
        self.forwarded = self.dropped = 0
        self._running = True
        self._threads = [threading.Thread(target=self._pump, args=(self.vehicle_side, True), daemon=True),
                         threading.Thread(target=self._pump, args=(self.client_side, False), daemon=True)]
        for sock in (self.vehicle_side, self.client_side):
            sock.settimeout(0.1)
        for t in self._threads:
            t.start()

    def _pump(self, sock: socket.socket, from_vehicle: bool) -> None:
        while self._running:
            try:
                data, address = sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            if from_vehicle:
                self.vehicle = address
            if self.rng.random() < self.loss:
                self.dropped += 1
                continue
            self.forwarded += 1
            try:
                if from_vehicle:
                    self.client_side.sendto(data, self.client)
                elif self.vehicle is not None:
                    self.vehicle_side.sendto(data, self.vehicle)
            except OSError:
                pass

    def close(self) -> None:
        self._running = False
        for t in self._threads:
            t.join(timeout=2)
        self.vehicle_side.close()
        self.client_side.close()
