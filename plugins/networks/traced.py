"""A network run through frozen TorchScript traces (``jit=true`` of the network plugins).

:class:`TracedForInference` wraps an inference copy of a network (``folded_for_inference``)
and, from the second call with the same input signature (every input's shape and dtype, and
which are None), runs a ``torch.jit.trace`` of it frozen with ``torch.jit.freeze`` (no Python
between the operators, weights as constants); alone on one thread, interleaved with the eager
network, SPA-MVSNet took 12-15 % less time (``benchmarks/networks.py``: completion + SPA 174
against 231 ms on 2 threads). A signature seen only
once (the windows with fewer sources while a run starts) runs eagerly, so no trace is spent
on it. The plugins trace the signature they expect before the run (``prepare``, the runner's
``PreparingStage`` call, reported as ``metrics.json``'s ``timing_ms["prepare"]``).

A trace records the operators of one call, so it is only the same function as the network
for inputs whose control flow does not depend on their values. The networks here branch on
shapes and settings only (depth hypotheses and ranges are tensors, never Python numbers);
``tests/plugins/networks/test_traced.py`` checks a trace against the network on inputs other
than the ones it was traced with.

torch 2.13 marks ``torch.jit`` deprecated in favour of ``torch.compile`` and ``torch.export``;
a trace needs no compiler and costs about a second per signature, which a 15 s run can afford.

Inputs are tensors, None, or lists / tuples of tensors; the output is a tensor or a
dataclass whose fields are tensors or lists of tensors (``MVSOutput``, ``CompletionOutput``).
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
import warnings

import torch
import torch.nn as nn

log = logging.getLogger(__name__)


def _signature(args: tuple) -> tuple:
    """What a trace is specific to: per input None, (shape, dtype, device), or a list of those."""
    def one(x):
        if x is None:
            return None
        if isinstance(x, torch.Tensor):
            return (tuple(x.shape), x.dtype, x.device.type)
        if isinstance(x, (list, tuple)) and all(isinstance(t, torch.Tensor) for t in x):
            return tuple(one(t) for t in x)
        raise TypeError(f"TracedForInference: inputs must be tensors, None or lists of tensors, not {type(x).__name__}")
    return tuple(one(a) for a in args)


def _flatten(args: tuple) -> tuple[list[torch.Tensor], list]:
    """``args`` -> (their tensors in order, a layout: per input None, "t" or a list length)."""
    tensors, layout = [], []
    for a in args:
        if a is None:
            layout.append(None)
        elif isinstance(a, torch.Tensor):
            tensors.append(a)
            layout.append("t")
        else:
            tensors.extend(a)
            layout.append(len(a))
    return tensors, layout


def _unflatten(tensors, layout) -> list:
    args, i = [], 0
    for kind in layout:
        if kind is None:
            args.append(None)
        elif kind == "t":
            args.append(tensors[i])
            i += 1
        else:
            args.append(list(tensors[i:i + kind]))
            i += kind
    return args


class _FlatCall(nn.Module):
    """``module`` with flat tensor inputs and a flat tuple of output tensors (what a trace takes);
    ``output_layout`` records how to rebuild the output."""

    def __init__(self, module: nn.Module, layout: list) -> None:
        super().__init__()
        self.module, self.layout = module, layout
        self.output_layout = None

    def forward(self, *tensors):
        out = self.module(*_unflatten(tensors, self.layout))
        if isinstance(out, torch.Tensor):
            self.output_layout = None
            return (out,)
        fields, flat = [], []
        for f in dataclasses.fields(out):
            value = getattr(out, f.name)
            if isinstance(value, torch.Tensor):
                fields.append((f.name, "t"))
                flat.append(value)
            else:
                fields.append((f.name, len(value)))
                flat.extend(value)
        self.output_layout = (type(out), fields)
        return tuple(flat)


def _rebuild(flat: tuple, output_layout):
    if output_layout is None:
        return flat[0]
    cls, fields = output_layout
    values, i = {}, 0
    for name, kind in fields:
        if kind == "t":
            values[name] = flat[i]
            i += 1
        else:
            values[name] = list(flat[i:i + kind])
            i += kind
    return cls(**values)


class TracedForInference:
    """Calls ``module`` (eval mode, an inference copy) through frozen traces, one per input
    signature seen at least twice, at most ``max_traces`` (later new signatures run eagerly).
    Thread-safe: concurrent calls share the traces; one thread traces at a time. Call it
    under ``torch.no_grad()`` or ``torch.inference_mode()`` as the module itself."""

    def __init__(self, module: nn.Module, max_traces: int = 4) -> None:
        self.module = module.eval()
        self.max_traces = max_traces
        self._seen: dict[tuple, int] = {}
        self._traces: dict[tuple, tuple] = {}       # signature -> (frozen trace, output layout)
        self._lock = threading.Lock()
        self.eager_calls = 0                        # calls that ran the module itself

    @property
    def traces(self) -> int:
        return len(self._traces)

    def prepare(self, *args) -> None:
        """Trace the signature of ``args`` now (example inputs of the shapes the calls will
        have; their values do not matter), so its first call already runs the trace."""
        key = _signature(args)
        with self._lock:
            if key not in self._traces and len(self._traces) < self.max_traces:
                self._traces[key] = self._trace(args)

    def __call__(self, *args):
        key = _signature(args)
        entry = self._traces.get(key)
        if entry is None:
            with self._lock:
                entry = self._traces.get(key)
                if entry is None:
                    self._seen[key] = self._seen.get(key, 0) + 1
                    if self._seen[key] >= 2 and len(self._traces) < self.max_traces:
                        entry = self._traces[key] = self._trace(args)
                    else:
                        self.eager_calls += 1
        if entry is None:
            return self.module(*args)
        trace, output_layout = entry
        tensors, _ = _flatten(args)
        return _rebuild(trace(*tensors), output_layout)

    def _trace(self, args) -> tuple:
        start = time.perf_counter()
        tensors, layout = _flatten(args)
        flat = _FlatCall(self.module, layout).eval()
        with warnings.catch_warnings():
            # the trace checker and shape-to-int conversions warn (the test compares outputs
            # instead), and torch 2.13 marks torch.jit deprecated (see the module docstring)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            trace = torch.jit.freeze(torch.jit.trace(flat, tuple(tensors), check_trace=False).eval())
        log.debug("traced %s in %.2f s", type(self.module).__name__, time.perf_counter() - start)
        return trace, flat.output_layout
