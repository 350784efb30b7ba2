"""scenekbd --http: the live view in a real browser (headless Chromium from
Debian, driven by chromedriver through python3-selenium).

1. `scenekbd --source render:examples/scenes/blocks_stack.json --loop --http
   127.0.0.1:0`: a wrong password is refused (login form and ?token=), the
   write role's password too; the read password logs in; the belief table
   shows the objects of the renderer's truth (scenekb-render's truth.json of
   the same scene: one row per object, matched by position) and the
   relation list shows the truth's on/2 pairs (mapped to KB ids the same
   way); frames arrive with each believed object labelled on the overlay;
   the query box answers object(O) with the table's ids; a screenshot is
   written as an artifact.
2. `scenekbd --facts examples/facts/blocks.facts --rate 0.5` opened with
   /?token=PASSWORD: the page says there are no frames; it shows step 0's
   relations (from the facts file), then, without a reload, the step where
   b is on c; the slider moved to step 0 shows state_at(0): no on/2 and b
   on the table again, and back to live.

Skips (77) when chromium, chromedriver or python3-selenium is missing.
Artifacts: $SCENEKB_ARTIFACT_DIR (default: $SCENEKB_BINARY_DIR/test_artifacts,
else a temporary folder) gets live_view.png; SCENEKB_LIVE_VIEW_PNG=PATH also
writes the screenshot there, through pngquant when installed (how
docs/live_view.png was made).
"""
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import ScenekbDaemon, SOURCE_DIR, find_binary  # noqa: E402

SCENE = os.path.join(SOURCE_DIR, "examples", "scenes", "blocks_stack.json")
FACTS = os.path.join(SOURCE_DIR, "examples", "facts", "blocks.facts")
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
TIMEOUT = 60.0


def skip(why):
    print(f"SKIP: {why}")
    sys.exit(77)


try:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
except ImportError:
    skip("python3-selenium is not installed (apt-get install python3-selenium)")
if not os.path.exists(CHROMIUM) or not os.path.exists(CHROMEDRIVER):
    skip("chromium / chromium-driver are not installed (apt-get install chromium chromium-driver)")


def browser():
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1200,1000", "--force-device-scale-factor=1",
              "--no-first-run", "--disable-extensions", "--disable-background-networking"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def wait_for(what, pred, timeout=TIMEOUT):
    deadline = time.time() + timeout
    last = None
    while time.time() < deadline:
        try:
            last = pred()
            if last:
                return last
        except Exception as e:  # the DOM is being rewritten: try again
            last = e
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")


def http_url(daemon):
    m = wait_for("the daemon's 'live view on' line",
                 lambda: re.search(r"live view on (http://[0-9.]+:\d+/)", daemon.log()), 30)
    return m.group(1)


def rows(driver):
    """The belief table: KB id -> {column class: text} (read in one script, so
    a live update cannot rewrite the table half-way through)."""
    return driver.execute_script("""
        const out = {};
        for (const tr of document.querySelectorAll('#beliefs tbody tr')) {
          const cells = {};
          for (const td of tr.querySelectorAll('td')) cells[td.className.split(' ')[0]] = td.textContent;
          out[tr.dataset.object] = cells;
        }
        return out;""")


def relations(driver, name):
    got = driver.execute_script(
        "return [...document.querySelectorAll('#relations li')]"
        ".filter((li) => li.dataset.rel === arguments[0]).map((li) => li.dataset.args);", name)
    return sorted(tuple(a.split(",")) for a in got)


def login_refused(driver, url):
    body = driver.find_element(By.TAG_NAME, "body").text
    return ("wrong password" in body and driver.find_elements(By.ID, "password")
            and not driver.find_elements(By.ID, "beliefs"))


def log_in(driver, url, password):
    driver.get(url)
    box = wait_for("the login form", lambda: driver.find_element(By.ID, "password"))
    box.clear()
    box.send_keys(password)
    driver.find_element(By.ID, "login-button").click()


def run_goal(driver, goal):
    """Runs `goal` in the page's query box; the text of its answer."""
    box = driver.find_element(By.ID, "goal")
    box.clear()
    box.send_keys(goal)
    driver.find_element(By.ID, "run").click()
    head = "?- " + goal + ".\n"
    out = wait_for(f"the answer to {goal}", lambda: (
        lambda t: t if t.startswith(head) else None)(driver.find_element(By.ID, "answers").text))
    return out.split("\n\n")[0][len(head):]


