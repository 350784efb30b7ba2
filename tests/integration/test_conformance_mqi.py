"""SWI-Prolog's own MQI conformance suite (test_prologserver.py, shipped with
Debian's swi-prolog packages) against scenekbd with the admin role, the way
the suite runs against an existing server: launchServer=False, port and
password given.

Skipped, because they need the client to launch the server process itself
(launch_mqi=True / output_file_name=...), which an existing server cannot
satisfy (they fail the same way against a stock mqi_start server):
"""
import os
import signal
import sys
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon  # noqa: E402

SKIPPED = {
    "test_unix_domain_socket_embedded": "launches its own server (launch_mqi=True)",
    "test_debugging_options": "needs output_file_name, which swiplserver only allows when it "
                              "launches the server",
    "test_write_output_to_file_in_embedded_mode": "needs output_file_name (launches the server)",
    # Not a test of the server the client talks to: it starts further stock
    # library(mqi) servers *inside* the served Prolog process and stops them
    # with mqi_stop/1. In scenekbd Prolog is embedded with --signals=false
    # (the daemon keeps its own signal handlers), and mqi_stop/1 cannot
    # interrupt the stock server thread blocked in accept(), so its port stays
    # taken (eaddrinuse). Stock swipl has signals on.
    "test_server_options_and_shutdown_slow": "runs stock mqi_start/mqi_stop inside the daemon; "
                                             "mqi_stop cannot interrupt accept() with "
                                             "--signals=false",
}
__doc__ += "".join(f"\n  {name}: {why}" for name, why in SKIPPED.items())


def find_suite():
    candidates = [os.environ.get("SWIPL_MQI_TEST_DIR", "")]
    home = os.environ.get("SWIPL_HOME", "/usr/lib/swi-prolog")
    candidates += [os.path.join(home, "test", "packages", "mqi", "python"),
                   "/usr/lib/swi-prolog/test/packages/mqi/python"]
    for d in candidates:
        if d and os.path.exists(os.path.join(d, "test_prologserver.py")):
            return d
    return None


def wait_for_no_swipl(seconds=30):
    """The suite's tearDown fails a test when the machine's count of swipl
    processes (pgrep swipl) differs from its setUp's: a swipl left exiting by
    an earlier test (ctest runs this one alone) would fail the first test.
    Waits until none runs, or `seconds`."""
    import subprocess
    import time
    deadline = time.time() + seconds
    while time.time() < deadline:
        if subprocess.run(["pgrep", "swipl"], capture_output=True).returncode != 0:
            return
        time.sleep(0.5)
    print("note: swipl processes still running; the suite's process counts may differ")


def main():
    suite_dir = find_suite()
    if suite_dir is None:
        print("SKIP: test_prologserver.py not installed (swi-prolog test files)")
        return 0
    sys.path.insert(0, suite_dir)
    import test_prologserver as t  # noqa: E402
    wait_for_no_swipl()

    with ScenekbDaemon(admin=True, args=["--admin-engines", "32"]) as daemon:
        names = unittest.TestLoader().getTestCaseNames(t.TestPrologMQI)
        suite = unittest.TestSuite()
        for name in names:
            if name in SKIPPED:
                print(f"skipped {name}: {SKIPPED[name]}")
                continue
            suite.addTest(t.ParametrizedTestCase.parametrize(
                t.TestPrologMQI, test_item_name=name, launchServer=False,
                serverPort=daemon.port, password=daemon.admin_password))
        result = unittest.TextTestRunner(verbosity=2).run(suite)
        if not daemon.alive():
            print("scenekbd died:\n" + daemon.log())
            return 1
    return 0 if result.wasSuccessful() else 1


# The suite runs in a child process with a deadline. It passes in ~40 s. In
# session 1, 1 of ~5 runs under load hung inside
# test_multiple_serial_connections (a fresh admin connection got no answer to
# `true`). Races found and fixed since in the dedicated admin workers
# (server/src/engine_pool.cpp, server.cpp): a job queued just after a goal
# thread ended was never answered (heartbeats forever); the Asio thread
# joined a worker while its engine was still being destroyed; engines were
# counted until a 500 ms reaper ran, so quick reconnects got
# max_admin_engines, after which the stock client's __del__ spins on the
# closed socket. tests/integration/stress_admin_connections.py drives these
# paths. The deadline and the one retry on a fresh daemon stay as a guard: a
# hang is still reported loudly (HANG) with the output so far.
SUITE_DEADLINE_S = 240


def supervise():
    import subprocess
    for attempt in (1, 2):
        # Own process group, so a hung attempt is killed with its daemon.
        proc = subprocess.Popen([sys.executable, "-u", __file__, "--inner"],
                                start_new_session=True)
        try:
            return proc.wait(timeout=SUITE_DEADLINE_S)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            print(f"HANG: the conformance suite did not finish in {SUITE_DEADLINE_S} s "
                  f"(attempt {attempt}); see the last test started above", flush=True)
    return 1


if __name__ == "__main__":
    if "--inner" in sys.argv:
        sys.exit(main())
    sys.exit(supervise())
