#!/usr/bin/env python3
"""The paper's blocks-world failure case, against a live scenekbd.

Three cubes a (red), b (green), c (yellow). Once on(b, c) holds, a planner
checks the preconditions of stack(a, b) in the KB, "executes" it, the action
fails (the robot's world, not the planner, decides that), the failure is
recorded with executed(stack(a,b), T, failure), and state_at(T, Facts)
prints the execution context: the premise of the paper's hypothesis (1),
   clear(b) ∧ on_table(c) ∧ on(b,c) ∧ red(a) ∧ green(b) ∧ yellow(c) ∧ cube(a..c)
   ⇒ fails(stack(a,b)).

Uses only the reference MQI client, swiplserver (Debian's swi-prolog-nox).
Run through run.sh, or directly:  blocks_world.py PORT READ_PW WRITE_PW
"""
import sys
import time

from swiplserver import PrologMQI


def prolog_text(term):
    """MQI's JSON form of a term (swiplserver) back to compact Prolog text."""
    if isinstance(term, dict):
        return f"{term['functor']}({','.join(prolog_text(a) for a in term['args'])})"
    if isinstance(term, list):
        return "[" + ",".join(prolog_text(a) for a in term) + "]"
    return str(term)


def wait_for(thread, goal, timeout_s=20.0):
    """Polls `goal` until it succeeds (the daemon may still be replaying)."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if thread.query(goal) is not False:
            return True
        time.sleep(0.1)
    return False


def run(port, read_password, write_password, out=sys.stdout):
    """Returns the execution context (list of fact strings) it printed."""
    with PrologMQI(launch_mqi=False, port=port, password=read_password) as mqi, \
            PrologMQI(launch_mqi=False, port=port, password=write_password) as mqi_w:
        with mqi.create_thread() as kb, mqi_w.create_thread() as kb_w:
            if not wait_for(kb, "on(b, c)"):
                raise RuntimeError("on(b, c) never became true")
            now = kb.query("now(T)")[0]["T"]
            print(f"step {now}: on(b, c) holds", file=out)
            ok = kb.query("can(stack(a, b))")
            print(f"planner: can(stack(a, b)) -> {'yes' if ok else 'no'}", file=out)
            # The robot tries; in the paper's scenario the action fails.
            outcome = "failure"
            kb_w.query(f"record_executed(stack(a, b), {now}, {outcome})")
            print(f"recorded executed(stack(a, b), {now}, {outcome})", file=out)
            rec = kb.query("executed(stack(a, b), T, O)")
            assert rec and rec[0]["O"] == outcome, rec
            # The execution context: every belief at step T, as Prolog text.
            answer = kb.query(f"state_at({now}, Facts)")
            context = sorted(prolog_text(f) for f in answer[0]["Facts"])
            print(f"execution context at step {now}:", file=out)
            for fact in context:
                print(f"  {fact}", file=out)
            return context


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    run(int(sys.argv[1]), sys.argv[2], sys.argv[3])
