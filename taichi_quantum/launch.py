"""Kernel launches that cost the launch, not Taichi's per-launch Python argument handling.

Why this exists. A world's data are ndarrays gathered into argument packs (``integrators.stages``),
so that kernels compile once per structure. Taichi 1.7's ``Kernel.__call__`` then spends, on every
launch, Python time proportional to the arrays: it re-derives every argument's type features
(``mapper.lookup``, to find the compiled instance) and walks every annotation to set each array.
For the every-generator world's pack of 40 arrays that was about 0.5 ms a launch on the 2-core
AMD VM, against microseconds of physics (a tick of 10 particles: 67 us before the packs, 520 us
with them).

What it does. :func:`prepared` wraps a ``ti.kernel``. Its first launch (per Taichi runtime) goes
through Taichi, which compiles the kernel or loads it from the disk cache. From then on a launch
makes the same C++ calls Taichi's own launch makes, in the same order (a launch context, each pack,
each array, each scalar, then ``launch_kernel`` on the compiled kernel): only the Python work in
between is done once, as a *plan* read from the kernel's annotations, and the arrays of the last
packs seen are kept (a pack's arrays are fixed when the engine builds it). On the CPU the launch
context itself is kept for those packs, and a launch sets only the scalars (``_keep_context``). The
compiled code is the same, so are the bits (``tests/test_launch.py``). A kernel whose arguments the
plan does not cover (a template, an array outside a pack, a pack member whose annotation leaves its
element type or dimension open, a pack inside a pack or holding a scalar, a struct or matrix
argument, a return value other than one number) keeps Taichi's launch. Taichi's type checks run once
per new pack.

Compiled without the CPU loop pass (``prepared(kernel, loop_pass=False)``). Taichi 1.7.4 rewrites
every parallel range-for on the CPU (``make_cpu_multithreaded_range_for``, on by default) into one
contiguous block per thread with an inner serial loop. That lets LLVM vectorise simple loops (the
spring passes: a 256x256 semi-implicit tick 0.8-1.5 ms with it, 1.5-1.6 ms without), but a loop
whose body is a whole fused tick over ndarrays runs slower in it: the fountain's RK4 tick of
1,000,000 particles (drag, gravity) took 24 ms with the pass and 19 ms without on two threads, and
a stand-alone copy on one thread 47-49 ms against 35 ms (as fast as the same loop over fields,
which the pass does not slow). Such a kernel's first launch, which compiles it, runs with the pass
off and Taichi's own task split (``NO_PASS_BLOCK`` iterations a task, picked up by whichever
thread is free); the compiled kernel is then what every launch runs. Same arithmetic, same bits.
Taichi's disk-cache key does not cover the pass, but it covers the block size, so the two builds
never share a cache entry.

It reads Taichi internals (``Kernel.compiled_kernels``, the launch context, the compile config), so
it is tied to the pinned Taichi (``requirements.txt``); ``SUPPORTED`` names the versions it was
checked on, and under any other version every kernel keeps Taichi's own launch and compile.
"""
from __future__ import annotations

import contextlib
import weakref

import taichi as ti
from taichi.lang import impl, runtime_ops
from taichi.lang.argpack import ArgPackType
from taichi.lang.exception import handle_exception_from_cpp
from taichi.lang.util import cook_dtype
from taichi.types import ndarray_type, primitive_types
from taichi.types.utils import is_signed

#: Taichi versions whose launch path :class:`PreparedKernel` mirrors.
SUPPORTED = ((1, 7, 4),)
#: Whether prepared launches are used (tests switch it off to compare with Taichi's launch).
ENABLED = tuple(ti.__version__) in SUPPORTED
#: Whether ``loop_pass=False`` is honoured (tests switch it off to compare the two builds).
NO_PASS_ENABLED = ENABLED
#: Iterations per task of a parallel loop compiled without the CPU loop pass (the pass's own
#: minimum per thread; the tree walk's loop spreads its groups itself, ``TreeWalk.walk_groups``).
NO_PASS_BLOCK = 512


