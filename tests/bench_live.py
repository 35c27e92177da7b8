"""Latency of a live trial with CommPlan at the protocol's 0.3 s wall-clock budget, measured
with a scripted participant in Debian's chromium:

    python tests/bench_live.py [--max-steps 400] [--json]

prints the step period (p50, p99), the robot's decision time in the planner process (p50, p99,
max), the decisions that missed their deadline, and key-press-to-screen latency measured in the
page (key down -> the hand drawn in its new cell: p50, p99). The protocol is hri2020-live's (the
0.3 s budget, the default activity durations): one CommPlan trial, no training. Timing depends on
the machine's load: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from browser import Experimenter, SessionProcess, chromium, play  # noqa: E402

from commplan_study.design.protocol import load_protocol  # noqa: E402


def protocol_text(max_steps: int) -> str:
    text = load_protocol("hri2020-live").raw.decode()  # resolved: every setting written out
    for key, value in (
        ("conditions", '["CommPlan"]'),
        ("training", "false"),
        ("repetitions", "1"),
        ("participants", "1"),
        ("max_steps", str(max_steps)),
    ):
        text, n = re.subn(rf"(?m)^{key} = [^#\n]*", f"{key} = {value}  ", text, count=1)
        assert n == 1, key
    return text


def run(max_steps: int = 400, screenshots: Path | None = None) -> dict:
    """The figures; with `screenshots`, also the participant's page with a robot message
    showing, the experimenter's page mid-trial and the questionnaire, as PNG files there."""
    from selenium.webdriver.common.by import By

    with tempfile.TemporaryDirectory(prefix="commplan-bench-live-") as tmp:
        tmp = os.environ.get("COMMPLAN_BENCH_LIVE_DIR") or tmp  # to look at the log afterwards
        proto = Path(tmp) / "live.toml"
        proto.write_text(protocol_text(max_steps))
        s = SessionProcess(proto, Path(tmp) / "S")
        d = None
        try:
            p_url, e_url = s.urls()
            d = chromium()
            d.get(p_url)
            ex = Experimenter(e_url)
            ex.wait_until(lambda x: x.phase.get("phase") == "consent", timeout=60)
            d.find_element(By.ID, "agree").click()
            d.find_element(By.ID, "consent-submit").click()
            ex.wait_until(lambda x: x.phase.get("phase") == "demographics")
            for name, value in (("age_group", "Prefer not to say"), ("robot_experience", "Never")):
                d.find_element(By.CSS_SELECTOR, f'input[name="{name}"][value="{value}"]').click()
            d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()
            ex.wait_until(
                lambda x: x.status.get("planner_ready") and x.status.get("phase") == "trial",
                timeout=300,
            )
            watcher = None
            if screenshots is not None:
                screenshots.mkdir(parents=True, exist_ok=True)
                watcher = chromium()
                watcher.set_window_size(1100, 1250)
                watcher.get(e_url)
            shot = {}

            def done() -> bool:
                if screenshots is not None:
                    banner = d.find_element(By.ID, "banner")
                    if "message" not in shot and banner.is_displayed():
                        d.save_screenshot(str(screenshots / "participant-trial-message.png"))
                        shot["message"] = banner.text
                    if "experimenter" not in shot and ex.step >= 60:
                        watcher.save_screenshot(str(screenshots / "experimenter-trial.png"))
                        shot["experimenter"] = True
                    ex.poll(0)
                return d.find_element(By.ID, "questionnaire").is_displayed()

            load0 = os.getloadavg()
            ex.command("start")
            play(d, until=done, on_ask=lambda text: "5")
            load1 = os.getloadavg()
            key_ms = d.execute_script("return window.commplanLatency")
            for j, item in enumerate(
                d.find_elements(By.CSS_SELECTOR, "#questionnaire-form tr")[1:]
            ):
                item.find_elements(By.CSS_SELECTOR, "input")[(j * 3) % 7].click()
            if screenshots is not None:
                d.execute_script("window.scrollTo(0, 0)")
                d.save_screenshot(str(screenshots / "questionnaire.png"))
                watcher.quit()
            d.find_element(By.CSS_SELECTOR, "#questionnaire-form button").click()
            ex.wait_until(lambda x: x.phase.get("phase") == "open-ended")
            d.find_element(By.CSS_SELECTOR, "#open-ended-form button").click()
            code, out = s.finish(timeout=120)
            assert code == 0, s.stderr()
        finally:
            if d is not None:
                d.quit()
            s.kill()
    trial = json.loads(out)["trials"][0]
    pct = lambda v, q: float(np.percentile(v, q)) if len(v) else None  # noqa: E731
    keys = (
        "steps",
        "completed",
        "n_robot_comm",
        "deadline_missed",
        "decision_p50_s",
        "decision_p99_s",
        "decision_max_s",
        "step_period_p50_s",
        "step_period_p99_s",
    )
    return {
        **{k: trial[k] for k in keys},
        "key_to_screen_n": len(key_ms),
        "key_to_screen_p50_ms": pct(key_ms, 50),
        "key_to_screen_p99_ms": pct(key_ms, 99),
        "loadavg_before": load0,
        "loadavg_after": load1,
        "cores": os.cpu_count(),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-steps", type=int, default=400)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--screenshots", type=Path, default=None, help="also save screenshots of the pages here"
    )
    args = ap.parse_args()
    r = run(args.max_steps, args.screenshots)
    if args.json:
        print(json.dumps(r))
    else:
        for k, v in r.items():
            print(f"{k:>22}: {v:.4f}" if isinstance(v, float) else f"{k:>22}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
