"""Benchmark of the hardware-in-the-loop stack: real-time timing, lock-step speed-up, real-time capacity.

Everything runs through the real stack: emulated LOCISS boards and bases
(sim_bus.emulators), one python-can bus per robot, one RobotDaemon per robot
(in this process unless said otherwise).  The machine is shared with other
work, so every figure is one measured run, printed with the load average;
timings are never asserted by the tests.

1. Real time, 4 robots (paper Fig. 16), twice: runtimes whose timer aligns to the
   LOCISS windows (``align_to_locis``, the default: each cycle runs about 2 ms
   after a window) and runtimes on a free timer (the phase between a window and
   the cycle that uses it is whatever the start-up left).  The LOCISS boards report
   on the simulator's own 200 ms clock.
   * cycle period jitter: |period - 200 ms| of each daemon's cycle starts, as the
     daemon measures it (p50 / p99 pooled over all robots' cycles); beside it the
     same seen from the simulator (heartbeat arrival intervals);
   * frame-to-command latency: the newest LOCISS window's arrival at the daemon ->
     the wheel command it sends (the daemon's own measure, each robot's first
     STARTUP_CYCLES decisions left out), and, seen from the simulator, LOCISS window
     sent -> wheel command received (after the start);
   * missed deadlines: daemon cycles that started more than 10 % of the period
     late (or skipped), heartbeats more than 1.5 periods apart, simulator ticks more
     than 20 % of a tick late.
2. Lock-step speed-up (simulated s per wall s, best of 3 runs): 4 robots (Fig. 16)
   and 16 robots (circle swap, 60 simulated s), in-process daemons over virtual
   buses; 4 robots also as ``locirl run`` processes over the socketcand gateway.
3. Real-time capacity: circle swaps of N robots for 10 simulated s, N = 4, 8, 16,
   24, 32, 40, 48, with aligned and with free runtime timers; a run passes with <= 1 % missed deadlines
   (all three kinds over all cycles and ticks).

Usage: ``python tools/bench_hil.py [--quick] [--controller rules|layered] [--out PATH]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_bus.families import circle_swap  # noqa: E402
from sim_bus.hil import HilOptions, run_hil  # noqa: E402
from sim_bus.scenario import load_scenario, resolve_scenario  # noqa: E402

#: latency samples of each robot's first decisions are dropped (the timer is still aligning),
#: and of its last ones (the simulator has stopped, the daemons run on until they are stopped)
STARTUP_CYCLES = 3
TEARDOWN_CYCLES = 2
TARGETS = {"rt4_jitter_p99_ms": 5.0, "rt4_latency_p99_ms": 2.0, "ls4_speedup": 20.0, "rt_capacity": 32}


def _controller(name: str | None) -> tuple[str, str | None]:
    tables = Path(__file__).resolve().parents[1] / "tables" / "default.lcrt"
    if name is None:
        name = "layered" if tables.exists() else "rules"
    return name, (str(tables) if name == "layered" else None)


def _pooled(daemons, name: str, skip: int = 0, tail: int = 0) -> np.ndarray:
    """Every robot's samples of one daemon timing series (s), the first ``skip`` and the last
    ``tail`` of each dropped."""
    out = []
    for d in daemons:
        samples = list(getattr(d.stats, name)._recent)  # RunningStats keeps the last 1024
        out.extend(samples[skip : len(samples) - tail])
    return np.asarray(out)


def _pct(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q) * 1e3) if a.size else None


def realtime(scenario, controller, tables, align=True, settle=True, wall_follow=True, secoc=False):
    """One real-time run; deadlines: a daemon cycle starting > 10 % of its period late, a
    simulator tick > 20 % of a tick late, or heartbeats more than 1.5 periods apart.

    ``settle`` False: the layered controllers run each cycle's ranging update in the decision,
    before the wheel command (as the runtime did before commit 8e48050), instead of putting it off until the command
    is out (for comparison; the same decisions); ``wall_follow`` False: without wall following
    (for comparison)."""
    held = {}

    def started(sim, daemons):
        held["d"] = daemons.daemons
        for d in daemons.daemons:
            if not settle:
                d.controller.put_off_ranging = False
            if not wall_follow:
                d.controller.wall_follow = False

    res = run_hil(
        scenario,
        controller=controller,
        tables=tables,
        time_mode="realtime",
        config_overrides={"align_to_locis": align},
        on_started=started,
        options=HilOptions(secoc=secoc),
    )
    daemons = held["d"]
    t = res.timing
    period = scenario.params.cycle
    late = _pooled(daemons, "lateness")
    jitter = _pooled(daemons, "period_jitter")
    latency = _pooled(daemons, "latency", skip=STARTUP_CYCLES, tail=TEARDOWN_CYCLES)
    cost = _pooled(daemons, "cycle_cost")
    ticks_late = np.asarray(t.tick_lateness.values)
    missed_daemon = int((late > 0.1 * period).sum()) + sum(d.stats.missed_deadlines for d in daemons)
    missed_ticks = int((ticks_late > 0.2 * 0.05).sum())
    cycles = late.size
    total = cycles + ticks_late.size
    missed = missed_daemon + missed_ticks + t.missed_cycles
    return {
        "robots": len(scenario.robots),
        "sim_s": res.summary["sim_time"],
        "jitter_p50_ms": _pct(jitter, 50),
        "jitter_p99_ms": _pct(jitter, 99),
        "sim_jitter": t.period_jitter.summary(),
        "latency_p50_ms": _pct(latency, 50),
        "latency_p99_ms": _pct(latency, 99),
        "sim_latency": t.report_to_command.summary(),
        "cycle_cost_p99_ms": _pct(cost, 99),
        "tick_lateness": t.tick_lateness.summary(),
        "missed_daemon": missed_daemon,
        "missed_hb": t.missed_cycles,
        "late_ticks": missed_ticks,
        "missed_fraction": missed / total if total else None,
        "cycles": cycles,
        "ticks": int(ticks_late.size),
        "success": res.summary["success"],
        "collisions": res.summary["collisions"],
        "_latency": latency,
        "_jitter": jitter,
    }


def lockstep(scenario, controller, tables, repeats=3, **kw):
    """Best of ``repeats`` runs (the machine is shared; the median is kept beside it)."""
    runs = []
    for _ in range(repeats):
        res = run_hil(scenario, controller=controller, tables=tables, **kw)
        runs.append(res)
    walls = [r.summary["wall_time"] for r in runs]
    best = runs[int(np.argmin(walls))]
    s = best.summary
    wall = s["wall_time"]
    return {
        "robots": len(scenario.robots),
        "sim_s": s["sim_time"],
        "wall_s": wall,
        "speedup": s["sim_time"] / wall if wall else None,
        "median_speedup": s["sim_time"] / float(np.median(walls)),
        "step_response": best.timing.step_response.summary(),
        "success": s["success"],
        "collisions": s["collisions"],
        "timeouts": s["hil"]["timeouts"],
    }


def _f(v, fmt="{:.2f}"):
    return "-" if v is None else fmt.format(v)


def secoc_cost(fig16, controller, tables, quick, out) -> None:
    """SecOC off against on, side by side: bus load (the DBC, worst-case stuffing), decision
    latency in real time (runs interleaved off, on, off, on; samples pooled per setting) and
    lock-step speed (best of 3 each, interleaved)."""
    from drivers.busload import robot_load, total_bits_per_second
    from drivers.codec import Codec

    protocol = Codec().protocol
    events = {"GOAL_Set": 2, "GOAL_Clear": 2}  # one goal command (sent twice) per cycle, a burst
    out("SecOC cost: off against on (drivers.secoc: one 8-byte authenticator after each secured frame)")
    out(f"   {'':<22} {'frames/cycle':>12} {'kbit/s':>8} {'% of 500 kbit/s':>16}")
    load = {}
    for on in (False, True):
        for name, ev in (("cyclic", None), ("with a goal burst", events)):
            m = robot_load(protocol, cycle=0.2, secoc=on, events_per_cycle=ev)
            bits = total_bits_per_second(m)
            load[on, name] = bits
            frames = sum(x.frames_per_cycle for x in m)
            out(
                f"   {('on' if on else 'off') + ', ' + name:<22} {frames:>12.1f} {bits / 1e3:>8.1f} {bits / 5e3:>15.2f}"
            )
    out(f"   ratio on/off, cyclic: {load[True, 'cyclic'] / load[False, 'cyclic']:.2f}")
    rt_sc = dataclasses.replace(fig16, duration=4.0) if quick else fig16
    runs: dict[bool, list] = {False: [], True: []}
    for _ in range(1 if quick else 2):
        for on in (False, True):
            runs[on].append(realtime(rt_sc, controller, tables, True, secoc=on))
    out("   real time, 4 robots (Fig. 16), in-process daemons; pooled over the runs of each setting")
    out(
        f"   {'SecOC':<6} {'latency p50/p99 ms':>19} {'sim-side latency p50/p99 ms':>28} "
        f"{'cycle cost p99 ms':>18} {'missed':>7} {'success':>8}"
    )
    pooled = {}
    for on, rs in runs.items():
        lat = np.concatenate([r["_latency"] for r in rs])
        sim_p50 = float(np.mean([r["sim_latency"]["p50_ms"] for r in rs]))
        sim_p99 = float(np.max([r["sim_latency"]["p99_ms"] for r in rs]))
        cost = max(r["cycle_cost_p99_ms"] for r in rs)
        missed = sum(r["missed_daemon"] + r["missed_hb"] + r["late_ticks"] for r in rs)
        ok = all(r["success"] and r["collisions"] == 0 for r in rs)
        pooled[on] = (_pct(lat, 50), _pct(lat, 99), sim_p50, sim_p99)
        out(
            f"   {'on' if on else 'off':<6} {_f(_pct(lat, 50)):>9} / {_f(_pct(lat, 99)):<7} "
            f"{_f(sim_p50):>14} / {_f(sim_p99):<11} {_f(cost):>18} {missed:>7} {'yes' if ok else 'NO':>8}"
        )
    off, on = pooled[False], pooled[True]
    out(
        "   ratios on/off: daemon latency p50 "
        + " / ".join(_f(b / a if a and b else None) for a, b in zip(off, on))
        + " (daemon p50, p99, sim-side p50, p99)"
    )
    ls: dict[bool, list] = {False: [], True: []}
    for _ in range(1 if quick else 3):
        for s_on in (False, True):
            ls[s_on].append(lockstep(rt_sc, controller, tables, repeats=1, options=HilOptions(secoc=s_on)))
    best = {k: max(r["speedup"] for r in v) for k, v in ls.items()}
    out(
        f"   lock step, 4 robots (Fig. 16), best of {len(ls[False])}: speed-up off {best[False]:.1f}x, "
        f"on {best[True]:.1f}x, ratio on/off {best[True] / best[False]:.2f}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (a smoke test of the tool)")
    ap.add_argument("--controller", choices=("rules", "layered"))
    ap.add_argument("--out", default=None, help="default: tools/results/bench_hil.txt (--secoc: bench_secoc.txt)")
    ap.add_argument("--secoc", action="store_true", help="only the cost of SecOC: bus load, latency, lock-step speed")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = str(
            Path(__file__).resolve().parent / "results" / ("bench_secoc.txt" if args.secoc else "bench_hil.txt")
        )
    controller, tables = _controller(args.controller)
    fig16 = load_scenario(resolve_scenario("fig16"))
    quick = args.quick
    t_start = time.time()
    lines: list[str] = []

    def out(s=""):
        print(s, flush=True)
        lines.append(s)

    out(
        f"bench_hil  {time.strftime('%Y-%m-%d %H:%M:%S')}  python {platform.python_version()}  "
        f"{os.cpu_count()} CPUs  load {os.getloadavg()[0]:.2f}  controller {controller}"
    )
    out()
    if args.secoc:
        secoc_cost(fig16, controller, tables, quick, out)
        out(f"\nload at the end {os.getloadavg()[0]:.2f}; {time.time() - t_start:.0f} s")
        Path(args.out).write_text("\n".join(lines) + "\n")
        return 0

    # 1. real time, 4 robots
    rt_sc = dataclasses.replace(fig16, duration=4.0) if quick else fig16
    # the two aligned variants twice, interleaved (one run can catch a hiccup of the shared
    # machine); the figures pool both runs' samples
    runs = []
    for k in range(1 if quick else 2):
        runs.append((f"aligned to LOCISS, run {k + 1}", realtime(rt_sc, controller, tables, True)))
        runs.append((f"ranging before cmd, run {k + 1}", realtime(rt_sc, controller, tables, True, settle=False)))
        runs.append((f"no wall following, run {k + 1}", realtime(rt_sc, controller, tables, True, wall_follow=False)))
    runs.append(("free timer", realtime(rt_sc, controller, tables, False)))

    def pooled(prefix: str) -> dict:
        sel = [r for name, r in runs if name.startswith(prefix)]
        lat = np.concatenate([r.pop("_latency") for r in sel])
        jit = np.concatenate([r.pop("_jitter") for r in sel])
        return {
            "latency_p50_ms": _pct(lat, 50),
            "latency_p99_ms": _pct(lat, 99),
            "jitter_p50_ms": _pct(jit, 50),
            "jitter_p99_ms": _pct(jit, 99),
            "runs": len(sel),
        }

    aligned_pool, before_pool = pooled("aligned to LOCISS"), pooled("ranging before cmd")
    nofollow_pool = pooled("no wall following")
    for _, r in runs:
        r.pop("_latency", None)
        r.pop("_jitter", None)
    rt = dict(runs)
    out("1. real time, 4 robots (Fig. 16), in-process daemons, virtual buses")
    out(
        f"   {'runtime timer':<30} {'jitter p50/p99 ms':>18} {'latency p50/p99 ms':>19} "
        f"{'sim-side latency p50/p99':>25} {'missed (daemon/hb/tick)':>24} {'cycle cost p99':>15}"
    )
    for name, r in rt.items():
        sl = r["sim_latency"]
        out(
            f"   {name:<30} {_f(r['jitter_p50_ms']):>8} / {_f(r['jitter_p99_ms']):<7} "
            f"{_f(r['latency_p50_ms']):>8} / {_f(r['latency_p99_ms']):<8} "
            f"{_f(sl['p50_ms']):>12} / {_f(sl['p99_ms']):<10} "
            f"{r['missed_daemon']:>6}/{r['missed_hb']}/{r['late_ticks']} of {r['cycles']}+{r['ticks']:<5} "
            f"{_f(r['cycle_cost_p99_ms']):>10} ms"
        )
    for name, pool in (
        ("aligned, pooled", aligned_pool),
        ("ranging before cmd, pooled", before_pool),
        ("no wall following, pooled", nofollow_pool),
    ):
        out(
            f"   {name:<30} {_f(pool['jitter_p50_ms']):>8} / {_f(pool['jitter_p99_ms']):<7} "
            f"{_f(pool['latency_p50_ms']):>8} / {_f(pool['latency_p99_ms']):<8}"
        )
    sj = rt[next(n for n in rt if n.startswith("aligned to LOCISS"))]["sim_jitter"]
    out(
        f"   simulator-side period jitter (heartbeat intervals, aligned): p50 {_f(sj['p50_ms'])} ms, "
        f"p99 {_f(sj['p99_ms'])} ms"
    )
    out(
        "   'ranging before cmd': each decision runs its ranging update before the wheel command, as before "
        "commit 8e48050 (the default puts it off until the command is out); 'no wall following': the daemons "
        "without wall following (Fig. 16 gives no reflection: only its progress count runs); "
        "pooled: all runs' samples"
    )
    out()

    # 2. lock-step speed-up
    c16 = dataclasses.replace(circle_swap(16), duration=10.0 if quick else 60.0)
    ls = [
        ("4 robots, in-process", lockstep(fig16, controller, tables)),
        ("16 robots, in-process", lockstep(c16, controller, tables)),
        ("4 robots, processes/socketcand", lockstep(fig16, controller, tables, bus="socketcand", processes=True)),
    ]
    out("2. lock-step speed-up (simulated s per wall s; best of 3 runs, median beside it)")
    out(
        f"   {'case':<32} {'sim s':>7} {'wall s':>7} {'speed-up':>9} {'median':>7} "
        f"{'step response p50/p99 ms':>26} {'timeouts':>9}"
    )
    for name, r in ls:
        sr = r["step_response"]
        out(
            f"   {name:<32} {r['sim_s']:>7.1f} {r['wall_s']:>7.2f} {r['speedup']:>8.1f}x "
            f"{r['median_speedup']:>6.1f}x {_f(sr['p50_ms']):>12} / {_f(sr['p99_ms']):<11} {r['timeouts']:>9}"
        )
    out()

    # 3. real-time capacity, for both timer modes
    sizes = (4, 16, 32) if quick else (4, 8, 16, 24, 32, 40, 48)
    out(f"3. real-time capacity: circle swaps, {4 if quick else 10} simulated s each; pass = <= 1 % missed deadlines")
    out(
        f"   {'timer':<8} {'robots':>6} {'missed %':>9} {'daemon/hb/tick':>15} {'jitter p99 ms':>14} "
        f"{'latency p50/p99 ms':>19} {'tick late p99 ms':>17} {'pass':>5} {'load':>5}"
    )
    best = {}
    cap = []
    for align in (True, False):
        mode = "aligned" if align else "free"
        best[mode] = 0
        for n in sizes:
            sc = dataclasses.replace(circle_swap(n), duration=4.0 if quick else 10.0)
            r = realtime(sc, controller, tables, align)
            r.pop("_latency")
            r.pop("_jitter")
            ok = r["missed_fraction"] is not None and r["missed_fraction"] <= 0.01
            cap.append((mode, n, r, ok))
            if ok:
                best[mode] = n
            out(
                f"   {mode:<8} {n:>6} {100 * r['missed_fraction']:>8.2f}% "
                f"{r['missed_daemon']:>7}/{r['missed_hb']}/{r['late_ticks']:<5} "
                f"{_f(r['jitter_p99_ms']):>14} {_f(r['latency_p50_ms']):>9} / {_f(r['latency_p99_ms']):<7} "
                f"{_f(r['tick_lateness']['p99_ms']):>17} {'yes' if ok else 'no':>5} "
                f"{os.getloadavg()[0]:>5.2f}"
            )
            if not ok:
                break
    for mode, n in best.items():
        out(
            f"   most robots in real time with <= 1 % missed deadlines, {mode} timer: {n}"
            + (" (the largest size tried)" if n == sizes[-1] else "")
        )
    out()

    figures = {
        "rt4_jitter_p99_ms": aligned_pool["jitter_p99_ms"],
        "rt4_latency_p99_ms": aligned_pool["latency_p99_ms"],
        "ls4_speedup": ls[0][1]["speedup"],
        "rt_capacity": max(best.values()),
    }
    out("targets                               measured   target")
    out(f"   real time 4 robots jitter p99      {_f(figures['rt4_jitter_p99_ms']):>8} ms   <= 5 ms (aligned, pooled)")
    out(
        f"   real time 4 robots latency p99     {_f(figures['rt4_latency_p99_ms']):>8} ms   <= 2 ms "
        f"(aligned, pooled; ranging before the command: {_f(before_pool['latency_p99_ms'])} ms; "
        f"no wall following: {_f(nofollow_pool['latency_p99_ms'])} ms; "
        f"free timer: {_f(rt['free timer']['latency_p99_ms'])} ms)"
    )
    out(f"   lock-step speed-up, 4 robots       {_f(figures['ls4_speedup'], '{:.1f}'):>8} x    >= 20 x")
    out(
        f"   robots in real time                {max(best.values()):>8}      >= 32 "
        f"(aligned {best['aligned']}, free timer {best['free']})"
    )
    out(f"(total bench time {time.time() - t_start:.0f} s, load average now {os.getloadavg()[0]:.2f})")
    if not quick:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(lines) + "\n")
        Path(args.out).with_suffix(".json").write_text(
            json.dumps(
                {
                    "realtime4": rt,
                    "realtime4_pooled": {
                        "aligned": aligned_pool,
                        "ranging_before_cmd": before_pool,
                        "no_wall_following": nofollow_pool,
                    },
                    "lockstep": dict(ls),
                    "capacity": [(m, n, r) for m, n, r, _ in cap],
                    "figures": figures,
                },
                indent=1,
                default=str,
            )
            + "\n"
        )
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