def prepared(kernel, loop_pass: bool = True) -> "PreparedKernel":
    """``kernel`` (a ``ti.kernel``) with launches prepared once; ``loop_pass=False``: compiled
    without Taichi's CPU loop pass (module docstring)."""
    return PreparedKernel(kernel, loop_pass)


@contextlib.contextmanager
def _compile_options(loop_pass: bool):
    """While a kernel compiles: the CPU loop pass off (and ``NO_PASS_BLOCK`` iterations a task)
    unless ``loop_pass``; the runtime's own options again afterwards."""
    cfg = impl.get_runtime().prog.config()
    if loop_pass or not NO_PASS_ENABLED or cfg.arch not in (ti.x64, ti.arm64):
        yield
        return
    before = cfg.make_cpu_multithreading_loop, cfg.default_cpu_block_dim
    cfg.make_cpu_multithreading_loop, cfg.default_cpu_block_dim = False, NO_PASS_BLOCK
    try:
        yield
    finally:
        cfg.make_cpu_multithreading_loop, cfg.default_cpu_block_dim = before


class PreparedKernel:
    """A ``ti.kernel`` whose launches after the first skip Taichi's Python argument handling."""

    def __init__(self, kernel, loop_pass: bool = True):
        self._kernel = kernel
        self._loop_pass = loop_pass
        self._primal = kernel._primal
        self._prog = None  # a weak reference to the Taichi program the plan below was made in
        self._plan = None  # per argument: "pack", "int", "uint" or "float"; None: Taichi's launch
        self._compiled = None  # Taichi's C++ kernel of the one compiled instance
        self._ret = None  # the kind of the one number returned, if any
        self._members: tuple = ()  # per pack argument, its member names
        self._packs: tuple = ()  # weak references to the last packs seen, and their arrays in order
        self._arrays: list = []
        self._ctx = None  # CPU: the launch context kept for those packs (``_keep_context``)
        self._reuse = False  # whether contexts are kept (the CPU backends)

    def __call__(self, *args):
        prog = impl.get_runtime().prog
        if self._prog is None or self._prog() is not prog:  # first launch, or a new runtime: Taichi compiles
            result = self._taichi_launch(args)
            self._prepare(prog)
            return result
        if self._plan is None or not ENABLED:
            return self._taichi_launch(args)
        later = self._pack_arrays(args)
        if later is None:  # packs of other array types: another compiled instance, Taichi's launch
            self._plan = None
            return self._taichi_launch(args)
        ctx, fresh = self._ctx, self._ctx is None
        if fresh:
            ctx = self._compiled.make_launch_context()
        for i, (kind, value) in enumerate(zip(self._plan, args)):
            index = (i,)
            if kind == "float":
                ctx.set_arg_float(index, float(value))
            elif kind == "int":
                ctx.set_arg_int(index, int(value))
            elif kind == "pack":
                if fresh:
                    ctx.set_arg_argpack(index, value._ArgPack__argpack)
            else:
                ctx.set_arg_uint(index, int(value))
        # Taichi declares a pack's arrays as arguments after all the kernel's own, in member order.
        first = len(args)
        if fresh:
            for j, arr in enumerate(later):
                ctx.set_arg_ndarray((first + j,), arr)
        try:
            prog.launch_kernel(prog.compile_kernel(prog.config(), prog.get_device_caps(), self._compiled), ctx)
        except Exception as e:  # as Taichi's own launch reports it
            raise handle_exception_from_cpp(e) from None
        if fresh and self._reuse:
            self._keep_context(ctx, prog, first, later)
        if self._ret is None:
            return None
        runtime_ops.sync()
        return getattr(ctx, f"get_struct_ret_{self._ret}")((0,))

    def _taichi_launch(self, args):
        """Taichi's own launch (which compiles a new instance), under this kernel's compile options."""
        if self._loop_pass:  # the runtime's own options: nothing to set around the launch
            return self._kernel(*args)
        with _compile_options(False):
            return self._kernel(*args)

    def _keep_context(self, ctx, prog, first: int, arrays: list) -> None:
        """On the CPU, keep ``ctx`` for the next launches with these packs, which then set only the
        scalars. Taichi's CPU launcher, on a context's first launch, writes each array's raw address
        into the arguments and marks the array as a raw pointer, but leaves the context's record of
        it the device allocation, which a second launch would then read as an address; so the record
        is set to the same raw address here (an ndarray's memory stays put while it lives, and the
        packs hold their arrays). Other backends take a fresh context per launch."""
        for j, arr in enumerate(arrays):
            ctx.set_arg_external_array_with_shape((first + j,), prog.get_ndarray_data_ptr_as_int(arr),
                                                  arr.nelement() * arr.element_size(), list(arr.shape), 0)
        self._ctx = ctx

    def _pack_arrays(self, args) -> list | None:
        """The C++ arrays of the packs among ``args`` in Taichi's order (kept while the packs are the
        same); None if they do not run the compiled instance."""
        packs = [a for kind, a in zip(self._plan, args) if kind == "pack"]
        if len(packs) != len(self._packs) or any(ref() is not p for ref, p in zip(self._packs, packs)):
            instance, _ = self._primal.mapper.lookup(args)  # Taichi's type checks, once per new packs
            if self._primal.compiled_kernels.get(self._key(instance)) is not self._compiled:
                return None
            self._arrays = [p[name].arr for p, names in zip(packs, self._members) for name in names]
            self._packs = tuple(weakref.ref(p) for p in packs)
            self._ctx = None
        return self._arrays

    def _key(self, instance) -> tuple:
        return self._primal.func, instance, self._primal.autodiff_mode

    def _prepare(self, prog) -> None:
        """The plan of this kernel after Taichi's launch compiled it (None where it does not apply)."""
        # Weakly: a strong reference would keep a reset runtime's program alive until this object
        # dies, and its destructor would then run under the next runtime (a crash, seen in the demo,
        # which runs three scenes with a tq.init each).
        self._prog = weakref.ref(prog)
        self._plan, self._compiled, self._packs, self._arrays, self._ctx = None, None, (), [], None
        self._reuse = impl.current_cfg().arch in (ti.x64, ti.arm64)
        primal = self._primal
        if primal.has_print or len(primal.compiled_kernels) != 1:
            return
        ret = None
        if primal.return_type is not None:
            if len(primal.return_type) != 1 or _kind(primal.return_type[0]) not in ("int", "uint", "float"):
                return
            ret = _kind(primal.return_type[0])
        plan = []
        for arg in primal.arguments:
            kind = _kind(arg.annotation)
            if kind is None:
                return
            plan.append(kind)
        self._plan, self._ret = tuple(plan), ret
        self._members = tuple(tuple(arg.annotation.members) for arg, kind in zip(primal.arguments, plan)
                              if kind == "pack")  # the order Taichi's launch sets them in
        self._compiled = next(iter(primal.compiled_kernels.values()))


def _kind(annotation) -> str | None:
    """How one kernel argument is set, or None where the plan does not cover it."""
    if isinstance(annotation, ArgPackType):
        return "pack" if all(_closed_array(m) for m in annotation.members.values()) else None
    if id(annotation) in primitive_types.real_type_ids:
        return "float"
    if id(annotation) in primitive_types.integer_type_ids:
        return "int" if is_signed(cook_dtype(annotation)) else "uint"
    return None


def _closed_array(annotation) -> bool:
    """An ndarray annotation that fixes the element type and dimension: every array it admits
    runs the one compiled instance."""
    return (isinstance(annotation, ndarray_type.NdarrayType) and annotation.dtype is not None
            and annotation.ndim is not None and not annotation.needs_grad)
