"""Signal handling that cannot deadlock (issue 25): every SIGINT/SIGTERM handler of the nodes and the
orchestrator takes no lock, is re-entrant and idempotent, and every node kind exits cleanly under
random bursts of SIGINT and SIGTERM at random moments of start-up, run and close.

The deterministic tests run each handler in a child process with a watchdog (a deadlock there is a
failure here, not a hung suite): once re-entered at every call it makes (a profile hook calls the
handler again at each call event inside it, as a second signal arriving at that moment would), and
once from a real signal while every lock of its stop object is held. The recorder's old handler
(``threading.Event.set()``) deadlocks in both, on its second entry or on its own lock.

The stress test (``test_signal_bursts``) starts every node kind as a process and sends each a burst
of 1-6 signals (random kinds and gaps, some back to back) at a random moment from 0 to 4 s after
its start (importing, starting ROS, running; 8 s for the alignment node, 10 s for the learner, 12 s
for the orchestrator, which start more slowly), and a second burst while it closes: each must exit
within :data:`EXIT_TIMEOUT_S` with no traceback, a recorder's bag and summary whole, a learner's
results and checkpoint readable, an orchestrator's results.json whole and every child of it gone.
The default suite runs :data:`ROUNDS` rounds (MAXDT_SIGNAL_ROUNDS); ``-m signal_stress`` runs
:data:`STRESS_ROUNDS` (MAXDT_SIGNAL_STRESS_ROUNDS), 200 bursts per node kind (the issue's goal);
MAXDT_SIGNAL_KINDS=recorder,learner,... limits either to those kinds (MAXDT_SIGNAL_SEED: the long
variant's seed).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: rounds in the default suite (each: one burst pair per node kind)
ROUNDS = int(os.environ.get("MAXDT_SIGNAL_ROUNDS", "2"))
#: rounds of the long variant (pytest -m signal_stress): 2 bursts each, 200 bursts per node kind
STRESS_ROUNDS = int(os.environ.get("MAXDT_SIGNAL_STRESS_ROUNDS", "100"))
#: a process still alive this long after its last signal hangs
EXIT_TIMEOUT_S = 40.0


# --------------------------------------------------------------------------- deterministic races

_REENTER = r'''
import signal, sys, threading, os

def reenter_at_every_call(handler, signum, calls):
    """Run handler(signum) with a second entry of it at each call event inside it (a profile hook
    runs untraced, so the nested entry runs to its end, as a second signal's handler would)."""
    state = {"active": False, "nested": 0}

    def prof(frame, event, arg):
        if state["active"] and event in ("call", "c_call") and state["nested"] < 200:
            state["active"] = False
            state["nested"] += 1
            try:
                calls(lambda: handler(signum, None))
            finally:
                state["active"] = True

    sys.setprofile(prof)
    state["active"] = True
    try:
        calls(lambda: handler(signum, None))
    finally:
        state["active"] = False
        sys.setprofile(None)
    return state["nested"]

def plain(f):
    f()

def hold_locks_and_signal(stop, signum):
    """Every lock reachable from ``stop``'s attributes held while a real signal arrives."""
    held = []
    for lock in list(vars(stop).values()):  # (a Condition's acquire is its lock's)
        if hasattr(lock, "acquire") and hasattr(lock, "release"):
            lock.acquire()
            held.append(lock)
    os.kill(os.getpid(), signum)
    for _ in range(1000):  # a few bytecodes: the handler runs at the next one
        pass
    for lock in reversed(held):
        lock.release()
    return len(held)
'''


def _run_child(body: str, timeout: float = 30.0) -> str:
    """Run ``body`` (after the helpers above) in a fresh interpreter; a hang is a failure."""
    code = _REENTER + textwrap.dedent(body)
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                             cwd=REPO)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the handler deadlocked (no exit within {timeout:g} s): {exc.stdout!r} {exc.stderr!r}")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    return out.stdout


def _recorder_stop_object() -> str:
    # the stop object the recorder's main() hands run_node, whatever its type
    return r'''
from maxdt_ros.ros.nodes import recorder, _STOP
captured = {}
def fake_run_node(factory, args, *, prog, stop_event=None, **kw):
    captured["stop"] = stop_event
    return 0
recorder.run_node = fake_run_node
recorder.main([])
stop = captured["stop"]
assert stop is not None and not stop.is_set()
'''


def test_the_recorders_stop_handler_re_entered_at_every_call_finishes():
    out = _run_child(_recorder_stop_object() + r'''
_STOP.install(stop)
n = reenter_at_every_call(_STOP._handler, signal.SIGTERM, plain)
assert stop.is_set()
n2 = reenter_at_every_call(_STOP._handler, signal.SIGINT, plain)  # and again, already set
assert stop.is_set()
print("nested", n, n2)
''')
    assert out.startswith("nested"), out


def test_a_signal_while_the_recorders_stop_object_is_locked_sets_it():
    out = _run_child(_recorder_stop_object() + r'''
_STOP.install(stop)
held = hold_locks_and_signal(stop, signal.SIGTERM)
assert stop.is_set()
held += hold_locks_and_signal(stop, signal.SIGINT)
assert stop.is_set()
print("held", held)
''')
    assert out.startswith("held"), out


def test_the_orchestrators_handler_re_entered_at_every_call_finishes_and_stops_once():
    out = _run_child(r'''
from maxdt_ros.ros.orchestrator.processes import Stop, StopSignals
s = StopSignals()
for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM):
    reenter_at_every_call(s.handler, sig, plain)
