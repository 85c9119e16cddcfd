"""Numba's cache of the flight kernels: is it warm, and fill it with progress when it is not.

Every per-tick kernel is ``@numba.njit(cache=True)``: its machine code is kept
in ``__pycache__`` beside its source (or ``NUMBA_CACHE_DIR``) and loaded in
about 0.1 s the next time. On a fresh clone, or after an edit to a kernel's
file, numba must compile it first: ~13 s of CPU for the autopilot's kernels
and ~3 s for the SITL's on a 2-vCPU AMD EPYC (README "Start-up"). Almost all
of that is numba's type inference and lowering, not LLVM's optimiser
(``NUMBA_OPT=0`` saves 15 %), so the lever is to compile the independent
groups of kernels at the same time, one process each, on both cores.

The groups: the estimator's kernels and the flight core's (law, phases,
allocation, failure detector, the simulator link's codec) for the autopilot,
and the physics and sensors for the SITL. Three
groups on two cores (as before) finished at 13.4 s; two balanced ones, one per
core, do better (README "Start-up"). Each group's warm-up function runs its
kernels once on scratch state; a child process (``python -m mav6.kernels
--group NAME``) that does so writes the group's cache and prints one line
per kernel compiled, which the parent counts for its progress line. The
processes then load what the children wrote.

This module only starts processes and reads numba's cache index; what each
group runs lives beside its kernels (``autopilot.warmup``, ``sitl.runner``).
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class KernelGroup:
    name: str
    modules: tuple[str, ...]  # the modules whose njit kernels this group's warm-up compiles
    warm_up: str  # "module:function", called with no arguments
    # (module, kernel names): of a module another group shares, the only kernels this group's warm-up runs
    only: tuple[tuple[str, tuple[str, ...]], ...] = ()
    # groups whose kernels this one's call (compiled first: this group then loads them from the cache and
    # compiles its own code only, in the calling process, once the others are done)
    needs: tuple[str, ...] = ()


GROUPS: dict[str, KernelGroup] = {g.name: g for g in (
    KernelGroup("estimator", ("autopilot.estimation.eskf_kernels",), "autopilot.warmup:estimator"),
    KernelGroup("core", ("autopilot.control.law", "autopilot.control.phases", "autopilot.allocation",
                         "autopilot.fault_detection", "autopilot.core", "autopilot.hil_frames",
                         "mav6.link.wire_arrays"),
                "autopilot.warmup:core",
                # the autopilot's codec packs and reads frames; the SITL's own kernels there are the SITL's (counted
                # for the autopilot they stayed cold, and every start of it said it was compiling 2 kernels)
                only=(("mav6.link.wire_arrays", ("put_frame", "frame_at", "frame_msgid")),)),
    # the flight process's tick in one call (autopilot.wire_tick): the estimator's and the core's kernels, called
    KernelGroup("wire", ("autopilot.wire_tick",), "autopilot.warmup:wire", needs=("estimator", "core")),
    KernelGroup("sitl", ("sitl.dynamics", "sitl.sensors", "sitl.simulation", "sitl.battery", "sitl.lockstep_tick",
                         "mav6.link.wire_arrays"),
                "sitl.runner:warm_up_default"),
)}
AUTOPILOT = ("estimator", "core", "wire")  # two groups of about equal compile time, one per core; then the third
SITL = ("sitl",)
ALL = ("estimator", "core", "sitl", "wire")


def dispatchers(module_names: Sequence[str]) -> list:
    """The numba dispatchers defined at the top level of these modules (not those inlined
    into their callers, ``inline="always"``: numba never compiles or caches them alone)."""
    from numba.core.registry import CPUDispatcher

    seen: dict[int, object] = {}
    for name in module_names:
        mod = importlib.import_module(name)
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name \
                    and obj.targetoptions.get("inline", "never") != "always":
                seen[id(obj)] = obj
    return list(seen.values())


def _cached(dispatcher) -> bool:
    """Whether numba's cache holds a compiled overload of this kernel for its current source.

    Reads numba's own index (its stamp check included); anything unexpected counts as cold."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - a private API: when in doubt, compile
        return False


