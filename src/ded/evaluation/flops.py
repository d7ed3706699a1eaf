"""FLOPs of one inference forward pass, per module: the FLOP column of the paper's table II.

Works on any ``TrajectoryModel`` (indeed any ``nn.Module``): it walks the module tree and counts the
operators that run, so nothing is special-cased per model.

Convention: FLOPs = 2 x multiply-accumulates of the matrix products (mm, addmm, bmm, baddbmm,
convolutions, attention, matrix-vector and dot products), as ``torch.utils.flop_counter`` counts
them; bias additions, activations, normalisations, softmax and other element-wise work are not
counted, for every model alike. One forward pass in inference mode (``model.eval()``,
``torch.no_grad()``), so diffusion models are charged for every one of their ``S`` steps over all
``M`` samples: the whole sampling loop runs under the counter.

What ``FlopCounterMode`` misses on CPU (torch 2.13, checked in tests/test_complexity.py) and how it
is made up for:

* ``nn.LSTM`` runs as one ``aten::lstm`` kernel that has no formula and does not decompose: the
  counter reports 0. Every call of an ``nn.RNNBase`` / ``nn.RNNCellBase`` module is counted
  analytically by a forward hook, ``2 x tokens x gates x hidden x (input + hidden)`` per layer and
  direction (the matrix products only, as above) and added to that module's count, but only when
  the counter saw nothing inside that call (``nn.GRU``, ``nn.RNN`` and the cells do decompose into
  counted ``mm`` on CPU, so they are not counted twice).
* ``nn.MultiheadAttention`` and ``nn.TransformerEncoderLayer`` in eval mode take the fused "fast
  path" (``aten::_native_multi_head_attention``, ``aten::_transformer_encoder_layer_fwd``): 0. The
  fast path is switched off (``torch.backends.mha.set_fastpath_enabled(False)``) while counting and
  restored afterwards; it computes the same products, so the count holds for it. (DED's and
  MID-style's Transformers no longer call these modules: ``ded.models.transformer.attention`` runs
  as ``baddbmm`` and ``bmm``, counted directly.)
* Scaled dot-product attention on CPU runs ``aten::_scaled_dot_product_flash_attention_for_cpu``,
  which has no formula either (0 even with the fast path off): a formula is added, the same as
  the counter's own for the CUDA kernels (``Q K^T`` and ``A V``, the full L x S score matrix,
  masked or not); it equals the count of the math attention path.
* ``aten::mv``, ``aten::addmv``, ``aten::dot`` and ``aten::vdot`` get formulas too.

Operators that do arithmetic beyond element-wise work and still have no formula (e.g. the 2 x 2
Cholesky factorisations and triangular solves of DED's kernel density) are listed with their call
counts in ``FlopReport.uncounted_ops``, so that nothing is dropped silently.
"""

from __future__ import annotations

import contextlib
import math
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field

import torch
from torch import nn
from torch.nn.utils.rnn import PackedSequence
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode, flop_registry, sdpa_flop_count

FLOP_CONVENTION = (
    "FLOPs = 2 x multiply-accumulates of matrix products (linear, matmul, conv, attention, RNN gates), "
    "as torch.utils.flop_counter counts them; element-wise work (bias, activations, norms, softmax) "
    "not counted; one inference forward pass including every diffusion sampling step"
)
ROOT = ""  # the fully qualified name of the model itself
_aten = torch.ops.aten
# operator names that do more than element-wise work: any of them without a formula is reported
_HEAVY_OP_WORDS = ("mm", "mv", "dot", "matmul", "conv", "lstm", "gru", "rnn", "attention", "linear", "einsum",
                   "linalg", "cholesky", "solve", "transformer", "multi_head", "fft", "tensordot")
_RNN_GATES = {"LSTM": 4, "GRU": 3, "RNN_TANH": 1, "RNN_RELU": 1}


