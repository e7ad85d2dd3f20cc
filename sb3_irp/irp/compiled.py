"""The ``torch.compile`` plumbing of the critic targets: compiling with a fallback, and skipping guards.

:class:`~sb3_irp.irp.targets.TargetBuilder` compiles its pieces (prologue, re-planning steps,
epilogue) with :class:`CompiledOrEager` and runs repeated batches under :class:`SeenSignatures`.
Neither changes a number: a compiled piece computes what the eager method computes.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

import torch as th

T = TypeVar("T")

#: inductor options of the compiled pieces. ``cpp_wrapper``: the host code that allocates buffers and calls
#: the kernels is C++ instead of Python. A re-planning step is one fused kernel plus the actor's three
#: GEMMs, but its Python wrapper made ~70 ``reinterpret_tensor`` views per call (``docs/algorithm.md``,
#: "Cost of an update").
COMPILE_OPTIONS: dict = {"cpp_wrapper": True}


class CompiledOrEager:
    """``torch.compile(fn)`` with :data:`COMPILE_OPTIONS`; if compiling fails, once more without the
    options, then ``fn`` itself (each fallback once, with a warning)."""

    def __init__(self, name: str, fn: Callable):
        self.name, self.fn = name, fn
        self.options = dict(COMPILE_OPTIONS) or None
        self.compiled = th.compile(fn, dynamic=False, options=self.options)
        self.failed = False
        self.traced = False

    def __call__(self, *args: Any) -> Any:
        if not self.failed:
            try:
                if not self.traced:
                    with warnings.catch_warnings():
                        # array_api_compat's namespace lookup is lru_cached; dynamo traces through it (harmless)
                        warnings.filterwarnings("ignore", message=".*functools.lru_cache.*")
                        out = self.compiled(*args)
                    self.traced = True
                    return out
                return self.compiled(*args)
            except Exception as e:  # noqa: BLE001 - any backend failure: plain inductor, then eager
                if self.options is not None and not self.traced:
                    warnings.warn(
                        f"torch.compile of the IRP target {self.name!r} with {self.options} failed, compiling without: {e}",
                        stacklevel=2,
                    )
                    self.options = None
                    self.compiled = th.compile(self.fn, dynamic=False)
                    return self(*args)
                self.failed = True
                warnings.warn(f"torch.compile of the IRP target {self.name!r} failed, running eagerly: {e}", stacklevel=2)
        return self.fn(*args)


class SeenSignatures:
    """Runs calls whose signature was seen before under ``skip_guard_eval_unsafe``.

    A batch of targets makes ~31 calls of compiled graphs, each of which evaluates dynamo's guards
    (~3 ms per batch, ~7% of an ``irp_up`` update on a CPU), although after the first call with a given
    signature (batch shape, dtype, grad mode, autocast) and the same network objects the same graphs
    always apply. A new signature runs with full guards first; other network objects forget every
    signature (they are compared by identity, and the last ones are held so that no other object can
    take their place). A piece that fell back to eager is unaffected by the stance.
    """

    def __init__(self) -> None:
        self.seen: set[Hashable] = set()
        self.nets: tuple | None = None

    def __call__(self, nets: tuple, signature: Hashable, fn: Callable[[], T]) -> T:
        if self.nets is None or any(a is not b for a, b in zip(nets, self.nets, strict=True)):
            self.seen.clear()
            self.nets = nets
        if signature in self.seen:
            with th.compiler.set_stance(skip_guard_eval_unsafe=True):
                return fn()
        out = fn()
        self.seen.add(signature)
        return out
