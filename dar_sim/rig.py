"""The emulated rig closed in one process, on a simulated clock: no ROS, no pty.

    python -m dar_sim.rig --filter observer --delay-ms 1-8       # one run, prints steady max |e| per phase

Per 1 ms tick: the host's frames reach the emulated myRIO
(:class:`~dar_sim.myrio.device.DeviceSession`), the plant advances with the
torque its duties produce, the device samples the encoders and answers, the
host (:class:`~dar_control.hardware.session.HostSession`, what the bridge node
runs) decodes and filters the state, and the controller and fault injector
answer it; that torque reaches the host ``delay`` ticks later (fixed, or drawn
per sample from a range: what the ROS hops and the bridge add). The same
objects as in ``dar-sim --plant myrio-emulator``, minus the wall clock, so a
run is deterministic and judges the estimator, protocol and torque map on
their own; the ROS session adds real timing on top.
"""
from __future__ import annotations

import argparse
import collections
import sys
from dataclasses import dataclass

import numpy as np

from dar_control.analysis.run import RunData
from dar_control.hardware.bridge_core import Actuator
from dar_control.hardware.session import FEEDBACK_FILTERS, HostSession, SessionConfig

from .myrio.device import DeviceSession
from .scenario import RunOptions, Scenario, build_scenario

_MS = 1_000_000


@dataclass(frozen=True)
class RigResult:
    run: RunData          # true plant angles against the reference, at the controller's samples
    delay_ms: tuple[int, int]
    feedback_filter: str


def run_rig(scn: Scenario, feedback_filter: str = "observer", delay_ms: tuple[int, int] = (2, 2),
            seed: int = 0, encoder_cpr: int = 4096, merge: float = 0.0) -> RigResult:
    """Drive ``scn``'s path through the emulated rig; ``delay_ms`` = (min, max)
    ticks between a state and its torque reaching the host (order kept);
    ``merge``: the share of torques that never reach the host, replaced by the
    next one (what a newest-only reader does with efforts that arrive closer
    together than it takes them; the myRIO holds the previous duty)."""
    lo, hi = int(delay_ms[0]), int(delay_ms[1])
    if not 0 <= lo <= hi:
        raise ValueError(f"delay_ms = {delay_ms} must be 0 <= min <= max")
    if not 0.0 <= merge < 1.0:
        raise ValueError(f"merge = {merge} must be in [0, 1)")
    rng = np.random.default_rng(seed)
    plant, ctrl, inj, traj = scn.make_plant(), scn.make_controller(), scn.make_injector(), scn.trajectory
    act, dev = Actuator(), DeviceSession(encoder_cpr=encoder_cpr)
    samples: list = []
    host = HostSession(SessionConfig(feedback_filter=feedback_filter), Actuator(), on_sample=samples.append,
                       accel_model=scn.make_model().forward_dynamics if feedback_filter == "observer" else None)
    n = scn.steps
    rec = {k: np.zeros((n, 4)) for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref", "cmd", "applied",
                                         "U_hat", "s", "sat")}
    now, tick, k = 10 * _MS, 0, 0
    host.opened(now)
    pipe: collections.deque = collections.deque()      # (due tick, torque)
    while k < n and tick < n + 10_000:
        tick += 1
        now += _MS
        t = now * 1e-9
        for frame in host.take_output():
            dev.receive(frame, t)
        if dev.outputs_live:
            plant.step(act.applied(dev.duties, plant.qdot), scn.dt)
        counts = tuple(int(c) for c in act.calibration.q_to_counts(plant.q))
        samples.clear()
        host.receive(b"".join(dev.tick(t, counts, t)), now)
        host.poll(now)
        if host.configured and not host.enabled:
            host.set_enabled(True, now)
        for s in samples:
            if k >= n:
                break
            tp = k * scn.dt
            q_d, qd_d, qdd_d = traj.sample(tp)
            tau = ctrl.step(s.position, s.velocity, q_d, qd_d, qdd_d, scn.dt)
            applied = inj.apply(tp, s.position, s.velocity, tau)[0]
            for key, val in (("q", plant.q), ("qdot", plant.qdot), ("q_ref", q_d), ("qdot_ref", qd_d),
                             ("qddot_ref", qdd_d), ("cmd", tau), ("applied", applied), ("U_hat", ctrl.last.U_hat),
                             ("s", ctrl.last.s), ("sat", ctrl.last.saturated)):
                rec[key][k] = val
            due = tick + int(rng.integers(lo, hi + 1))
            if not (merge and rng.random() < merge):
                pipe.append((max(due, pipe[-1][0]) if pipe else due, applied.copy()))
            k += 1
        while pipe and pipe[0][0] <= tick:
            host.set_torque(pipe.popleft()[1], now)
    m = slice(0, k)
    run = RunData(t=np.arange(k) * scn.dt, q=rec["q"][m], qdot=rec["qdot"][m], q_ref=rec["q_ref"][m],
                  qdot_ref=rec["qdot_ref"][m], qddot_ref=rec["qddot_ref"][m], torque_cmd=rec["cmd"][m],
                  torque_applied=rec["applied"][m], U_hat=rec["U_hat"][m], s=rec["s"][m], saturated=rec["sat"][m],
                  segments=tuple(tuple(p) for p in traj.phases),
                  fault_onsets=tuple(sorted({f.onset for f in scn.faults})),
                  meta=scn.describe() | {"rig": {"feedback_filter": feedback_filter, "delay_ms": [lo, hi], "merge": merge}})
    return RigResult(run, (lo, hi), feedback_filter)


def _delay(text: str) -> tuple[int, int]:
    lo, _, hi = text.partition("-")
    return int(lo), int(hi or lo)


def main(argv: list[str] | None = None) -> int:
    from dar_control.analysis.metrics import run_metrics
    ap = argparse.ArgumentParser(prog="python -m dar_sim.rig", description=__doc__.split("\n\n")[0])
    ap.add_argument("--filter", choices=FEEDBACK_FILTERS, default="observer", help="the bridge's feedback filter")
    ap.add_argument("--delay-ms", type=_delay, default=(2, 2), help="state -> torque delay, N or MIN-MAX [ms]")
    ap.add_argument("--duration", type=float, default=None, help="seconds of the path (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--merge", type=float, default=0.0,
                    help="share of torques merged into the next one, never sent [0, 1) (default: %(default)s)")
    a = ap.parse_args(argv)
    res = run_rig(build_scenario(RunOptions(duration=a.duration)), a.filter, a.delay_ms, a.seed, merge=a.merge)
    m = run_metrics(res.run)

    def rounded(xs, nd=3):                  # a figure the run does not define is None
        return [None if x is None else round(x, nd) for x in xs]

    for ph in ("phase1", "phase2"):
        f = m["phases"].get(ph)
        if f and f.get("steady_window_s"):
            print(f"{ph} steady max |e| over the last {f['steady_window_s'][1] - f['steady_window_s'][0]:g} s [deg]: "
                  f"{rounded(f['steady_max_error_deg'])}, residual p-p [deg]: {rounded(f['residual_p2p_deg'])}")
    print(f"fault deviation [deg]: {rounded(m['fault_deviation_deg'])}, "
          f"torque TV [N m]: {rounded(m['torque_total_variation'], 0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