# ----------------------------------------------------------------------------- the report
@dataclass
class FlopReport:
    """FLOPs of one forward pass, in total and per module (fully qualified names, ``""`` the model).

    ``inclusive[name]`` is a module's whole subtree (what ran inside it and its children, whether
    or not the module's own ``forward`` was called: DED's ``diffusion`` is reached only through its
    ``denoiser``); ``exclusive[name]`` what ran while it was the innermost module running (the
    model's own entry holds the work outside every submodule, e.g. DED's kernel density).
    """

    total: int
    inclusive: dict[str, int]
    exclusive: dict[str, int]
    analytic: dict[str, int]  # per module, the analytic RNN FLOPs included above
    counter_total: int  # FlopCounterMode's own total (extra formulas included, analytic RNNs not)
    by_operator: dict[str, int]  # operator -> FLOPs ("analytic:LSTM" for the hooks' counts)
    uncounted_ops: dict[str, int]  # operators with arithmetic but no formula -> calls
    called: list[str]  # modules whose forward ran
    top_level: list[str] = field(default_factory=list)  # the model's direct children that hold parameters

    @property
    def gflops(self) -> float:
        return self.total / 1e9

    def submodules(self, depth: int = 1) -> dict[str, int]:
        """Inclusive FLOPs of the modules that hold parameters up to ``depth`` levels below the model
        (1: its children), plus ``"(outside submodules)"`` for the model's own work. Parameter-free
        modules (a standardiser's buffers, activations) compute no matrix products and are not listed."""
        out = {name: flops for name, flops in self.inclusive.items()
               if name and name.count(".") < depth and name in self._with_parameters}
        out["(outside submodules)"] = self.exclusive.get(ROOT, 0)
        return out

    def used(self, name: str) -> bool:
        """Whether ``name`` or any module below it ran."""
        return any(c == name or c.startswith(name + ".") for c in self.called)

    def zero_flop_modules(self, depth: int = 1) -> list[str]:
        """Modules (up to ``depth``) that ran and hold parameters but were charged 0 FLOPs."""
        return [name for name, flops in self.submodules(depth).items()
                if name in self.inclusive and flops == 0 and self.used(name) and name in self._with_parameters]

    _with_parameters: set[str] = field(default_factory=set, repr=False)

    def to_dict(self, depth: int = 1) -> dict:
        return {
            "flops": self.total,
            "gflops": self.gflops,
            "flops_by_submodule": self.submodules(depth),
            "flops_analytic": dict(self.analytic),
            "flops_counter_total": self.counter_total,
            "flops_by_operator": dict(self.by_operator),
            "uncounted_ops": dict(self.uncounted_ops),
            "convention": FLOP_CONVENTION,
        }


# ----------------------------------------------------------------------------- formulas
def rnn_flops(module: nn.Module, inputs: tuple) -> int:
    """Analytic FLOPs (2 x MACs of the gate products) of one call of an RNN or RNN cell module.

    ``nn.LSTM`` / ``nn.GRU`` / ``nn.RNN``: ``2 T B sum_{layer, direction} G H (I_l + H_r)``, with G
    the gates (4, 3, 1), I_l the layer's input width (``input_size``, then ``D x H_out``), H_r the
    recurrent width (``proj_size`` or H) and, with a projection, ``+ 2 T B H P`` per layer and
    direction. Cells: the same for one step, one layer. Element-wise gate work is not counted.
    """
    x = inputs[0]
    if isinstance(module, nn.RNNCellBase):
        tokens = x.numel() // module.input_size
        gates = {nn.LSTMCell: 4, nn.GRUCell: 3}.get(type(module), 1)
        return 2 * tokens * gates * module.hidden_size * (module.input_size + module.hidden_size)
    if not isinstance(module, nn.RNNBase):
        raise TypeError(f"not an RNN module: {type(module).__name__}")
    data = x.data if isinstance(x, PackedSequence) else x
    tokens = data.numel() // module.input_size  # T x B (or the packed rows)
    gates = _RNN_GATES[module.mode]
    hidden, proj = module.hidden_size, getattr(module, "proj_size", 0)
    out_width = proj or hidden
    directions = 2 if module.bidirectional else 1
    per_token = 0
    for layer in range(module.num_layers):
        width_in = module.input_size if layer == 0 else directions * out_width
        per_token += directions * gates * hidden * (width_in + out_width)
        if proj:
            per_token += directions * hidden * proj
    return 2 * tokens * per_token


