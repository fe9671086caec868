"""Stage timing on one device: CUDA events on a GPU, synchronize + perf_counter on the CPU."""
from __future__ import annotations

import contextlib
import time
from collections import defaultdict

import warp as wp


class StageTimer:
    """Accumulates the time of named stages; `ms()` synchronises once and returns {stage: ms}."""

    def __init__(self, device, enabled: bool = True):
        self.device = wp.get_device(device)
        self.enabled = enabled
        self.cuda = self.device.is_cuda
        self._events: list[tuple[str, object, object]] = []
        # The device's own stream, not the current device's: the photon mapper times several
        # devices from several threads.
        self._stream = wp.get_stream(self.device) if self.cuda else None
        self._cpu: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def stage(self, name: str):
        if not self.enabled:
            yield
            return
        if self.cuda:
            a = wp.Event(self.device, enable_timing=True)
            b = wp.Event(self.device, enable_timing=True)
            self._stream.record_event(a)
            yield
            self._stream.record_event(b)
            self._events.append((name, a, b))
        else:
            t0 = time.perf_counter()
            yield
            wp.synchronize_device(self.device)
            self._cpu[name] += (time.perf_counter() - t0) * 1e3

    def reset(self):
        self._events.clear()
        self._cpu.clear()

    def ms(self) -> dict[str, float]:
        out = dict(self._cpu)
        if self._events:
            wp.synchronize_device(self.device)
            for name, a, b in self._events:
                out[name] = out.get(name, 0.0) + wp.get_event_elapsed_time(a, b)
        return out
