"""A layer's kernel arguments, its directed pairs and a memory's frame arguments, each as one
object of compiled code (numba structrefs), and the borrowed views the kernels hand their callees."""

from __future__ import annotations

from numba import njit, types
from numba.experimental import structref
from numba.extending import intrinsic

# ----------------------------------------------------------------- a layer's arguments in one object
# `learn_step` takes a layer's parameters and arrays as 26 arguments. numba unboxes every array
# argument of a call from Python on its own (about 0.1 us each): a frame's call with both layers'
# cost 7 us before any work. A `LayerRef` holds the same 26 (the same arrays, not copies), built
# once per `IRKM.kernel_args` tuple, so that a call passes each layer as one argument.
LAYER_FIELDS = ("pf", "dim", "nctx", "alpha", "low_cols", "hi_cols", "state", "low", "lown", "hi", "alive", "kernel",
                "reg", "sqnorm", "labels", "pending", "nbr", "age", "deg", "box", "q", "qlow", "scratch", "tarr", "skip",
                "counts", "kdirty")


class _StructType(types.StructRef):
    """A structref type whose fields take their values' non-literal types (a field set from a
    constant is typed as the constant's type, not as that value)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


@structref.register
class LayerRefType(_StructType):
    pass


class LayerRef(structref.StructRefProxy):
    """A layer's `IRKM.kernel_args` (in `LAYER_FIELDS` order) as one object of compiled code."""


structref.define_proxy(LayerRef, LayerRefType, list(LAYER_FIELDS))


@njit(cache=True)
def layer_ref(args):
    """The `LayerRef` of a layer's kernel arguments (a tuple in `LAYER_FIELDS` order)."""
    return LayerRef(*args)


@njit(cache=True)
def fields(L):
    """A `LayerRef`'s 26 fields as a tuple, in `LAYER_FIELDS` order, for `learn_step(..., fields, ...)`.
    The kernels read it once per call: every read of an array field counts a reference up and down
    again (measured: 4.7 % of a default frame when each step read them). From Python, the arrays
    come back as the layer's own objects (`IRKM.check_consistency` compares them)."""
    return (L.pf, L.dim, L.nctx, L.alpha, L.low_cols, L.hi_cols, L.state, L.low, L.lown, L.hi, L.alive, L.kernel, L.reg,
            L.sqnorm, L.labels, L.pending, L.nbr, L.age, L.deg, L.box, L.q, L.qlow, L.scratch, L.tarr, L.skip, L.counts,
            L.kdirty)


@intrinsic
def borrow(typingctx, arr):
    """The same array with no reference count of its own (a null meminfo): what a kernel hands
    its callees of a layer's arrays while the LayerRef that holds them is its argument. numba
    counts a reference up and down (an atomic add each) wherever an array is passed or kept; on a
    null meminfo that is a test and a return."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        src = context.make_array(aryty)(context, builder, value=args[0])
        dst = context.make_array(aryty)(context, builder)
        for name in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(dst, name, getattr(src, name))
        dst.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
        dst.parent = context.get_constant_null(types.pyobject)
        return dst._getvalue()

    return arr(arr), codegen


@njit(cache=True)
def borrowed(L):
    """`fields(L)` with every array borrowed (`borrow`), for the kernels' own calls: valid while
    L is held, and never handed back to Python."""
    return (borrow(L.pf), L.dim, L.nctx, borrow(L.alpha), borrow(L.low_cols), borrow(L.hi_cols), borrow(L.state),
            borrow(L.low), borrow(L.lown), borrow(L.hi), borrow(L.alive), borrow(L.kernel), borrow(L.reg),
            borrow(L.sqnorm), borrow(L.labels), borrow(L.pending), borrow(L.nbr), borrow(L.age), borrow(L.deg),
            borrow(L.box), borrow(L.q), borrow(L.qlow), borrow(L.scratch), borrow(L.tarr), borrow(L.skip),
            borrow(L.counts), borrow(L.kdirty))


# A layer's directed pairs (`_rows.Pairs`: the temporal counts, the driven links) in one object, as
# the LayerRef holds its step's arrays.
PAIRS_FIELDS = ("out", "vals", "deg", "src", "sdeg", "best", "inc")


@structref.register
class PairsRefType(_StructType):
    pass


class PairsRef(structref.StructRefProxy):
    """A `_rows.Pairs`' arrays (in `PAIRS_FIELDS` order) as one object of compiled code."""


structref.define_proxy(PairsRef, PairsRefType, list(PAIRS_FIELDS))


@njit(cache=True)
def pairs_ref(out, vals, deg, src, sdeg, best, inc):
    """The `PairsRef` of these arrays."""
    return PairsRef(out, vals, deg, src, sdeg, best, inc)


@njit(cache=True)
def pairs_fields(R):
    """A `PairsRef`'s arrays, borrowed (`borrow`), in `PAIRS_FIELDS` order: the arguments of
    `_rows.count` before (prev, cur)."""
    return (borrow(R.out), borrow(R.vals), borrow(R.deg), borrow(R.src), borrow(R.sdeg), borrow(R.best),
            borrow(R.inc))



# What a live frame's call takes of both layers that only an array's replacement changes, in one
# object (`FrameRef`): their `LayerRef`s (E, S), the temporal counts' and the driven links' `PairsRef`s
# (ET, ST, ED), the EPMN's input buffer, viewing directions (views) and motion anchor. A call from Python
# unboxes each object argument on its own (about 0.2 us a structure): one instead of eight.
FRAME_FIELDS = ("E", "S", "ET", "ST", "ED", "x", "views", "anchor")


@structref.register
class FrameRefType(_StructType):
    pass


class FrameRef(structref.StructRefProxy):
    """A memory's frame arguments (in `FRAME_FIELDS` order) as one object of compiled code."""


structref.define_proxy(FrameRef, FrameRefType, list(FRAME_FIELDS))


@njit(cache=True)
def frame_ref(E, S, ET, ST, ED, x, views, anchor):
    """The `FrameRef` of these objects and arrays."""
    return FrameRef(E, S, ET, ST, ED, x, views, anchor)


@njit(cache=True)
def pairs_arrays(R):
    """A `PairsRef`'s arrays in `PAIRS_FIELDS` order, for Python (the pairs' own objects)."""
    return R.out, R.vals, R.deg, R.src, R.sdeg, R.best, R.inc


@njit(cache=True)
def frame_arrays(F):
    """What a `FrameRef` holds, for Python: both layers' `fields`, the three pairs' `pairs_arrays`,
    then x, views and anchor (`Memory.check_consistency` compares them with the memory's)."""
    return (fields(F.E), fields(F.S), pairs_arrays(F.ET), pairs_arrays(F.ST), pairs_arrays(F.ED), F.x, F.views,
            F.anchor)