def artifact_dir():
    d = os.environ.get("SCENEKB_ARTIFACT_DIR")
    if not d and os.environ.get("SCENEKB_BINARY_DIR"):
        d = os.path.join(os.environ["SCENEKB_BINARY_DIR"], "test_artifacts")
    if not d:
        d = tempfile.mkdtemp(prefix="scenekb_live_")
    os.makedirs(d, exist_ok=True)
    return d


def render_truth(tmp):
    out = os.path.join(tmp, "render")
    subprocess.run([find_binary("perception/scenekb-render"), SCENE, out, "--frames", "1"],
                   check=True, stdout=subprocess.DEVNULL)
    with open(os.path.join(out, "truth.json")) as f:
        return json.load(f)


def match_rows(truth, table):
    """truth id -> KB id, nearest position (x, y) first, within 4 cm."""
    pairs = []
    for obj in truth["objects"]:
        tx, ty = obj["position"][0], obj["position"][1]
        for kb_id, cells in table.items():
            pos = [float(v) for v in cells["position"].split(",")]
            pairs.append((math.hypot(pos[0] - tx, pos[1] - ty), obj["id"], kb_id))
    mapping, used = {}, set()
    for d, tid, kid in sorted(pairs):
        if d <= 0.04 and tid not in mapping and kid not in used:
            mapping[tid] = kid
            used.add(kid)
    return mapping


def readme_command():
    """The README's live-view command line, as a user types it, on a free port
    (the daemon helper adds --password-file and --listen itself)."""
    import shlex
    with open(os.path.join(SOURCE_DIR, "README.md")) as f:
        line = next(l for l in f if l.strip().startswith("build/server/scenekbd") and "--http" in l)
    argv = shlex.split(line)[1:]
    out = []
    i = 0
    while i < len(argv):
        if argv[i] == "--password-file":
            i += 2
            continue
        if argv[i] == "--http":
            out += ["--http", "127.0.0.1:0"]
            i += 2
            continue
        a = argv[i]
        if a.startswith("render:"):
            a = "render:" + os.path.join(SOURCE_DIR, a[len("render:"):])
        out.append(a)
        i += 1
    assert "render:" + SCENE in out, f"the README's command runs another scene: {line}"
    return out


def test_perception(driver, tmp):
    truth = render_truth(tmp)
    truth_on = [tuple(p) for p in truth["relations"]["on"]]
    assert truth_on, "the scene should stack something"
    with ScenekbDaemon(write=True, args=readme_command()) as d:
        url = http_url(d)
        # Refused: a wrong password, the write role's password, a wrong token.
        log_in(driver, url, "not-the-password")
        wait_for("'wrong password'", lambda: login_refused(driver, url))
        log_in(driver, url, d.write_password)
        wait_for("the write password refused", lambda: login_refused(driver, url))
        driver.get(url + "?token=" + d.write_password + "x")
        wait_for("a wrong token refused", lambda: login_refused(driver, url))
        print("refused: wrong password, write password, wrong token")

        log_in(driver, url, d.password)
        wait_for("the live page", lambda: driver.find_element(By.ID, "beliefs"))

        def settled():
            table = rows(driver)
            mapping = match_rows(truth, table)
            if len(table) != len(truth["objects"]) or len(mapping) != len(truth["objects"]):
                return None
            want = sorted((mapping[a], mapping[b]) for a, b in truth_on)
            return (table, mapping) if relations(driver, "on") == want else None

        table, mapping = wait_for("the truth's objects and on/2 in the page", settled)
        print(f"objects: {sorted(table)}; truth -> KB: {mapping}; on: {relations(driver, 'on')}")
        assert driver.find_element(By.ID, "no-frame").is_displayed() is False
        # Frames: each believed object labelled on the overlay.
        labels = wait_for("a frame with every object labelled", lambda: (
            lambda ids: ids if set(mapping.values()) <= ids else None)(
                {li.get_attribute("data-id") for li in
                 driver.find_elements(By.CSS_SELECTOR, "#overlay-labels li[data-id]")}))
        frames0 = int(driver.find_element(By.TAG_NAME, "body").get_attribute("data-frames"))
        assert frames0 >= 1
        print(f"frame overlay labels: {sorted(labels)}")
        # The query box, in the read role: a goal the role forbids, then object(O).
        out = run_goal(driver, "record_executed(stack(a, b), 0, success)")
        assert out.startswith("ERROR"), out
        out = run_goal(driver, "object(O)")
        got = set(re.findall(r"O = (\w+)", out))
        assert got == set(table), (got, set(table))
        print("query box: record_executed/3 refused in the read role; object(O) answered")
        time.sleep(0.5)
        shot = os.path.join(artifact_dir(), "live_view.png")
        driver.save_screenshot(shot)
        print(f"screenshot: {shot} ({os.path.getsize(shot)} bytes)")
        if os.environ.get("SCENEKB_LIVE_VIEW_PNG"):
            # For the README: fewer colours (pngquant, when installed) keep it small.
            dest = os.environ["SCENEKB_LIVE_VIEW_PNG"]
            if shutil.which("pngquant"):
                subprocess.run(["pngquant", "--force", "--quality", "40-80", "--output", dest, shot],
                               check=True)
            else:
                shutil.copyfile(shot, dest)
            print(f"README screenshot: {dest} ({os.path.getsize(dest)} bytes)")


