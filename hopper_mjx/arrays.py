"""Which array namespace a control law runs in: jax.numpy for JAX arrays (and tracers), NumPy otherwise.

The control laws, the signals and the observation are written once against the namespace of the arrays they
are given, so the batched JAX env and the single-robot NumPy controller (hopper_mjx.deploy) run one source.
This module never imports JAX: it only recognises JAX arrays when JAX is already loaded.

On one robot the laws act on scalars and 2- or 3-vectors, where any NumPy call costs more in Python than the
arithmetic (a ufunc on a scalar ~0.5-1 us, Python float arithmetic ~20-50 ns). So there are two NumPy-side
namespaces: `FastNumpy` (NumPy, with np.stack / clip / select / linalg.norm as equal-valued cheaper forms) for
NumPy arrays, and `ScalarMath` for Python floats and `Vec`s (tuples of Python floats with NumPy's elementwise
arithmetic): the same functions as `math` operations (`lane_view` gives an MjData's readings as Vecs).

`scalar_jit` goes one step further, as jax.jit does for the env: it runs a law once on `Sym`s (traced
scalars) and compiles the float operations it recorded into one straight-line Python function, which the
deploy controller calls every physics step (docs/deploy.md). The laws stay the one source; the tracer is
generic and knows none of them.
"""

from __future__ import annotations

import math
import operator
import sys
from collections.abc import Callable, Iterable
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np


def select_by(where: Callable[[Any, Any, Any], Any], conditions: list, choices: list, default: Any) -> Any:
    """np.select from a `where`: the first choice whose condition holds, else `default`."""
    out = default
    for condition, choice in zip(reversed(conditions), reversed(choices), strict=True):
        out = where(condition, choice, out)
    return out


class FastNumpy:
    """numpy, with stack, clip, select and linalg.norm as cheaper equal-valued forms for small arrays."""

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)

    @staticmethod
    def stack(arrays: list) -> np.ndarray:
        """np.stack along a new first axis (all inputs the same shape)."""
        return np.array(arrays)

    @staticmethod
    def clip(x: Any, lo: Any, hi: Any) -> Any:
        return np.minimum(np.maximum(x, lo), hi)

    @staticmethod
    def select(conditions: list, choices: list, default: Any) -> Any:
        """The first choice whose condition holds, else `default` (np.select)."""
        return select_by(np.where, conditions, choices, default)

    linalg = SimpleNamespace(norm=lambda v: np.sqrt(np.sum(np.square(v))))


def _elementwise(op: Callable[[Any, Any], Any]) -> Callable[[Vec, Any], Any]:
    """A Vec operator: elementwise with another Vec (or tuple) of its length, broadcast with a Python scalar;
    anything else (a NumPy array) is left to that operand, so a mixed expression gives what NumPy gives."""

    def method(self: Vec, other: Any) -> Any:
        if isinstance(other, tuple):
            if len(other) != len(self):
                raise ValueError(f"Vec shapes ({len(self)},) and ({len(other)},) differ")
            return Vec(map(op, self, other))
        if other.__class__ in SCALARS:
            return Vec([op(a, other) for a in self])
        return NotImplemented

    return method


def _reflected(op: Callable[[Any, Any], Any]) -> Callable[[Vec, Any], Any]:
    return _elementwise(lambda a, b: op(b, a))


