"""A whole session with a person as a lab runs it, played in Debian's chromium, with a crash:

    python tests/lab_session.py --out DIR [--protocol hri2020-live] [--repetitions R]
                                [--max-steps M] [--kill-trial K] [--pause-trial P] [--json]

Her page and the experimenter's page each in a chromium window of 1280 x 800, opened once and
never reloaded: consent, demographics, every trial started with the experimenter's Start button
and played by a scripted participant with the keys (`browser.play`), the questionnaires and the
open-ended survey. In trial P the experimenter pauses for 4 s (Pause, then Resume on her page);
in the middle of trial K the session is killed (SIGKILL) and the same command started again;
both pages reconnect by themselves. Screenshots under DIR: the experimenter's page
after trial 1 and after the restart, hers after the restart. Then the figures the trial logs
themselves give (their `wall` clock and `timing` summaries): the step period (p50, p99, max) over
every step that was not paused, the pauses and reloads, missed planner deadlines, decision times
and key-to-screen latency. `--repetitions` and `--max-steps` shorten the built-in protocol (the
full hri2020-live session takes about 18 minutes); the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from browser import SessionProcess, chromium, free_port, play  # noqa: E402

from commplan_study.design.protocol import resolve  # noqa: E402
from commplan_study.log import read_trial  # noqa: E402


def protocol_text(name: str, repetitions: int | None, max_steps: int | None) -> str:
    text = resolve(name).read_text()  # a built-in name or a file
    for key, value in (("repetitions", repetitions), ("max_steps", max_steps)):
        if value is not None:
            text, n = re.subn(rf"(?m)^{key} = [^#\n]*", f"{key} = {value}  ", text, count=1)
            assert n == 1, key
    return text


def js(d, script):
    return d.execute_script(f"return {script}")


def wait(d, script, timeout=300.0, what=""):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = js(d, script)
        if v:
            return v
        time.sleep(0.1)
    raise RuntimeError(f"{what or script}: not so after {timeout} s")


def whole_page(d, path: Path) -> None:
    """A PNG of the whole page, below the fold too (what scrolling shows), beside the screenshot
    of the window (what she or the experimenter sees at once)."""
    import base64

    size = d.execute_cdp_cmd("Page.getLayoutMetrics", {})["cssContentSize"]
    shot = d.execute_cdp_cmd(
        "Page.captureScreenshot",
        {
            "format": "png",
            "captureBeyondViewport": True,
            "clip": {"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1},
        },
    )
    path.write_bytes(base64.b64decode(shot["data"]))


def visible(d, section: str) -> bool:
    return bool(js(d, f"!document.getElementById('{section}').hidden"))


PAUSE_S = 4.0  # the experimenter's pause (the issue's: a 4 s pause was invisible in the log)


def run(
    out: Path,
    protocol: str,
    repetitions: int | None,
    max_steps: int | None,
    kill_trial: int,
    pause_trial: int = 2,
    seed: int = 0,
) -> dict:
    from selenium.webdriver.common.by import By

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)  # her answers
    proto = out / "protocol.toml"
    proto.write_text(protocol_text(protocol, repetitions, max_steps))
    study, port = out / "S", free_port()
    s = SessionProcess(proto, study, port=port)
    d = e = None
    said = {"restart": None}
    t0 = time.monotonic()
    try:
        p_url, e_url = s.urls()
        d, e = chromium(), chromium()
        d.get(p_url)
        e.get(e_url)
        killed = False
        while True:
            if visible(d, "done"):
                break
            if visible(d, "consent"):
                time.sleep(0.5)  # she reads the briefing
                d.find_element(By.ID, "agree").click()
                d.find_element(By.ID, "consent-submit").click()
                wait(d, "document.getElementById('consent').hidden", 30)
            elif visible(d, "demographics"):
                for name, value in (
                    ("age_group", "25-34"),
                    ("robot_experience", "Never"),
                    ("gender", "Prefer not to say"),
                ):
                    d.find_element(
                        By.CSS_SELECTOR, f'input[name="{name}"][value="{value}"]'
                    ).click()
                d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()
                wait(d, "document.getElementById('demographics').hidden", 30)
            elif visible(d, "wait"):
                wait(e, "!document.getElementById('start').disabled", what="Start enabled")
                n_done = js(
                    e,
                    "[...document.querySelectorAll('#results tr td:first-child')]"
                    ".filter((c) => /^\\d+$/.test(c.textContent)).length",
                )
                if n_done == 1 and not (out / "experimenter-after-trial-1.png").exists():
                    e.save_screenshot(str(out / "experimenter-after-trial-1.png"))
                    whole_page(e, out / "experimenter-after-trial-1-whole-page.png")
                e.find_element(By.ID, "start").click()
                wait(d, "!document.getElementById('trial').hidden", 30)
                position = js(d, "phase.round")
                if position == kill_trial and not killed:
                    wait(d, "state && state.step >= 30", 120)

                    def kill_now() -> bool:
                        return js(d, "state && state.step >= 60")

                    play(d, until=kill_now, on_ask=lambda text: str(rng.integers(1, 6)))
                    time.sleep(0.6)  # a flush of the partial log
                    s.kill()
                    killed = True
                    wait(
                        d,
                        "document.getElementById('overlay').textContent"
                        ".includes('Connection lost')",
                        10,
                    )
                    s = SessionProcess(proto, study, port=port)  # the same command again
                    assert s.urls() == (p_url, e_url), "new addresses after the restart"
                    wait(
                        d,
                        "document.getElementById('wait-title').textContent === 'Welcome back'"
                        " && !document.getElementById('wait').hidden",
                        60,
                    )
                    d.save_screenshot(str(out / "participant-after-restart.png"))
                    wait(e, "document.querySelector('#notices .notice')", 60)
                    e.save_screenshot(str(out / "experimenter-after-restart.png"))
                    whole_page(e, out / "experimenter-after-restart-whole-page.png")
                    said["restart"] = s.wait_for(
                        r"trial \d+/\d+ [^\n]*was interrupted[^\n]*"
                    ).group(0)
                    continue
                if position == pause_trial:  # the experimenter pauses it for 4 s, once
                    wait(d, "state && state.step >= 40", 120)
                    play(
                        d,
                        until=lambda: js(d, "state && state.step >= 60"),
                        on_ask=lambda text: str(rng.integers(1, 6)),
                    )
                    e.find_element(By.ID, "pause").click()
                    wait(
                        d,
                        "document.getElementById('overlay').textContent"
                        ".includes('Paused by the experimenter')",
                        10,
                    )
                    time.sleep(PAUSE_S)
                    e.find_element(By.ID, "resume").click()
                play(
                    d,
                    until=lambda: not visible(d, "trial"),
                    on_ask=lambda text: str(rng.integers(1, 6)),
                )
            elif visible(d, "questionnaire"):
                for row in d.find_elements(By.CSS_SELECTOR, "#questionnaire-form tr"):
                    radios = row.find_elements(By.CSS_SELECTOR, "input[type=radio]")
                    if radios:
                        radios[int(rng.integers(0, len(radios)))].click()
                d.find_element(By.CSS_SELECTOR, "#questionnaire-form button").click()
                wait(d, "document.getElementById('questionnaire').hidden", 30)
            elif visible(d, "open-ended"):
                d.find_element(By.CSS_SELECTOR, 'textarea[name="communication"]').send_keys(
                    "It talked now and then."
                )
                d.find_element(By.CSS_SELECTOR, "#open-ended-form button").click()
                wait(d, "document.getElementById('open-ended').hidden", 30)
            else:
                time.sleep(0.2)
        whole_page(e, out / "experimenter-at-the-end-whole-page.png")
        code, _ = s.finish(timeout=60)
    finally:
        for driver in (d, e):
            if driver is not None:
                driver.quit()
        s.kill()
    return figures(study, code, time.monotonic() - t0, said["restart"])


def figures(study: Path, code: int, wall_s: float, restart_line: str | None) -> dict:
    """What the logs say: every completed trial's steps, and the partial log of the killed one."""
    with sqlite3.connect(f"file:{study / 'study.sqlite'}?mode=ro", uri=True) as c:
        rows = c.execute(
            "SELECT position, condition, status, attempts, log_path FROM trials "
            "WHERE participant = 'P01' AND status = 'completed' "
            "ORDER BY position"
        ).fetchall()
    periods, trials, pauses, reloads, missed, decisions, paused_s = [], [], 0, 0, 0, [], 0.0
    for position, condition, status, attempts, log_path in rows:
        log = read_trial(study / log_path)
        t = log.summary["timing"]
        paused = {e["step"] for e in log.events if e["kind"] == "pause"}
        periods += [
            r["wall"]["period_s"] for r in log.records if r["step"] > 0 and r["step"] not in paused
        ]
        decisions += [
            r["planner"]["decision_s"] for r in log.records if "decision_s" in r["planner"]
        ]
        pauses += t["pauses"]["n"]
        paused_s += t["pauses"]["total_s"]
        reloads += t["page_reloads"]
        missed += t["deadline_missed"]
        trials.append(
            {
                "position": position,
                "condition": condition,
                "status": status,
                "attempts": attempts,
                "steps": log.summary["steps"],
                "completed": log.summary["completed"],
                "step_period_s": t["step_period_s"],
                "pauses": t["pauses"]["each"],
                "deadline_missed": t["deadline_missed"],
                "key_to_screen_ms": t["key_to_screen_ms"],
            }
        )
    partial = sorted((study / "logs").glob("*/.partial/*.mcap"))
    kept = [
        {"log": str(p.relative_to(study)), "steps": len(read_trial(p, verify=False).records)}
        for p in partial
    ]
    q = lambda v, k: round(float(np.percentile(v, k)), 4) if len(v) else None  # noqa: E731
    return {
        "exit_status": code,
        "wall_min": round(wall_s / 60, 1),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "steps": sum(t["steps"] for t in trials),
        "step_period_s": {
            "p50": q(periods, 50),
            "p99": q(periods, 99),
            "max": round(max(periods), 4) if periods else None,
        },
        "pauses": pauses,
        "paused_s": round(paused_s, 3),
        "page_reloads": reloads,
        "deadline_missed": missed,
        "decision_s": {"p50": q(decisions, 50), "p99": q(decisions, 99)},
        "restart_said": restart_line,
        "partial_logs": kept,
        "trials": trials,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="where the study and screenshots go")
    ap.add_argument("--protocol", default="hri2020-live")
    ap.add_argument("--repetitions", type=int, default=None, help="fewer repetitions: shorter")
    ap.add_argument("--max-steps", type=int, default=None, help="a shorter step limit")
    ap.add_argument("--kill-trial", type=int, default=3, help="the trial killed (SIGKILL) mid-way")
    ap.add_argument(
        "--pause-trial",
        type=int,
        default=2,
        help=f"the trial the experimenter pauses for {PAUSE_S:g} s (0: none)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    doc = run(
        args.out, args.protocol, args.repetitions, args.max_steps, args.kill_trial, args.pause_trial
    )
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        p, d = doc["step_period_s"], doc["decision_s"]
        print(
            f"{len(doc['trials'])} trials, {doc['steps']} steps in {doc['wall_min']} min "
            f"(load average {doc['load_average']}); exit status {doc['exit_status']}"
        )
        print(
            f"step period p50 {p['p50']} s, p99 {p['p99']} s, max {p['max']} s (unpaused "
            f"steps); {doc['pauses']} pause(s) ({doc['paused_s']} s), "
            f"{doc['page_reloads']} reload(s); "
            f"{doc['deadline_missed']} missed deadlines; decision p50 {d['p50']} s, "
            f"p99 {d['p99']} s"
        )
        print(f"after the restart: {doc['restart_said']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
