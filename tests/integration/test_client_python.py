"""client/python/scenekb_client.py (swiplserver with scenekb's settings)
against a stock library(mqi) server."""
import os
import sys
import tempfile

SOURCE_DIR = os.environ.get("SCENEKB_SOURCE_DIR",
                            os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, os.path.join(SOURCE_DIR, "tests", "client"))
sys.path.insert(0, os.path.join(SOURCE_DIR, "client", "python"))
import client_support as cs  # noqa: E402
import scenekb_client  # noqa: E402


def main():
    c = cs.Checker()
    with cs.StockMqi() as srv:
        os.environ["SCENEKB_PORT"] = str(srv.port)
        os.environ["SCENEKB_PASSWORD"] = srv.password
        c.eq("query from env", scenekb_client.query("member(X, [a, 1])"), [{"X": "a"}, {"X": 1}])
        c.eq("false", scenekb_client.query("fail"), [])
        c.eq("true", scenekb_client.query("true"), [{}])
        del os.environ["SCENEKB_PASSWORD"]
        with tempfile.NamedTemporaryFile("w", delete=False) as f:
            f.write(srv.password + "\n")
        os.environ["SCENEKB_PASSWORD_FILE"] = f.name
        c.eq("password file", scenekb_client.query("X = ok"), [{"X": "ok"}])
        os.unlink(f.name)
        del os.environ["SCENEKB_PASSWORD_FILE"]
        try:
            scenekb_client.query("true")
            c.true("no password is an error", False, "no exception")
        except ValueError:
            c.true("no password is an error", True)
        with scenekb_client.connect(password=srv.password) as mqi, mqi.create_thread() as t:
            t.query_async("member(X, [p, q])", find_all=False)
            c.eq("async one at a time", [t.query_async_result(), t.query_async_result()],
                 [[{"X": "p"}], [{"X": "q"}]])
    c.finish()


if __name__ == "__main__":
    main()
