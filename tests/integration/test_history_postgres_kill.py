"""kill -9 during commits at random points into a fleet's PostgreSQL history
(issue 17): the rounds of test_history_store_kill (a replay killed 4 times at
random moments, each time restarted on the store; no committed step lost, every
state_at/2, stamp/2 and holds/3 answer as the generator says) against a real
PostgreSQL server started by the test (test_history_postgres.Cluster), as
--history URL --robot k. After each kill the robot's rows are checked for what
a torn commit would leave: a fact with two open intervals, intervals of one
fact that overlap, a step without its stamp row.
Skipped (exit 77) as test_history_postgres is. Everything started is stopped by pid.
"""
import os
import random
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from test_history_postgres import fleet_test  # noqa: E402
from test_history_store_kill import kill_rounds  # noqa: E402

CHECKS = {
    "facts with two open intervals":
        "SELECT count(*) FROM (SELECT key FROM intervals WHERE robot = 'k' AND until_step IS NULL "
        "GROUP BY key HAVING count(*) > 1) s",
    "overlapping intervals of one fact":
        "SELECT count(*) FROM (SELECT from_step, lag(until_step) OVER w AS prev_until, "
        "row_number() OVER w AS n FROM intervals WHERE robot = 'k' "
        "WINDOW w AS (PARTITION BY key ORDER BY from_step)) s "
        "WHERE n > 1 AND (prev_until IS NULL OR from_step < prev_until)",
    "intervals opened at a step without its stamp":
        "SELECT count(*) FROM intervals i WHERE robot = 'k' AND NOT EXISTS "
        "(SELECT 1 FROM steps s WHERE s.robot = 'k' AND s.step = i.from_step)",
}


def run(cluster, work, check):
    rng = random.Random(int(os.environ.get("SCENEKB_TEST_SEED", "17")))

    def inspect():
        problems = [f"{n} {what}" for what, sql in CHECKS.items()
                    if (n := int(cluster.psql("fleet", sql))) != 0]
        return problems, int(cluster.psql("fleet", "SELECT max(step) FROM steps WHERE robot = 'k'"))
    inputs = os.path.join(work, "in")
    os.makedirs(inputs)
    want, open_ = kill_rounds(check, rng, inputs, ["--history", cluster.url("fleet"), "--robot", "k"],
                              inspect)
    check(len(want) > 10, f"the rounds closed {len(want)} intervals of on(a,b)")


def main():
    fleet_test("scenekb_integ_pgkill_", run)


if __name__ == "__main__":
    main()
