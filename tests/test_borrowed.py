"""Views without a reference count in the batch kernels (planner_service/core/_jit.py,
``borrowed`` and ``keep_alive``).

A borrowed view must read and write its array's memory, carry no reference count in
compiled code (that is what makes it cheap), and be the array itself when interpreted.
The batch kernels that build their cones in such views must give the very answers they
give otherwise. A view used after its memory was freed would show in that comparison
once freed memory is unmapped or overwritten, which glibc does on request.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from planner_service.core import _jit
from planner_service.core._jit import borrowed, keep_alive
from planner_service.core.scene import example_names


def test_interpreted_borrowed_is_the_array_itself_and_keep_alive_does_nothing():
    a = np.arange(6.0).reshape(2, 3)
    assert borrowed(a) is a
    assert keep_alive(a) is None
    assert keep_alive((a, a)) is None  # any value


@pytest.fixture(scope="module")
def numba_with_borrowed():
    import numba  # a declared dependency

    assert _jit._numba() is not None  # registers the compiled borrowed / keep_alive
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic
    def has_reference_count(typingctx, a):
        def codegen(context, builder, sig, args):
            ary = context.make_array(sig.args[0])(context, builder, value=args[0])
            return builder.icmp_unsigned("!=", ary.meminfo, ary.meminfo.type(None))

        return types.boolean(a), codegen

    return numba, has_reference_count


def test_compiled_borrowed_view_shares_memory_and_has_no_reference_count(numba_with_borrowed):
    numba, has_reference_count = numba_with_borrowed

    @numba.njit
    def probe(a):
        owner = np.zeros((4, 3))
        view = borrowed(owner)
        part = view[1:3]  # a slice of a borrowed view: still no reference count
        part[0, 2] = 7.0
        arg = borrowed(a)
        arg[0] = -1.0
        flags = (
            has_reference_count(owner),
            has_reference_count(view),
            has_reference_count(part),
            has_reference_count(a),
            has_reference_count(arg),
        )
        seen = owner[1, 2]
        keep_alive(owner)
        keep_alive((owner, a))
        return flags, seen

    a = np.ones(3)
    flags, seen = probe(a)
    assert flags == (True, False, False, True, False)
    assert seen == 7.0  # written through the view, read from the owner
    assert a[0] == -1.0  # a borrowed argument writes the caller's array


_ANSWERS = """
import json, sys
import numpy as np
from planner_service.core._jit import is_compiled
from planner_service.core.planner import analyze, select
from planner_service.core.scene import example_names, load_scene, scene_from_dict, scene_to_dict
from planner_service.core.wrench_stamping import clear_caches
rng = np.random.default_rng(7)
out = []
for name in example_names():
    for k in range(int(sys.argv[1])):
        d = scene_to_dict(load_scene(name))
        if k:
            d["hand"]["position"] = [x + float(rng.normal(0.0, 0.003)) for x in d["hand"]["position"]]
            d["hand"]["angle"] = d["hand"]["angle"] + float(rng.normal(0.0, 0.05))
            for group in ("environment", "hand"):
                for c in d["contacts"][group]:
                    c["friction"] = float(rng.uniform(0.05, 1.5))
        s = scene_from_dict(d)
        clear_caches()
        a = analyze(s)
        out.append([select(s).to_dict(), a.arrays.feasible.tolist(), a.arrays.phi_g.tolist()])
print(json.dumps({"compiled": is_compiled(), "answers": out}, default=repr))
"""


#: glibc malloc settings under which a use of freed memory shows: blocks from 4 KiB up
#: are mapped on their own and unmapped by free (a later access faults), and no freed
#: block waits in the thread cache, so MALLOC_PERTURB_ overwrites each one.
FREED_MEMORY_UNUSABLE = "glibc.malloc.tcache_count=0:glibc.malloc.mmap_threshold=4096"


def test_batch_kernels_answer_the_same_with_freed_memory_unusable():
    # Compiled kernels in two processes, the second with glibc handing every block of
    # 4 KiB or more its own mapping, unmapped when freed, and overwriting every smaller
    # block when freed (no per-thread cache keeps one back): a borrowed view used after
    # its memory was freed then crashes the process (a kernel's work buffers are larger
    # than 4 KiB) or reads the fill byte and changes an answer. Removing one
    # keep_alive(owner) from modes._group_data and batch._analyze made that process
    # die of SIGSEGV. Bundled scenes and perturbed ones.
    def answers(perturb: bool) -> dict:
        env = dict(os.environ, PLANNER_SERVICE_JIT="eager")
        env.pop("MALLOC_PERTURB_", None)
        env.pop("GLIBC_TUNABLES", None)
        if perturb:
            env["MALLOC_PERTURB_"] = "165"
            env["GLIBC_TUNABLES"] = FREED_MEMORY_UNUSABLE
        text = subprocess.run(
            [sys.executable, "-c", _ANSWERS, "12"],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        return json.loads(text)

    plain, perturbed = answers(False), answers(True)
    # NUMBA_DISABLE_JIT=1 runs the kernels as Python under every policy
    assert plain["compiled"] or os.environ.get("NUMBA_DISABLE_JIT", "0") != "0"
    assert len(plain["answers"]) == 12 * len(example_names())
    assert any(a[0]["best"] is not None for a in plain["answers"])  # not an empty run
    assert perturbed == plain  # bit for bit (the same tier): JSON floats round-trip