assert s.signum == signal.SIGTERM, s.signum  # the first one decides
try:
    s.check()
except Stop:
    print("stop", s.count)
''')
    assert out.startswith("stop"), out


def test_the_deferred_handler_raises_once_per_interruption_and_never_during_its_clean_up():
    out = _run_child(r'''
from maxdt_ros.ros import nodes
d = nodes._DeferredSignals()

# a plain entry raises
try:
    d._handler(signal.SIGINT, None)
    raise SystemExit("no KeyboardInterrupt")
except KeyboardInterrupt:
    # ... and a second signal while that interruption is being handled only records (at every
    # call inside it too): no second KeyboardInterrupt out of a clean-up
    reenter_at_every_call(d._handler, signal.SIGTERM, plain)
    d._handler(signal.SIGINT, None)

# inside a critical section: held back (however many, re-entered anywhere), raised once at its end
raised = 0
try:
    with d:
        reenter_at_every_call(d._handler, signal.SIGTERM, plain)
        d._handler(signal.SIGINT, None)
except KeyboardInterrupt:
    raised += 1
assert raised == 1 and d.pending is None

# a burst whose entries nest: exactly one KeyboardInterrupt comes out
def burst():
    try:
        reenter_at_every_call(d._handler, signal.SIGINT, plain)
    except KeyboardInterrupt:
        return 1
    return 0
assert burst() == 1

