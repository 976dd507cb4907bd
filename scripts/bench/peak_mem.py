#!/usr/bin/env python3
"""Runs a command and writes the peak memory of its whole process tree to OUT (JSON):
`peak_pss_mb`, the largest sum over the command and its descendants of each process's
proportional set size (shared pages split between the processes that map them, so worker
processes forked from one parent are not counted twice), sampled every 20 ms from
/proc/PID/smaps_rollup; and `peak_rss_mb`, the same for the resident set size.
Reading smaps every 20 ms slows the command it watches (the ACT benchmarks' steps took a third
or more longer under it on a 2-core machine), so the benchmark scripts time their rounds
without it.
Usage: peak_mem.py OUT -- COMMAND [ARG ...]   (the command's output passes through; its exit
status is ours)."""
import json
import os
import subprocess
import sys
import time


def tree(root):
    kids = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        kids.setdefault(ppid, []).append(int(pid))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return out


def usage(pids):
    pss = rss = 0
    for p in pids:
        try:
            with open(f"/proc/{p}/smaps_rollup") as f:
                for line in f:
                    if line.startswith("Pss:"):
                        pss += int(line.split()[1])
                    elif line.startswith("Rss:"):
                        rss += int(line.split()[1])
        except OSError:
            pass
    return pss, rss


out, sep, cmd = sys.argv[1], sys.argv[2], sys.argv[3:]
assert sep == "--" and cmd, __doc__
proc = subprocess.Popen(cmd)
peak_pss = peak_rss = 0
while proc.poll() is None:
    pss, rss = usage(tree(proc.pid))
    peak_pss, peak_rss = max(peak_pss, pss), max(peak_rss, rss)
    time.sleep(0.02)
with open(out, "w") as f:
    json.dump({"peak_pss_mb": peak_pss / 1024, "peak_rss_mb": peak_rss / 1024}, f)
sys.exit(proc.returncode)
