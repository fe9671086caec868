"""Recorded kernel launches for hot loops (the photon pass: trace, index, gather and bounce per
generation, about seventy launches a pass).

wp.launch packs every argument into its C form at every call (measured on the CPU: 20 us a
launch of six arguments, against 3.6 us for a recorded wp.Launch). A Launcher keeps one recorded
launch per kernel and per set of array and struct arguments (their identities; the Launcher
holds them, so an identity is never reused while it is cached), and re-packs only the plain
values (ints, floats) that changed since that launch and the launch dimension. A struct argument
is the struct's own C object, so a field assigned later is seen by the next launch as by wp.launch.
"""
from __future__ import annotations

from collections import OrderedDict

import warp as wp

CACHED = 64  # recorded launches kept per Launcher (call sites that slice arrays anew each call churn)


def _is_value(v) -> bool:
    return isinstance(v, (int, float))


class Launcher:
    """launch(kernel, dim, inputs): what wp.launch(kernel, dim, inputs=inputs, device=device)
    does, through a recorded launch."""

    def __init__(self, device):
        self.device = device
        self._cmds: OrderedDict = OrderedDict()

    def __call__(self, kernel, dim: int, inputs: list):
        if dim <= 0:
            return
        key = (kernel, *(id(v) for v in inputs if not _is_value(v)))
        rec = self._cmds.get(key)
        if rec is None:
            cmd = wp.launch(kernel, dim, inputs=inputs, device=self.device, record_cmd=True)
            rec = self._cmds[key] = [cmd, list(inputs), dim]
            if len(self._cmds) > CACHED:
                self._cmds.popitem(last=False)
        else:
            self._cmds.move_to_end(key)
            cmd, last, last_dim = rec
            for i, v in enumerate(inputs):
                if _is_value(v) and (type(v) is not type(last[i]) or v != last[i]):
                    cmd.set_param_at_index(i, v)
                    last[i] = v
            if dim != last_dim:
                cmd.set_dim(dim)
                rec[2] = dim
        rec[0].launch()