class Vec(tuple):
    """A small 1-D vector of Python floats (or bools) with NumPy's elementwise arithmetic and comparisons.

    A tuple, so indexing is a tuple's; a slice is a Vec again. `+` and `*` are elementwise, never a tuple's
    concatenation or repetition. What the laws do to a NumPy vector, they do to a Vec, in Python floats.
    """

    __slots__ = ()
    dtype = np.dtype(np.float64)
    ndim = 1

    def __getitem__(self, key: Any) -> Any:
        if key.__class__ is int:
            return tuple.__getitem__(self, key)
        if key.__class__ is tuple:  # x[..., a:b], as the batched reads index
            if len(key) != 2 or key[0] is not Ellipsis:
                raise IndexError(f"a Vec takes one index, got {key!r}")
            key = key[1]
        item = tuple.__getitem__(self, key)
        return Vec(item) if key.__class__ is slice else item

    @property
    def shape(self) -> tuple[int]:
        return (len(self),)

    __add__ = _elementwise(operator.add)
    __radd__ = _reflected(operator.add)
    __sub__ = _elementwise(operator.sub)
    __rsub__ = _reflected(operator.sub)
    __mul__ = _elementwise(operator.mul)
    __rmul__ = _reflected(operator.mul)
    __truediv__ = _elementwise(operator.truediv)
    __rtruediv__ = _reflected(operator.truediv)
    __and__ = _elementwise(operator.and_)
    __rand__ = _reflected(operator.and_)
    __or__ = _elementwise(operator.or_)
    __ror__ = _reflected(operator.or_)
    __gt__ = _elementwise(operator.gt)
    __lt__ = _elementwise(operator.lt)
    __ge__ = _elementwise(operator.ge)
    __le__ = _elementwise(operator.le)
    __eq__ = _elementwise(operator.eq)
    __ne__ = _elementwise(operator.ne)
    __hash__ = None  # type: ignore[assignment]  # elementwise ==, as NumPy's

    def __bool__(self) -> bool:  # as NumPy's: `assert vec == other` must not pass for being non-empty
        if len(self) != 1:
            raise ValueError("the truth value of a Vec of more than one element is ambiguous (NumPy's rule)")
        return bool(tuple.__getitem__(self, 0))

    def __neg__(self) -> Vec:
        return Vec([-a for a in self])

    def __abs__(self) -> Vec:
        return Vec([abs(a) for a in self])

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        return np.array(tuple(self), dtype=dtype)

    def tolist(self) -> list:
        return list(self)


class Sym:
    """A traced Python scalar: each operation on it is recorded (as one line of Python) instead of done.

    `scalar_jit` runs a law once on Syms and compiles the recorded operations into one straight-line Python
    function, as jax.jit does with tracers: the laws are jit-traceable, so they branch only on the config, never
    on a value (a Sym refuses bool()). The compiled function does the same float operations in the same order
    as the law run on Python floats, without the law's calls, dispatch and Vec objects around them.
    """

    __slots__ = ("name", "code", "args")

    def __init__(self, code: str, args: tuple = ()) -> None:
        self.code, self.args = code, args
        if _TRACE is None:
            raise RuntimeError("a Sym outside scalar_jit")
        self.name = code if not args else f"v{len(_TRACE)}"  # an input is read where it is used
        if args:
            _TRACE.append(self)

    @staticmethod
    def node(template: str, *operands: Any) -> Sym:
        """A new operation: `template` with each operand's name (a Sym) or literal (a Python scalar)."""
        return Sym(template.format(*map(_operand, operands)), tuple(o for o in operands if o.__class__ is Sym))

    def __bool__(self) -> bool:
        raise TypeError("a law branched in Python on a traced value: use xp.where (as under jax.jit)")

    __float__ = __int__ = __index__ = __bool__  # type: ignore[assignment]
    __hash__ = object.__hash__


def _sym_binary(template: str, reflected: bool = False) -> Callable[[Sym, Any], Any]:
    def method(self: Sym, other: Any) -> Any:
        if other.__class__ not in SCALARS:
            return NotImplemented  # a Vec broadcasts itself
        return Sym.node(template, other, self) if reflected else Sym.node(template, self, other)

    return method


for _name, _symbol in (
    ("add", "+"), ("sub", "-"), ("mul", "*"), ("truediv", "/"), ("and", "&"), ("or", "|"),
):  # fmt: skip
    setattr(Sym, f"__{_name}__", _sym_binary(f"({{}} {_symbol} {{}})"))
    setattr(Sym, f"__r{_name}__", _sym_binary(f"({{}} {_symbol} {{}})", reflected=True))
for _name, _symbol in (("gt", ">"), ("lt", "<"), ("ge", ">="), ("le", "<="), ("eq", "=="), ("ne", "!=")):
    setattr(Sym, f"__{_name}__", _sym_binary(f"({{}} {_symbol} {{}})"))
Sym.__neg__ = lambda self: Sym.node("(-{})", self)  # type: ignore[attr-defined]
Sym.__abs__ = lambda self: Sym.node("abs({})", self)  # type: ignore[attr-defined]

_TRACE: list[Sym] | None = None
PYTHON_SCALARS = frozenset({float, int, bool})
SCALARS = PYTHON_SCALARS | {Sym}


def _operand(x: Any) -> str:
    """How an operand reads in compiled code: a Sym's name, a Python scalar's exact repr."""
    if x.__class__ is Sym:
        return x.name
    if x.__class__ not in PYTHON_SCALARS:
        raise TypeError(f"scalar_jit traces Python scalars and Vecs, got a {type(x).__name__}")
    return repr(x)


