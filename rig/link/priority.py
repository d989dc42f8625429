"""Real-time priority for the processes that must run on time: the link process, the
emulator's board process (and, in the tests, peers that must act on time)."""

from __future__ import annotations

import os


def ask_for_priority(opt_out: str | None = "SOFTBEND_LINK_NO_RT") -> str:
    """Real-time round-robin at the lowest priority where permitted (root, CAP_SYS_NICE or
    an rtprio limit; the environment variable `opt_out` set to anything opts out), else the
    process's own priority. Returns what it got, in words.

    Measured on a loaded 2-core machine: a process at normal priority that sleeps 10 ms at
    a time woke more than 0.1 s late, and link processes wrote nothing for 0.6-1.1 s (the
    firmware vents at 0.5 s), while one at SCHED_RR never woke 0.1 s late. These processes
    sleep almost all the time (a few percent of a core), so they take little from others;
    the kernel's real-time throttling bounds them all the same. Threads inherit it."""
    if opt_out and os.environ.get(opt_out):
        return f"normal ({opt_out})"
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
        return "SCHED_RR 1"
    except (AttributeError, PermissionError, OSError):
        return "normal (no permission for real-time priority)"
