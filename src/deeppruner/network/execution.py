"""How a network can be run: its execution options and its profiling hooks, in one place.

:class:`ExecutionOptions` is the one typed, frozen record of the switches that change *how*
:class:`~deeppruner.network.model.DeepPruner` (and the full-range baseline) compute, never
*what* they compute beyond float rounding.  A model holds one as ``model.execution``
(defaults: efficient kernels with the official code's float operations, bit for bit what
the reference fixtures check) and replaces it with
:meth:`Executable.with_execution`; :func:`deeppruner.inference.optimize.optimize_for_inference`
returns a copy with the optimised options set.

Profiling is not an option but a hook: :meth:`Executable.register_stage_hook` registers a
callable ``hook(stage_name) -> context manager`` that wraps each named stage of a forward pass
(``feature_extraction``, ``patch_match_1``, ``confidence_range``, ``patch_match_2``,
``cost_aggregation``, ``refinement``; see :class:`deeppruner.evaluation.bench.StageTimer`).
The returned handle removes the hook (``handle.remove()``, or use it as a ``with`` block).
Without hooks a stage costs nothing.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, ContextManager, Iterator

import torch
from torch.utils.hooks import RemovableHandle

__all__ = ["ExecutionOptions", "Executable", "StageHook"]

StageHook = Callable[[str], ContextManager[Any]]


@dataclass(frozen=True)
class ExecutionOptions:
    """The execution switches of a network (all results equal up to float rounding).

    ``reference_kernels``
        True selects the plain gather implementations of warping / correlation and computes
        PatchMatch scores on the fly (same values, slower, and traceable for ONNX export);
        kept so optimisations can be re-checked and re-timed.
    ``patch_match_threads``
        Intra-op threads for the PatchMatch stages (None: the caller's setting, unchanged).
        Their many small element-wise ops lose more to thread barriers than they gain on a
        busy CPU; ``optimize_for_inference`` sets 1.
    ``factored_volumes``
        True hands the cost-volume networks :class:`~deeppruner.network.costvolume.FactoredVolume`
        inputs instead of dense volumes.  Only valid once their first convolutions can take
        them (:func:`deeppruner.inference.optimize.factor_first_convs` sets it).
    ``matmul_correlation``
        True builds PatchMatch's correlation volume by matrix products (float reordering).
    """

    reference_kernels: bool = False
    patch_match_threads: int | None = None
    factored_volumes: bool = False
    matmul_correlation: bool = False

    def replace(self, **changes: Any) -> "ExecutionOptions":
        """A copy with ``changes`` applied (unknown names raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)


class Executable:
    """Mixin for networks: ``execution`` options, :meth:`with_execution` and stage hooks.

    Call :meth:`_init_execution` in ``__init__`` (after ``nn.Module.__init__``) and wrap each
    stage of ``forward`` in ``with self._stage(name):``.
    """

    execution: ExecutionOptions

    def _init_execution(self) -> None:
        self.execution = ExecutionOptions()
        self._stage_hooks: OrderedDict[int, StageHook] = OrderedDict()

    def with_execution(self, options: ExecutionOptions | None = None, **changes: Any) -> Any:
        """Set ``options`` (default: the current ones) with ``changes`` applied; returns the model.

        Works in place and returns ``self``, like ``nn.Module.train``:
        ``model.with_execution(reference_kernels=True)``.
        """
        options = self.execution if options is None else options
        if not isinstance(options, ExecutionOptions):
            raise TypeError(f"expected ExecutionOptions, got {type(options).__name__}")
        self.execution = options.replace(**changes) if changes else options
        return self

    def register_stage_hook(self, hook: StageHook) -> RemovableHandle:
        """Wrap every stage of a forward pass in ``hook(stage_name)``; returns a removable handle."""
        handle = RemovableHandle(self._stage_hooks)
        self._stage_hooks[handle.id] = hook
        return handle

    def _stage(self, name: str) -> ContextManager[Any]:
        hooks = list(self._stage_hooks.values())
        if not hooks:
            return contextlib.nullcontext()
        if len(hooks) == 1:
            return hooks[0](name)
        return _nested(hooks, name)

    @contextlib.contextmanager
    def _patch_match_threads(self) -> Iterator[None]:
        before = torch.get_num_threads()
        wanted = self.execution.patch_match_threads
        if wanted is not None and wanted != before:
            torch.set_num_threads(wanted)
        try:
            yield
        finally:
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)


@contextlib.contextmanager
def _nested(hooks: list[StageHook], name: str) -> Iterator[None]:
    with contextlib.ExitStack() as stack:
        for hook in hooks:
            stack.enter_context(hook(name))
        yield