def read_facts_steps():
    """The on/2 and on_table/1 facts of each step of blocks.facts (the input)."""
    text = re.sub(r"%[^\n]*", "", open(FACTS).read())
    steps = []
    for body in re.findall(r"step\([^,]+,\s*\[(.*?)\]\)\.", text, re.S):
        steps.append({
            "on": sorted(tuple(x.strip() for x in m.split(",")) for m in re.findall(r"\bon\(([^)]*)\)", body)),
            "on_table": sorted((x,) for x in re.findall(r"on_table\((\w+)\)", body)),
        })
    return steps


def test_facts(driver):
    steps = read_facts_steps()
    assert len(steps) >= 3 and not steps[0]["on"] and steps[-1]["on"], steps
    with ScenekbDaemon(facts=FACTS, rate=0.5, args=["--http", "127.0.0.1:0"]) as d:
        url = http_url(d)
        driver.get(url + "?token=" + d.password)
        wait_for("the live page", lambda: driver.find_element(By.ID, "beliefs"))
        wait_for("'no frames' shown", lambda: driver.find_element(By.ID, "no-frame").is_displayed())
        driver.execute_script("window.__scenekbNoReload = 42;")
        wait_for("step 0 or 1 in the page", lambda: relations(driver, "on_table") == steps[0]["on_table"])
        first = int(driver.find_element(By.TAG_NAME, "body").get_attribute("data-now"))
        wait_for("the stack, live", lambda: relations(driver, "on") == steps[-1]["on"])
        now = int(driver.find_element(By.TAG_NAME, "body").get_attribute("data-now"))
        assert driver.execute_script("return window.__scenekbNoReload;") == 42, "the page reloaded"
        assert now > first
        print(f"live: step {first} -> {now}, on = {relations(driver, 'on')}, no reload")
        # The timeline lists the change that made the stack.
        stacked = steps[-1]["on"][0]
        wait_for("the change in the timeline", lambda: any(
            f"+on({stacked[0]}, {stacked[1]})" in li.text
            for li in driver.find_elements(By.CSS_SELECTOR, "#timeline li")))
        # The slider at its first step: state_at(0).
        slider = driver.find_element(By.ID, "slider")
        slider.send_keys(Keys.HOME)
        wait_for("the past state", lambda: (
            driver.find_element(By.TAG_NAME, "body").get_attribute("data-view-step") == "0"
            and relations(driver, "on") == steps[0]["on"]
            and relations(driver, "on_table") == steps[0]["on_table"]))
        assert "past" in driver.find_element(By.ID, "mode").text
        print(f"slider at step 0: on = {relations(driver, 'on')}, on_table = {relations(driver, 'on_table')}")
        driver.find_element(By.ID, "live-button").click()
        wait_for("live again", lambda: relations(driver, "on") == steps[-1]["on"]
                 and driver.find_element(By.ID, "mode").text == "live")
        driver.get(url + "?token=wrong")
        wait_for("a wrong token refused", lambda: login_refused(driver, url))


def main():
    tmp = tempfile.mkdtemp(prefix="scenekb_live_test_")
    driver = browser()
    try:
        test_facts(driver)
        driver.delete_all_cookies()
        test_perception(driver, tmp)
    finally:
        driver.quit()
        shutil.rmtree(tmp, ignore_errors=True)
    print("test_live_view: OK")


if __name__ == "__main__":
    main()