def _sdpa_cpu_flop(query, key, value, *args, out_val=None, **kwargs) -> int:
    """``aten::_scaled_dot_product_flash_attention_for_cpu``: the counter's own SDPA formula."""
    return sdpa_flop_count(query.shape, key.shape, value.shape)


def _mv_flop(matrix, vector, *args, out_val=None, **kwargs) -> int:
    return 2 * matrix.shape[-2] * matrix.shape[-1]


def _addmv_flop(bias, matrix, vector, *args, out_val=None, **kwargs) -> int:
    return 2 * matrix.shape[-2] * matrix.shape[-1]


def _dot_flop(a, b, *args, out_val=None, **kwargs) -> int:
    return 2 * a.numel()


EXTRA_FORMULAS = {
    _aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_cpu_flop,
    _aten.mv: _mv_flop,
    _aten.addmv: _addmv_flop,
    _aten.dot: _dot_flop,
    _aten.vdot: _dot_flop,
}


# ----------------------------------------------------------------------------- counting
class _ModuleStack:
    """Which module of the model is running (innermost last), kept by global forward hooks."""

    def __init__(self, model: nn.Module) -> None:
        self.names = {id(m): name for name, m in model.named_modules()}
        self.stack: list[str] = [ROOT]
        self.called: set[str] = set()
        self.on_enter = None
        self.on_exit = None

    @property
    def current(self) -> str:
        return self.stack[-1]

    def _pre(self, module: nn.Module, inputs) -> None:
        name = self.names.get(id(module))
        if name is None:
            return
        self.stack.append(name)
        self.called.add(name)
        if self.on_enter is not None:
            self.on_enter(module, name, inputs)

    def _post(self, module: nn.Module, inputs, output) -> None:
        name = self.names.get(id(module))
        if name is None:
            return
        if self.on_exit is not None:
            self.on_exit(module, name, inputs)
        if len(self.stack) > 1 and self.stack[-1] == name:
            self.stack.pop()
        elif name in self.stack[1:]:  # an inner forward raised: unwind to this module
            del self.stack[len(self.stack) - 1 - self.stack[::-1].index(name):]

    @contextlib.contextmanager
    def tracking(self) -> Iterator[_ModuleStack]:
        pre = nn.modules.module.register_module_forward_pre_hook(self._pre)
        post = nn.modules.module.register_module_forward_hook(self._post, always_call=True)
        try:
            yield self
        finally:
            pre.remove()
            post.remove()


class _LeafOps(TorchDispatchMode):
    """Records the operators that actually execute (after the counter's decompositions)."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: Counter[str] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.calls[str(func._overloadpacket)] += 1
        return func(*args, **(kwargs or {}))


@contextlib.contextmanager
def mha_fastpath(enabled: bool) -> Iterator[None]:
    """Set ``torch.backends.mha``'s fast path within the block, restored afterwards."""
    before = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(enabled)
    try:
        yield
    finally:
        torch.backends.mha.set_fastpath_enabled(before)


@contextlib.contextmanager
def seeded_inference(model: nn.Module, seed: int | None) -> Iterator[None]:
    """eval mode and inference_mode, the global RNG seeded and restored, training mode restored."""
    was_training = model.training
    model.eval()
    try:
        with torch.random.fork_rng(devices=[]), torch.inference_mode():
            if seed is not None:
                torch.manual_seed(seed)
            yield
    finally:
        model.train(was_training)


