"""scenekb conventions for the reference Python MQI client (swiplserver).

swiplserver (shipped with Debian's swi-prolog-nox) talks to scenekbd
unchanged; this module only fills in where the daemon is and its password,
the same way the `scenekb` CLI does:

    SCENEKB_PORT (7474), SCENEKB_UNIX, SCENEKB_PASSWORD, SCENEKB_PASSWORD_FILE

    from scenekb_client import connect, query
    print(query("on(X, Y)"))                 # [{'X': 'b', 'Y': 'c'}] / [] when false
    with connect() as mqi, mqi.create_thread() as t:
        t.query_async("on(X, Y)", find_all=False)
        print(t.query_async_result())

swiplserver connects to 127.0.0.1 only over TCP (or to a Unix socket), so
there is no host option; use the C++ client or the CLI for remote hosts.
"""
import os

DEFAULT_PORT = 7474


def connection_settings(port=None, unix_socket=None, password=None, password_file=None):
    """The (port, unix_socket, password) to use: arguments, then environment, then defaults."""
    if unix_socket is None:
        unix_socket = os.environ.get("SCENEKB_UNIX") or None
    if port is None:
        port = int(os.environ.get("SCENEKB_PORT") or DEFAULT_PORT)
    if password is None:
        password_file = password_file or None
        if password_file is None and "SCENEKB_PASSWORD" in os.environ:
            password = os.environ["SCENEKB_PASSWORD"]
        else:
            password_file = password_file or os.environ.get("SCENEKB_PASSWORD_FILE")
            if password_file:
                with open(password_file) as f:
                    password = f.readline().rstrip("\r\n")
    if password is None:
        raise ValueError("no password: pass one or set SCENEKB_PASSWORD / SCENEKB_PASSWORD_FILE")
    return port, unix_socket, password


def connect(port=None, unix_socket=None, password=None, password_file=None, query_timeout_seconds=None):
    """A swiplserver.PrologMQI attached to a running scenekbd (never launches one)."""
    from swiplserver import PrologMQI
    port, unix_socket, password = connection_settings(port, unix_socket, password, password_file)
    if unix_socket:
        return PrologMQI(launch_mqi=False, unix_domain_socket=unix_socket, password=password,
                         query_timeout_seconds=query_timeout_seconds)
    return PrologMQI(launch_mqi=False, port=port, password=password,
                     query_timeout_seconds=query_timeout_seconds)


def query(goal, timeout_seconds=None, **settings):
    """All solutions of goal as a list of dicts ([] when it fails, [{}] for true)."""
    with connect(**settings) as mqi, mqi.create_thread() as thread:
        result = thread.query(goal, query_timeout_seconds=timeout_seconds)
    if result is False:
        return []
    if result is True:
        return [{}]
    return [answer if isinstance(answer, dict) else {} for answer in result]