def group_dispatchers(group_names: Sequence[str]) -> list:
    """The dispatchers of these groups' kernels: their modules' (``dispatchers``), less what ``only`` leaves out."""
    seen: dict[int, object] = {}
    for g in group_names:
        only = dict(GROUPS[g].only)
        for d in dispatchers(GROUPS[g].modules):
            names = only.get(d.py_func.__module__)
            if names is None or d.py_func.__name__ in names:
                seen[id(d)] = d
    return list(seen.values())


def cold_kernels(group_names: Sequence[str]) -> list[str]:
    """Names of the groups' kernels that numba would have to compile (empty: a warm start)."""
    return [f"{d.py_func.__module__}.{d.py_func.__name__}" for d in group_dispatchers(group_names) if not _cached(d)]


def run_warm_up(group: KernelGroup) -> None:
    module, func = group.warm_up.split(":")
    getattr(importlib.import_module(module), func)()


@dataclass
class Progress:
    """What a compile reports while it runs (read from another thread: plain fields only)."""

    total: int = 0
    done: int = 0
    finished: bool = False
    error: str | None = None

    def line(self) -> str:
        return f"{min(self.done, self.total)}/{self.total} kernels"


def compile_groups(group_names: Sequence[str], jobs: int = 2, progress: Progress | None = None,
                   on_kernel: Callable[[Progress], None] | None = None, here: str | None = None) -> Progress:
    """Compile the cold kernels of these groups, ``jobs`` processes at a time.

    Only groups with a cold kernel are run, each in a child process; with
    ``here`` (one of the groups), that group is compiled in this process
    instead, while the children run (it has numba imported already, and what
    it compiles needs no reload from the cache afterwards: 1 s less to ready
    on two cores than a second child). Returns when all are done; a child that
    fails leaves ``progress.error`` set (the caller then compiles in-process,
    which reports the real error)."""
    progress = progress if progress is not None else Progress()
    cold = {g: cold_kernels([g]) for g in group_names}
    todo = [g for g in group_names if cold[g]]
    later = [g for g in todo if GROUPS[g].needs]  # (run once every other group is done)
    todo = [g for g in todo if g not in later]
    progress.total = len({k for g in todo + later for k in cold[g]})
    local = here if here in todo and jobs >= 2 else None
    names_done: set[str] = set()
    lock = threading.Lock()

    def mark(name: str) -> None:
        with lock:
            names_done.add(name)
            progress.done = len(names_done)
        if on_kernel is not None:
            on_kernel(progress)

    def pump(proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            if line.startswith("compiled "):
                mark(line.split(" ", 1)[1].strip())

    running: list[tuple[subprocess.Popen, threading.Thread, str]] = []
    pending = [g for g in todo if g != local]
    slots = max(1, jobs - 1) if local else max(1, jobs)

    def start_children() -> None:
        while pending and len(running) < slots:
            g = pending.pop(0)
            proc = subprocess.Popen([sys.executable, "-m", "mav6.kernels", "--group", g],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env=dict(os.environ, PYTHONUNBUFFERED="1"))
            t = threading.Thread(target=pump, args=(proc,), daemon=True)
            t.start()
            running.append((proc, t, g))

    def reap(finished: tuple[subprocess.Popen, threading.Thread, str]) -> None:
        proc, t, g = finished
        t.join()
        err = proc.stderr.read()
        proc.stderr.close()
        if proc.returncode != 0 and progress.error is None:
            progress.error = f"group {g}: exit {proc.returncode}: {err.strip().splitlines()[-1:] or ''}"
        running.remove(finished)

    start_children()
    if local is not None:
        on_each_compiled(GROUPS[local].modules, lambda k: mark(k) if k in cold[local] else None)
        run_warm_up(GROUPS[local])  # errors here are real ones: raised to the caller
    def drain() -> None:
        while pending or running:
            start_children()
            finished = next(((p, th, name) for p, th, name in running if p.poll() is not None), None)
            if finished is None:
                time.sleep(0.05)  # polling child processes, not synchronising with a flight
                continue
            reap(finished)

    drain()
    if later and progress.error is None:
        # then the groups that call the others' kernels, in children too: a fresh process loads their
        # callees from the cache as machine code and compiles its own code only (~5 s); where a callee was
        # compiled in this process its code is linked as LLVM IR and optimised again (the core's: ~40 s)
        pending.extend(later)
        drain()
    progress.finished = True
    return progress


def on_each_compiled(module_names: Sequence[str], callback: Callable[[str], None]) -> None:
    """Call ``callback("module.name")`` in this process each time numba finishes compiling
    one of these modules' kernels (a cache load is not a compile and is not reported)."""
    from numba.core import event

    mods = set(module_names)

    class _Listener(event.Listener):
        def on_start(self, ev):
            pass

        def on_end(self, ev):
            d = (ev.data or {}).get("dispatcher")
            f = getattr(d, "py_func", None)
            if f is not None and f.__module__ in mods:
                callback(f"{f.__module__}.{f.__name__}")

    event.register("numba:compile", _Listener())


def say_progress(name: str, cold: Sequence[str], say: Callable[[str], None], every_s: float = 1.0) -> None:
    """On a cold start, say so now and then report the in-process compile of ``cold``'s kernels
    at most every ``every_s`` (for a process that compiles its few kernels itself: the SITL)."""
    if not cold:
        return
    todo, done, last = set(cold), set(), [time.monotonic()]
    say(f"{name}: compiling flight kernels, first start only ({len(todo)} kernels)")

    def each(kernel: str) -> None:
        if kernel in todo:
            done.add(kernel)
            now = time.monotonic()
            if now - last[0] >= every_s or len(done) == len(todo):
                last[0] = now
                say(f"{name}:   {len(done)}/{len(todo)} kernels compiled")

    on_each_compiled(sorted({k.rsplit(".", 1)[0] for k in todo}), each)


def _child(group: str) -> int:
    """Compile one group, printing ``compiled MODULE.NAME`` as each of its kernels is done."""
    g = GROUPS[group]
    on_each_compiled(g.modules, lambda k: print(f"compiled {k}", flush=True))
    run_warm_up(g)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m mav6.kernels",
                                description="Compile the flight kernels into numba's cache (first start only).")
    p.add_argument("--group", choices=sorted(GROUPS), help=argparse.SUPPRESS)
    p.add_argument("--side", choices=("autopilot", "sitl", "all"), default="all",
                   help="which process's kernels (default all)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 2, help="processes at a time (default: cores)")
    args = p.parse_args(argv)
    if args.group:
        return _child(args.group)
    groups = {"autopilot": AUTOPILOT, "sitl": SITL, "all": ALL}[args.side]
    t0 = time.monotonic()
    cold = cold_kernels(groups)
    if not cold:
        print(f"flight kernels: all cached ({args.side})", file=sys.stderr)
        return 0
    print(f"compiling flight kernels, first start only: {len(cold)} kernels, {args.jobs} at a time",
          file=sys.stderr, flush=True)
    shown = [-1]

    def show(pr: Progress) -> None:
        if pr.done != shown[0]:
            shown[0] = pr.done
            print(f"  {pr.line()}", file=sys.stderr, flush=True)

    # the autopilot's two groups: one here, one in a child (as the autopilot does); else children only
    prog = compile_groups(groups, args.jobs, on_kernel=show, here="core" if args.side == "autopilot" else None)
    if prog.error:
        print(f"flight kernels: {prog.error}", file=sys.stderr)
        return 1
    print(f"flight kernels compiled in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