# once run_node closes the node: recorded, never raised
d.closing = True
reenter_at_every_call(d._handler, signal.SIGINT, plain)
d._handler(signal.SIGTERM, None)
print("ok", d.count, d.received)
''')
    assert out.startswith("ok"), out


def test_a_threading_event_is_refused_as_a_stop_event():
    from maxdt_ros.ros.nodes import _StopSignals

    import threading

    with pytest.raises(TypeError, match="StopFlag"):
        _StopSignals().install(threading.Event())


def test_stop_flag_wait_returns_when_set_and_times_out_otherwise():
    import threading

    from maxdt_ros.ros.nodes import StopFlag

    f = StopFlag()
    t0 = time.monotonic()
    assert f.wait(0.2) is False and time.monotonic() - t0 >= 0.19
    threading.Timer(0.1, f.set).start()
    assert f.wait(10.0) is True


# --------------------------------------------------------------------------------- the stress test

def _policy_file(tmp: Path) -> Path:
    """A cart-pole policy file the controller starts with (any finite gains)."""
    import yaml

    path = tmp / "policy.yaml"
    path.write_text(yaml.safe_dump({"system": "cart_pole", "theta": [0.0, 0.0, 0.0, 0.0, 0.0]}))
    return path


def _recorder_ok(out: Path) -> str | None:
    """What is wrong with a stopped recorder's output (None: whole, or never created)."""
    summary = out / "recording.json"
    if not out.exists() or not any(out.iterdir()):
        return None  # interrupted before it wrote anything
    if not summary.exists():
        return f"{out}: a bag without recording.json"
    rec = json.loads(summary.read_text())
    if not (rec["clean_exit"] is True and rec["messages"] == rec["flushed_messages"]):
        return f"{summary}: {rec}"
    from maxdt_ros.bags.info import bag_info

    info = bag_info(out, trajectories=False)
    if info["messages"] != rec["messages"]:
        return f"{out}: the bag reads back {info['messages']} messages, recording.json says {rec['messages']}"
    return None


def _json_ok(*paths: Path) -> str | None:
    for p in paths:
        if p.exists():
            try:
                json.loads(p.read_text())
            except ValueError as exc:
                return f"{p}: not whole: {exc}"
    return None


class _Kind:
    """One node kind of the stress test: how to start it and what to check once it exited."""

    def __init__(self, name: str, start, check=lambda i: None, first_s: float = 4.0, ok_codes=(0,)) -> None:
        self.name, self.start, self.check, self.first_s, self.ok_codes = name, start, check, first_s, ok_codes


def _kinds(tmp: Path, env: dict) -> list[_Kind]:
    from maxdt_ros.ros.process import NodeProcess, node_command

    def node(exe, label, **kw):
        return NodeProcess(label, node_command(exe, **kw), env=env, log_path=tmp / f"{label}.log", node=True)

    policy = None

    def controller(i):
        nonlocal policy
        if policy is None:
            from maxdt_ros.core.policy import LinearGaussianPolicy
            from maxdt_ros.core.policy_file import save_policy

            policy = save_policy(tmp / "policy.json", LinearGaussianPolicy([[0.0]] * 5, 1.0), system="cart_pole")
        return node("controller", f"controller_{i}", namespace=f"/k{i}",
                    parameters={"policy_file": str(policy), "joints": ["cart", "pole"]})

    def orchestrator(i):
        from ros_util import experiment_file, orchestrator_command, own_domain_env

        path = experiment_file(tmp, f"stress{i}", timeouts={"startup": 60, "step": 10, "run": 120})
        return NodeProcess(f"orchestrator_{i}", orchestrator_command(path, "--out", tmp / f"runs{i}", "--record"),
                           env=own_domain_env(), log_path=tmp / f"orchestrator_{i}.log")

    def orchestrator_check(i):
        import re

        from ros_util import processes_with_env, wait_gone

        runs = list((tmp / f"runs{i}").glob("*"))
        problems = []
        m = re.search(r"ROS_DOMAIN_ID (\d+)", (tmp / f"orchestrator_{i}.log").read_text(errors="replace"))
        if m:  # every child gone (a child of an orchestrator killed by a signal goes on PR_SET_PDEATHSIG)
            left = processes_with_env("ROS_DOMAIN_ID", m.group(1))
            try:
                wait_gone(left, 15.0, f"the children on ROS_DOMAIN_ID {m.group(1)}")
            except BaseException as exc:  # noqa: BLE001 - pytest.fail's exception: reported with the rest
                problems.append(str(exc))
        for run in runs:
            bad = _json_ok(run / "results.json")
            if bad:
                problems.append(bad)
            for log in (run / "logs").glob("*.log"):
                if "Traceback" in log.read_text(errors="replace"):
                    problems.append(f"{log}: a traceback:\n{log.read_text(errors='replace')[-2000:]}")
            bag = run / "bag"
            if bag.exists():
                bad = _recorder_ok(bag)
                if bad:
                    problems.append(bad)
        return "; ".join(problems) or None

    return [
        _Kind("simulator_lockstep", lambda i: node("simulator", f"sim_ls_{i}", namespace=f"/ls{i}",
                                                   parameters={"system": "mass_spring_damper"})),
        _Kind("simulator_freerun", lambda i: node("simulator", f"sim_fr_{i}", namespace=f"/fr{i}",
                                                  parameters={"system": "cart_pole", "mode": "freerun"})),
        # drives the lock-step simulator of its round (which gets its own bursts: a learner may then
        # lose it, a clear one-line failure, exit 1)
        _Kind("learner", lambda i: node("learner", f"learner_{i}", namespace=f"/l{i}", parameters={
            "role": "source", "scenario": "sm_to_sm", "quick": True, "simulator": f"/ls{i}",
            "results_file": str(tmp / f"learner_{i}.json"), "checkpoint_file": str(tmp / f"ckpt_{i}.json")}),
            check=lambda i: _json_ok(tmp / f"learner_{i}.json", tmp / f"ckpt_{i}.json"), ok_codes=(0, 1),
            first_s=10.0),  # (it starts slowly: a shorter window hardly ever catches it running)
        _Kind("alignment", lambda i: node("alignment", f"alignment_{i}", namespace=f"/a{i}",
                                          params_file=REPO / "config" / "alignment.yaml"), first_s=8.0),
        _Kind("recorder", lambda i: node("recorder", f"recorder_{i}", parameters={"output": str(tmp / f"bag_{i}")}),
              check=lambda i: _recorder_ok(tmp / f"bag_{i}")),
        _Kind("controller", controller),
        _Kind("orchestrator", orchestrator, check=orchestrator_check, first_s=12.0, ok_codes=(0, 130)),
    ]


def _burst(proc, rng: random.Random) -> list[str]:
    """1-6 SIGINT/SIGTERM in a random order, 0-50 ms apart (a third back to back)."""
    sent = []
    for _ in range(rng.randint(1, 6)):
        sig = rng.choice((signal.SIGINT, signal.SIGTERM))
        try:
            os.kill(proc.pid, sig)  # the process itself (an orchestrator's children are in their own groups)
        except ProcessLookupError:
            break
        sent.append(sig.name[3:])
        if rng.random() > 0.33:
            time.sleep(rng.uniform(0.0, 0.05))
    return sent


def _phase(proc) -> str:
    text = proc.log_text()
    return "run" if "[INFO]" in text or "run " in text else "start-up"


def _wait_exit(proc, timeout: float) -> int | None:
    try:
        return proc.proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


def stress(tmp: Path, rounds: int, seed: int, kinds: list[str] | None = None) -> dict:
    """``rounds`` rounds: every kind started at once in one domain, each sent a burst at a random
    moment and a second one while it closes; returns the counts and every problem found."""
    import threading

    from maxdt_ros.ros.process import claim_domain, node_env

    rng = random.Random(seed)
    claim = claim_domain()
    env = node_env(claim.id, discovery_range="LOCALHOST")
    all_kinds = [k for k in _kinds(tmp, env) if kinds is None or k.name in kinds]
    stats = {k.name: {"bursts": 0, "signals": 0, "start-up": 0, "run": 0, "exit_codes": {}} for k in all_kinds}
    problems: list[str] = []
    lock = threading.Lock()

    def one(kind: _Kind, i: int, r: random.Random) -> None:
        proc = kind.start(i)
        try:
            # seeded random moments to signal at (the stress test's point), not waits for a state
            time.sleep(r.uniform(0.0, kind.first_s))
            phase = _phase(proc)
            sent = _burst(proc, r)
            time.sleep(r.uniform(0.0, 0.5))  # closing now (or still starting)
            sent += _burst(proc, r)
            rc = _wait_exit(proc, EXIT_TIMEOUT_S)
            text = proc.log_text()
            with lock:
                s = stats[kind.name]
                s["bursts"] += 2
                s["signals"] += len(sent)
                s[phase] += 1
                s["exit_codes"][str(rc)] = s["exit_codes"].get(str(rc), 0) + 1
                if rc in (-signal.SIGINT, -signal.SIGTERM) and not text.strip() and kind.name == "orchestrator" \
                        and not any((tmp / f"runs{i}").glob("*")):
                    # the default action, before the interpreter ran any of maxdt's code (its first
                    # tens of ms, as for any Python program a shell starts): nothing said, nothing made
                    s["killed_before_python"] = s.get("killed_before_python", 0) + 1
                elif rc is None:
                    problems.append(f"{kind.name} #{i} ({phase}, {' '.join(sent)}) still running "
                                    f"{EXIT_TIMEOUT_S:g} s after its last signal:\n{text[-2000:]}")
                elif rc not in kind.ok_codes:
                    problems.append(f"{kind.name} #{i} ({phase}, {' '.join(sent)}) exited {rc}:\n{text[-2000:]}")
                elif rc == 1 and "error:" not in text:
                    problems.append(f"{kind.name} #{i} exited {rc} without saying why:\n{text[-2000:]}")
                if "Traceback" in text:
                    problems.append(f"{kind.name} #{i} ({phase}, {' '.join(sent)}): a traceback:\n{text[-3000:]}")
            if rc is not None:
                bad = kind.check(i)
                if bad:
                    with lock:
                        problems.append(f"{kind.name} #{i} ({phase}, {' '.join(sent)}): {bad}")
        finally:
            if proc.alive():
                proc.stop(1.0, 1.0)
            proc.close_log()

    report = os.environ.get("MAXDT_SIGNAL_REPORT")  # the counts so far, rewritten after every round
    budget = float(os.environ.get("MAXDT_SIGNAL_MAX_S", "0") or 0)  # > 0: no new round after that long
    t0, done = time.monotonic(), 0
    try:
        for i in range(rounds):
            if budget and time.monotonic() - t0 > budget:
                break
            threads = [threading.Thread(target=one, args=(k, i, random.Random(rng.random()))) for k in all_kinds]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            done = i + 1
            if report:
                Path(report).write_text(json.dumps({"rounds": done, "seed": seed,
                                                    "wall_s": round(time.monotonic() - t0),
                                                    "kinds": stats, "problems": problems}, indent=1))
    finally:
        claim.release()
    return {"rounds": done, "rounds_asked": rounds, "seed": seed, "kinds": stats, "problems": problems}


def _assert_clean(result: dict) -> None:
    print("\n" + json.dumps({k: v for k, v in result.items() if k != "problems"}, indent=1))
    assert not result["problems"], "\n\n".join(result["problems"][:5])


def test_signal_bursts(tmp_path):
    """Every node kind, :data:`ROUNDS` rounds (the default suite): every process exits, no traceback,
    its files whole."""
    _assert_clean(stress(tmp_path, ROUNDS, seed=1000 + ROUNDS,
                         kinds=os.environ.get("MAXDT_SIGNAL_KINDS", "").split(",") if
                         os.environ.get("MAXDT_SIGNAL_KINDS") else None))


@pytest.mark.signal_stress
def test_signal_bursts_long(tmp_path, request):
    """:data:`STRESS_ROUNDS` rounds (2 bursts each) per node kind: ``pytest -m signal_stress`` (not
    in the default suite: about an hour on two loaded cores)."""
    if "signal_stress" not in (request.config.getoption("-m") or ""):
        pytest.skip("the long variant: pytest -m signal_stress")
    _assert_clean(stress(tmp_path, STRESS_ROUNDS, seed=int(os.environ.get("MAXDT_SIGNAL_SEED", "2000")),
                         kinds=os.environ.get("MAXDT_SIGNAL_KINDS", "").split(",") if
                         os.environ.get("MAXDT_SIGNAL_KINDS") else None))
