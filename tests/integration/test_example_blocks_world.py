"""examples/blocks_world against a real scenekbd: the planner's check, the
recorded failure and the execution context (the premise of the paper's
hypothesis (1)) come out of the live KB."""
import io
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon, SOURCE_DIR  # noqa: E402

sys.path.insert(0, os.path.join(SOURCE_DIR, "examples", "blocks_world"))
import blocks_world  # noqa: E402


def main():
    with ScenekbDaemon(facts="examples/facts/blocks.facts", write=True) as d:
        out = io.StringIO()
        action, _, context = blocks_world.run(d.port, d.password, d.write_password, out=out)
        assert action == "stack(a, b)", action  # read from the KB: b on c, a free
        text = out.getvalue()
        print(text)
        assert "can(stack(a, b)) -> yes" in text, text
        for fact in ["on(b,c)", "clear(b)", "on_table(c)", "color(a,red)", "color(b,green)",
                     "color(c,yellow)", "type(a,cube)"]:
            assert fact in context, (fact, context)
        for fact in ["clear(c)", "on_table(b)"]:
            assert fact not in context, (fact, context)
    print("1 passed, 0 failed")


if __name__ == "__main__":
    main()