def _unary(f: Callable[[float], float]) -> Callable[[Any], Any]:
    """A math function on a Python scalar or elementwise on a Vec; NaN where math raises (NumPy's result)."""

    def g(x: Any) -> Any:
        if x.__class__ is Vec:
            return Vec([g(a) for a in x])
        if x.__class__ is Sym:
            return Sym.node(f"{f.__name__}({{}})", x)
        try:
            return f(x)
        except ValueError:  # cos(inf), sqrt(-1): NumPy gives nan
            return math.nan

    g.__doc__ = f"{f.__name__} of a Python scalar, or of each element of a Vec."
    return g


def _nanmax(*values: float) -> float:
    """The largest value, NaN if any is NaN (np.max's rule; Python's max depends on the order)."""
    return math.nan if any(a != a for a in values) else max(values)


def _pairs(*args: Any) -> Iterable[tuple]:
    """The elements of Vec arguments, zipped, with scalar arguments repeated (NumPy's broadcasting in 1-D)."""
    n = max(len(a) for a in args if a.__class__ is Vec)
    return zip(*(a if a.__class__ is Vec else (a,) * n for a in args), strict=True)


class ScalarMath:
    """The handful of NumPy functions the laws use, on Python scalars and Vecs, as Python and `math` operations.

    Equal in value to NumPy's float64 results (the same libm functions, the same order of additions), and
    20-50 times cheaper per call on one robot's scalars."""

    int32 = int
    float32 = float
    float64 = float
    pi = math.pi
    cos = staticmethod(_unary(math.cos))
    sin = staticmethod(_unary(math.sin))
    tan = staticmethod(_unary(math.tan))
    arctan = staticmethod(_unary(math.atan))
    sqrt = staticmethod(_unary(math.sqrt))
    abs = staticmethod(abs)

    @staticmethod
    def arctan2(y: Any, x: Any) -> Any:
        if y.__class__ is Vec or x.__class__ is Vec:
            return Vec([ScalarMath.arctan2(a, b) for a, b in _pairs(y, x)])
        if y.__class__ is Sym or x.__class__ is Sym:
            return Sym.node("atan2({}, {})", y, x)
        return math.atan2(y, x)

    @staticmethod
    def where(condition: Any, a: Any, b: Any) -> Any:
        if condition.__class__ is Vec or a.__class__ is Vec or b.__class__ is Vec:
            return Vec([ScalarMath.where(c, p, q) for c, p, q in _pairs(condition, a, b)])
        if condition.__class__ is Sym:
            return Sym.node("({} if {} else {})", a, condition, b)
        return a if condition else b

    @staticmethod
    def select(conditions: list, choices: list, default: Any) -> Any:
        """The first choice whose condition holds, else `default` (np.select)."""
        return select_by(ScalarMath.where, conditions, choices, default)

    @staticmethod
    def clip(x: Any, lo: float, hi: float) -> Any:
        """np.clip with scalar bounds (NaN stays NaN)."""
        if x.__class__ is Vec:
            return Vec([ScalarMath.clip(a, lo, hi) for a in x])
        if x.__class__ is Sym:
            return Sym.node("({0} if {0} != {0} else min(max({0}, {1}), {2}))", x, lo, hi)
        return x if x != x else min(max(x, lo), hi)

    @staticmethod
    def stack(items: list) -> Vec:
        return Vec(items)

    @staticmethod
    def concatenate(parts: list) -> Vec:
        return Vec([a for part in parts for a in part])

    @staticmethod
    def reshape(x: Any, shape: tuple) -> Vec:
        """A scalar or a Vec as a Vec of `shape` (1-D only)."""
        flat = x if x.__class__ is Vec else Vec((x,))
        if tuple(shape) not in ((len(flat),), (-1,)):
            raise ValueError(f"cannot reshape ({len(flat)},) to {shape}")
        return flat

    @staticmethod
    def dot(a: Vec, b: Vec) -> float:
        total = 0.0
        for p, q in zip(a, b, strict=True):
            total += p * q
        return total

    @staticmethod
    def max(v: Any) -> Any:
        """The largest element, NaN if any is NaN (np.max)."""
        if v.__class__ is not Vec:
            return v
        if any(a.__class__ is Sym for a in v):
            return Sym.node(f"nanmax({', '.join('{}' for _ in v)})", *v)
        return _nanmax(*v)

    @staticmethod
    def astype(x: Any, dtype: type) -> Any:
        if x.__class__ is Vec:
            return Vec([ScalarMath.astype(a, dtype) for a in x])
        if x.__class__ is Sym:
            return Sym.node(f"{dtype.__name__}({{}})", x)
        return dtype(x)

    @staticmethod
    def zeros(shape: int | tuple, dtype: Any = None) -> Vec:
        return Vec((0.0,) * (shape if isinstance(shape, int) else math.prod(shape)))

    @staticmethod
    def zeros_like(x: Any) -> Any:
        return Vec((0.0,) * len(x)) if x.__class__ is Vec else 0.0

    @staticmethod
    def norm(v: Vec) -> float:
        """sqrt(sum(v**2)), as FastNumpy's linalg.norm."""
        total = 0.0
        for a in v:
            total += a * a
        return ScalarMath.sqrt(total)

    linalg = SimpleNamespace(norm=norm)


