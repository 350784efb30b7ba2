#!/usr/bin/env python3
"""The paper's blocks-world failure case, against a live scenekbd.

Three cubes: one stacked on another, a third free on the table (in
examples/facts/blocks.facts: b on c, a free; with the perception pipeline on
examples/scenes/tabletop_blocks.json the same scene, with the ids perception
gives, e.g. unknown_2 on unknown_3). Nothing here knows the ids: they are
read from the KB. Once some on(Top, Bottom) holds, a planner checks the
preconditions of stack(Free, Top) in the KB, "executes" it, the action fails
(the robot's world, not the planner, decides that), the failure is recorded
with executed(stack(Free, Top), T, failure), and state_at(T, Facts) prints
the execution context: the premise of the paper's hypothesis (1),
   clear(b) ∧ on_table(c) ∧ on(b,c) ∧ red(a) ∧ green(b) ∧ yellow(c) ∧ cube(a..c)
   ⇒ fails(stack(a,b)).

Uses only the reference MQI client, swiplserver (Debian's swi-prolog-nox).
Run through run.sh, or directly:  blocks_world.py PORT READ_PW WRITE_PW
"""
import sys
import time

from swiplserver import PrologMQI

# A stacked pair and a third object, free and on the support: the scene of
# the paper's failure case, whatever the objects are called.
SCENE_GOAL = ("on(Top, Bottom), object(Free), Free \\== Top, Free \\== Bottom, "
              "clear(Free), (on_table(Free) ; on_ground(Free))")


def prolog_text(term):
    """MQI's JSON form of a term (swiplserver) back to compact Prolog text."""
    if isinstance(term, dict):
        return f"{term['functor']}({','.join(prolog_text(a) for a in term['args'])})"
    if isinstance(term, list):
        return "[" + ",".join(prolog_text(a) for a in term) + "]"
    return str(term)


def wait_for(thread, goal, timeout_s):
    """Polls `goal` until it succeeds (the daemon may still be replaying or
    perceiving); returns its first answer, or None."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        answer = thread.query(goal)
        if answer is not False:
            return answer[0]
        time.sleep(0.1)
    return None


def run(port, read_password, write_password, out=sys.stdout, timeout_s=60.0):
    """Returns (action, step, context): the action recorded as failed, the
    step it was recorded at and the execution context (fact strings)."""
    with PrologMQI(launch_mqi=False, port=port, password=read_password) as mqi, \
            PrologMQI(launch_mqi=False, port=port, password=write_password) as mqi_w:
        with mqi.create_thread() as kb, mqi_w.create_thread() as kb_w:
            scene = wait_for(kb, SCENE_GOAL, timeout_s)
            if scene is None:
                objects = kb.query("findall(O, object(O), Os)")[0]["Os"]
                raise RuntimeError(f"no stacked pair and free object in {timeout_s:.0f} s "
                                   f"(objects believed: {objects})")
            top, bottom, free = scene["Top"], scene["Bottom"], scene["Free"]
            now = kb.query("now(T)")[0]["T"]
            print(f"step {now}: on({top}, {bottom}) holds, {free} is free", file=out)
            action = f"stack({free}, {top})"
            ok = kb.query(f"can({action})")
            print(f"planner: can({action}) -> {'yes' if ok else 'no'}", file=out)
            # The robot tries; in the paper's scenario the action fails.
            outcome = "failure"
            kb_w.query(f"record_executed({action}, {now}, {outcome})")
            print(f"recorded executed({action}, {now}, {outcome})", file=out)
            rec = kb.query(f"executed({action}, T, O)")
            assert rec and rec[0]["O"] == outcome, rec
            # The execution context: every belief at step T, as Prolog text.
            answer = kb.query(f"state_at({now}, Facts)")
            context = sorted(prolog_text(f) for f in answer[0]["Facts"])
            print(f"execution context at step {now}:", file=out)
            for fact in context:
                print(f"  {fact}", file=out)
            return action, now, context


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    try:
        run(int(sys.argv[1]), sys.argv[2], sys.argv[3])
    except RuntimeError as e:
        sys.exit(f"blocks_world: {e}")