def count_flops(model: nn.Module, batch, *more_inputs, seed: int | None = 0, **kwargs) -> FlopReport:
    """FLOPs of one inference forward pass ``model(batch, *more_inputs, **kwargs)`` (module docstring).

    ``seed`` seeds the global RNG for the pass (diffusion noise; the caller's RNG state is restored).
    """
    ledger: dict[str, int] = defaultdict(int)
    by_operator: dict[str, int] = defaultdict(int)
    stack = _ModuleStack(model)

    def attributed(formula):
        def count(*args, **kw) -> int:
            flops = int(formula(*args, **kw))
            ledger[stack.current] += flops
            return flops

        count._get_raw = True  # the registry's formulas are already shape-wrapped; ours take raw args
        return count

    mapping = {op: attributed(formula) for op, formula in {**flop_registry, **EXTRA_FORMULAS}.items()}
    analytic: dict[str, int] = defaultdict(int)
    open_calls: list[tuple[str, int]] = []

    def enter(module, name, inputs) -> None:
        if isinstance(module, (nn.RNNBase, nn.RNNCellBase)):
            open_calls.append((name, ledger[name]))

    def leave(module, name, inputs) -> None:
        if isinstance(module, (nn.RNNBase, nn.RNNCellBase)) and open_calls and open_calls[-1][0] == name:
            _, before = open_calls.pop()
            if ledger[name] == before:  # the counter saw nothing of this call (nn.LSTM on CPU)
                flops = rnn_flops(module, inputs)
                ledger[name] += flops
                analytic[name] += flops
                by_operator[f"analytic:{type(module).__name__}"] += flops

    stack.on_enter, stack.on_exit = enter, leave
    leaf_ops = _LeafOps()
    counter = FlopCounterMode(display=False, custom_mapping=mapping)
    with seeded_inference(model, seed), mha_fastpath(False), stack.tracking(), leaf_ops, counter:
        model(batch, *more_inputs, **kwargs)

    for name, per_op in counter.get_flop_counts().get("Global", {}).items():
        by_operator[str(name)] += per_op
    known = {str(op) for op in mapping}
    # the RNN kernels (aten.lstm, aten.mkldnn_rnn_layer, ...) are what the analytic hooks stand in for
    analytic_words = ("lstm", "rnn", "gru") if analytic else ()

    def uncounted_op(op: str) -> bool:
        word = op.split(".")[-1]
        return (op not in known and any(w in word for w in _HEAVY_OP_WORDS)
                and not any(w in word for w in analytic_words))

    uncounted = {op: calls for op, calls in sorted(leaf_ops.calls.items()) if uncounted_op(op)}
    names = [name for name, _ in model.named_modules()]
    exclusive = {name: ledger.get(name, 0) for name in names}
    inclusive = {name: 0 for name in names}
    for owner, flops in ledger.items():
        for name in names:
            if name == ROOT or owner == name or owner.startswith(name + "."):
                inclusive[name] += flops
    total = sum(ledger.values())
    if total != counter.get_total_flops() + sum(analytic.values()):  # every counted op was attributed once
        raise AssertionError(f"FLOP attribution mismatch: {total} vs {counter.get_total_flops()} + analytic")
    return FlopReport(
        total=total,
        inclusive=inclusive,
        exclusive=exclusive,
        analytic=dict(analytic),
        counter_total=counter.get_total_flops(),
        by_operator=dict(by_operator),
        uncounted_ops=uncounted,
        called=sorted(stack.called),
        top_level=[name for name, child in model.named_children() if any(True for _ in child.parameters())],
        _with_parameters={name for name, m in model.named_modules() if any(True for _ in m.parameters())},
    )


def format_flops(flops: float) -> str:
    """A FLOP count with a unit: 1.23 GFLOPs."""
    if flops <= 0:
        return "0 FLOPs"
    exponent = min(int(math.log10(flops) // 3), 4)
    unit = ["", "K", "M", "G", "T"][exponent]
    return f"{flops / 10 ** (3 * exponent):.3g} {unit}FLOPs"


__all__ = ["EXTRA_FORMULAS", "FLOP_CONVENTION", "FlopReport", "count_flops", "format_flops", "mha_fastpath",
           "rnn_flops", "seeded_inference"]