FAST_NUMPY = FastNumpy()
SCALAR_MATH = ScalarMath()
SCALAR_TYPES = frozenset({Vec, float, int, bool, Sym})
NUMPY_TYPES = frozenset({np.ndarray, np.float64, np.float32, np.int32, np.int64, np.bool_, float, int, bool, Vec})


def namespace(*arrays: Any) -> ModuleType | FastNumpy | ScalarMath:
    """jax.numpy when any argument is a JAX array (a tracer inside jit counts); ScalarMath when every argument is
    a Python scalar or a Vec and at least one is a Vec or a float; else NumPy (as FastNumpy)."""
    for a in arrays:
        if a.__class__ not in SCALAR_TYPES:
            break
    else:
        return SCALAR_MATH
    if all(a.__class__ in NUMPY_TYPES for a in arrays):  # skip JAX's isinstance check
        return FAST_NUMPY
    jax = sys.modules.get("jax")
    if jax is not None and any(isinstance(a, jax.Array) for a in arrays):
        return sys.modules["jax.numpy"]
    return FAST_NUMPY


def lane_view(data: Any) -> SimpleNamespace:
    """qpos, qvel and sensordata of one MjData as Vecs of Python floats: what read_signals reads, in the form
    ScalarMath runs on (three tolist() calls, ~1 us, instead of ~100 NumPy calls on scalars later)."""
    return SimpleNamespace(
        qpos=Vec(data.qpos.tolist()), qvel=Vec(data.qvel.tolist()), sensordata=Vec(data.sensordata.tolist())
    )


def scalar_jit(fn: Callable[..., Any], *sizes: int | None) -> Callable[..., tuple]:
    """`fn` compiled to straight-line Python on floats, by running it once on Syms (as jax.jit traces).

    Argument i is a Python scalar where sizes[i] is None, else a sequence of sizes[i] floats (a list from
    tolist(), a Vec). The compiled function returns fn's outputs (scalars, Vecs, tuples of them) flattened to one
    tuple of Python scalars, computed by the same float operations in the same order as `fn` on Python floats
    and Vecs; only the operations the outputs depend on are kept."""
    global _TRACE
    names = [f"a{i}" for i in range(len(sizes))]
    _TRACE = []
    try:
        args = [
            Sym(n) if k is None else Vec(Sym(f"{n}[{j}]") for j in range(k)) for n, k in zip(names, sizes, strict=True)
        ]
        outputs = _flatten(fn(*args))
        trace = _TRACE
    finally:
        _TRACE = None
    needed, stack = set(), [o for o in outputs if o.__class__ is Sym]
    while stack:  # the operations the outputs depend on
        node = stack.pop()
        if id(node) not in needed:
            needed.add(id(node))
            stack.extend(node.args)
    lines = [f"    {n.name} = {n.code}" for n in trace if id(n) in needed]
    body = "\n".join(lines + [f"    return ({''.join(_operand(o) + ', ' for o in outputs)})"])
    source = f"def law({', '.join(names)}):\n{body}\n"
    scope = {"atan2": math.atan2, "min": min, "max": max, "abs": abs, "int": int, "float": float}
    scope.update(inf=math.inf, nan=math.nan, cos=ScalarMath.cos, sin=ScalarMath.sin, tan=ScalarMath.tan)
    scope.update(
        atan=ScalarMath.arctan, sqrt=ScalarMath.sqrt, nanmax=_nanmax
    )  # NaN where math raises, as in ScalarMath
    exec(compile(source, f"<scalar_jit {getattr(fn, '__name__', 'law')}>", "exec"), scope)  # noqa: S102
    compiled = scope["law"]
    compiled.source = source  # type: ignore[attr-defined]
    return compiled


def _flatten(x: Any) -> list:
    if isinstance(x, tuple):
        return [leaf for item in x for leaf in _flatten(item)]
    return [x]
