"""The results page of a replication: our Table 1 and tests beside the paper's, and the verdict
on each of the protocol's hypotheses (`design.hypotheses`: by default the paper's H1 and H2).

`results_document` gathers every number from the pipeline's outputs (the analysis's stats.json,
the trial logs, the model's held-out figures) into OUT/results/results.json; `render` turns that
document, and nothing else, into Markdown. The README's "Results" block is `render` of the
document in docs/ (`publish`), so no number on the page is typed by hand, and a test re-renders
the committed document and compares.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath

from commplan_study import __version__
from commplan_study.benchmarks.sweep import headroom_rows
from commplan_study.design.protocol import Protocol
from commplan_study.files import marked_block, publish_block, write_all
from commplan_study.runner.manifest import read_meta
from planner.communication import MESSAGE_KINDS

RESULTS_JSON = "results/results.json"
RESULTS_MD = "results/results.md"
FIGURE = "results/shared_reward.png"
#: the page's figures beside the shared reward's (in results/ with it): the analysis's task-time
#: figure, and the robot's messages per trial by kind beside the paper's (`messages_figure`)
MORE_FIGURES = {
    "task_time_s.png": "Task time per participant and condition",
    "messages.png": "Robot messages per trial by kind, beside the paper's",
}
ALPHA = 0.05
MEASURES = ("shared_reward", "task_time_s")
LABELS = {
    "shared_reward": "shared reward",
    "task_time_s": "task time (s)",
    "n_robot_comm": "robot communications / trial",
}

# Unhelkar, Li & Shah (HRI 2020), Table 1 (mean ± SE, N = 15) and Sec. 8's tests
PAPER_TABLE1 = {
    "Silent": {
        "shared_reward": (-292.2, 24.4),
        "task_time_s": (95.4, 4.0),
        "n_robot_comm": (0.0, 0.0),
    },
    "Hand-crafted": {
        "shared_reward": (-312.2, 19.5),
        "task_time_s": (98.7, 3.8),
        "n_robot_comm": (4.4, 0.1),
    },
    "CommPlan": {
        "shared_reward": (-236.4, 11.2),
        "task_time_s": (88.4, 2.8),
        "n_robot_comm": (5.4, 0.3),
    },
}
PAPER_TESTS = {
    "shared_reward": "Friedman chi-squared = 9.09, p = 0.01; Wilcoxon CommPlan vs "
    "Silent p < 0.05, CommPlan vs Hand-crafted p < 0.01",
    "task_time_s": "Friedman p = 0.11",
}

BEGIN, END = (
    "<!-- results: begin (written by `commplan-study replicate --update-readme`) -->",
    "<!-- results: end -->",
)


def message_counts(study: Path, logs: list[Path], kind_of: dict) -> dict:
    """Robot messages by kind (command, inform, ask), per condition, over the non-training
    trials; `kind_of`: the domain's message name -> kind (`Domain.message_kinds`)."""
    from commplan_study.log import read_trial

    out: dict[str, dict] = {}
    for path in logs:
        log = read_trial(path)
        meta = log.metadata
        if meta.get("training") or meta.get("condition") == "Silent":
            continue
        c = out.setdefault(meta["condition"], {"trials": 0, **{k: 0 for k in MESSAGE_KINDS}})
        c["trials"] += 1
        for rec in log.records:
            if rec["robot"]["message"] is not None:
                c[kind_of[rec["robot"]["message"]]] += 1
    return out


def reward_parts(logs: list[Path]) -> dict:
    """Where each condition's shared reward goes, per non-training trial on average: the task part
    (-1 a step, collisions), the communication part (Eq. 1 costs, commitment bonus and penalty)
    and the steps."""
    from commplan_study.log import read_trial

    sums: dict[str, list[float]] = {}
    for path in logs:
        log = read_trial(path)
        if log.metadata.get("training"):
            continue
        c = sums.setdefault(log.metadata["condition"], [0, 0.0, 0.0, 0])
        c[0] += 1
        c[1] += sum(r["reward"]["task"] for r in log.records)
        c[2] += sum(r["reward"]["comm"] for r in log.records)
        c[3] += len(log.records)
    return {
        c: {"trials": n, "task": t / n, "comm": m / n, "steps": k / n}
        for c, (n, t, m, k) in sums.items()
    }


def headroom(protocol: Protocol, logs: list[Path]) -> dict | None:
    """Her own pace (the robot parked at home: the domain's `her_own_pace`, with each trial's
    participant and seed) and, per condition, the steps above it (mean over the non-training
    trials, its 95 % t CI over the participants' means: two trials of one person are not
    independent) and the conflicts per trial (collisions, safety stops, occlusion stops,
    commitment penalties). None for a domain whose person has no pace of her own
    (`Domain.her_own_pace`)."""
    from commplan_study.assembly import assemble
    from commplan_study.benchmarks.counted import conflict_counts
    from commplan_study.log import read_trial

    a = assemble(protocol)
    her_own_pace = a.domain.her_own_pace
    task, cm = a.task, a.comm
    population = protocol.population()
    rows: dict[str, list] = {}
    paces = []
    for path in logs:
        log = read_trial(path)
        meta = log.metadata
        if meta.get("training"):
            continue
        k = int(str(meta["participant"]).lstrip("P"))
        pace = her_own_pace(
            task,
            cm,
            population.participant(protocol.study.seed, k),
            int(meta["seed"]),
            protocol.study.max_steps,
        )
        if pace is None:
            return None
        paces.append(pace)
        rows.setdefault(meta["condition"], []).append(
            (len(log.records), pace, conflict_counts(log.records), k)
        )
    out = {
        "n_trials": len(paces),
        "pace_steps": float(sum(paces) / len(paces)) if paces else None,
        "conditions": {},
    }
    for c, r in rows.items():
        out["conditions"][c] = {
            "steps": sum(x[0] for x in r) / len(r),
            "pace_steps": sum(x[1] for x in r) / len(r),
            "above_pace": clustered_ci([(x[3], x[0] - x[1]) for x in r]),
            **{name: sum(x[2][name] for x in r) / len(r) for name in r[0][2]},
        }
    return out


def clustered_ci(values: list[tuple[int, float]]) -> dict | None:
    """Mean and 95 % t CI of (person, value) pairs clustered by person: each person's mean is one
    observation (n: people), so repeated trials of one person do not narrow the interval. None
    with fewer than two people."""
    from commplan_study.benchmarks.sweep import mean_ci

    by_person: dict[int, list[float]] = {}
    for k, v in values:
        by_person.setdefault(k, []).append(v)
    if len(by_person) < 2:
        return None
    return mean_ci([sum(v) / len(v) for v in by_person.values()])


def analysis_dir(out: Path) -> Path:
    """OUT/study/results: where `analyze OUT/study` writes, so a pipeline has one results folder."""
    from analysis.tables import results_dir

    return results_dir(out / "study")


def smallest_holm_p(measure: dict) -> float:
    """The smallest Holm-adjusted p a pairwise test of `measure` can reach at its N: the exact
    signed-rank test's smallest two-sided p, 2 / 2^n (every difference of one sign), times the
    number of pairs (Holm multiplies the smallest p by it)."""
    rows = measure["pairwise"]
    n = max(r["n"] for r in rows)
    return min(1.0, len(rows) * 2.0 ** (1 - n))


def hypothesis(measure: dict, better: str, than: str, expected: str = "higher") -> dict:
    """H: `better`'s measure is higher (or, `expected` "lower", lower) than `than`'s, tested as
    the paper did: Friedman, then the pairwise Wilcoxon test, Holm-adjusted. `why` says the
    direction of the difference first, and when no Holm-adjusted test can reach ALPHA at this N,
    says so."""
    diff = measure["summary"][better]["mean"] - measure["summary"][than]["mean"]
    sign = 1 if expected == "higher" else -1  # the stated direction: a difference that way
    row = next(r for r in measure["pairwise"] if {r["a"], r["b"]} == {better, than})
    f_p, p_holm = measure["friedman"]["p"], row["p_holm"]
    side = "above" if diff > 0 else "below" if diff < 0 else "equal to"
    direction = f"{better} was {abs(diff):.1f} {side} {than}"
    if f_p is None or f_p >= ALPHA:
        verdict = "not supported"
        why = f"{direction}; Friedman p {_p_is(f_p)} >= {ALPHA}"
    elif p_holm < ALPHA and sign * diff > 0:
        verdict = "supported"
        why = f"{direction}; Friedman p {_p_is(f_p)}, Wilcoxon p (Holm) {_p_is(p_holm)}"
    elif p_holm < ALPHA:
        verdict = "contradicted"
        why = f"{direction}, significantly (Wilcoxon p (Holm) {_p_is(p_holm)})"
    else:
        verdict = "not supported"
        why = f"{direction}; Friedman p {_p_is(f_p)}, but Wilcoxon p (Holm) {_p_is(p_holm)} >= {ALPHA}"
    floor = smallest_holm_p(measure)
    if floor >= ALPHA:
        n = max(r["n"] for r in measure["pairwise"])
        why += (
            f"; at N = {n} no Holm-adjusted test can reach {ALPHA} (the smallest exact "
            f"Wilcoxon p is 2/2^{n} = {2.0 ** (1 - n):.3f}, x {len(measure['pairwise'])} "
            f"pairs = {floor:.3f})"
        )
    return {"better": better, "than": than, "difference": diff, "verdict": verdict, "why": why}


def _study_used_learned_model(out: Path) -> bool:
    """Whether the study's manifest records the sha256 of the model this pipeline learned."""
    from commplan_study.files import sha256_file

    learned = out / "model" / "interim_model.npz"
    return learned.is_file() and read_meta(out / "study").get("model_sha256") == sha256_file(
        learned
    )


def results_document(
    out: Path,
    protocol: Protocol,
    model_info: dict,
    study_info: dict,
    logs: list[Path],
    command: str = "commplan-study replicate",
    prediction: dict | None = None,
) -> dict:
    stats = json.loads((analysis_dir(out) / "stats.json").read_text())
    table1 = json.loads((analysis_dir(out) / "table1.json").read_text())
    comm = message_counts(out / "study", logs, protocol.domain.message_kinds())
    s = protocol.study
    return {
        "package_version": __version__,
        # the sha256 every log and the manifest carry: the study's own copy of the protocol
        # (resolved, with the learned model's path), not the built-in file it was made from
        "command": command,
        "protocol": {
            "name": s.name,
            "sha256": read_meta(out / "study")["protocol_sha256"],
            "source_sha256": protocol.sha256,
            "participants": s.participants,
            "repetitions": s.repetitions,
            "training": s.training,
            "seed": s.seed,
            "counterbalancing": s.counterbalancing,
            "planner": protocol.planner_settings(),
        },
        "n_participants": stats["n_participants"],
        "excluded": stats["excluded"],
        "measures": {m: stats["measures"][m] for m in MEASURES},
        "table1": table1,
        "messages": comm,
        "reward_parts": reward_parts(logs),
        "headroom": headroom(protocol, logs),
        "calibration": (
            None
            if protocol.settings.calibration is None or protocol.settings.calibration.result is None
            else protocol.settings.calibration.result.model_dump()
        ),
        "hypotheses": hypotheses_judged(protocol, stats),
        "model": {**model_info, "used_by_study": _study_used_learned_model(out)},
        "study": {k: study_info[k] for k in ("planned", "completed")},
        # the paper's figures, beside a study of its own task only (`Domain.paper_task`)
        "paper": {"table1": PAPER_TABLE1, "tests": PAPER_TESTS}
        if protocol.domain.paper_task
        else {"table1": {}, "tests": {m: "n/a, another task" for m in PAPER_TESTS}},
        "figures": [Path(FIGURE).name, *MORE_FIGURES],
        "confirmation": None if prediction is None else confirmation(prediction, table1),
    }


def hypotheses_judged(protocol: Protocol, stats: dict) -> dict:
    """The verdict on each of the protocol's hypotheses whose conditions were analysed, on the
    first measure it is judged on (an entry names its measure and direction only when they are
    not the paper's, shared reward higher, so the paper's hypotheses' entries are as before)."""
    from commplan_study.design.hypotheses import of_settings

    out = {}
    for h, hyp in of_settings(protocol.settings).items():
        (a, b), (m, direction) = hyp.conditions, next(iter(hyp.measures.items()))
        if not {a, b} <= set(stats["conditions"]) or m not in stats["measures"]:
            continue
        out[h] = hypothesis(stats["measures"][m], a, b, direction)
        if (m, direction) != ("shared_reward", "higher"):
            out[h] |= {"measure": m, "direction": direction}
    return out


def confirmation(record: dict, table1: dict) -> dict:
    """A confirmatory run's predictions (its prediction record) beside what it observed: per
    hypothesis the difference of the conditions' means over participants (the mean paired
    difference, every participant having run every condition) in shared reward, the paper's,
    and whether it held: inside the predicted interval (the record's rule), whatever the
    outcome."""
    from commplan_study.design.hypotheses import split_contrast

    rows = {}
    for h, e in record["hypotheses"].items():
        (a, b), m = split_contrast(e["contrast"]), e["measure"]  # the record says what it predicted
        o = (  # none: every trial of a condition excluded (the analysis says why)
            table1[a][m][0] - table1[b][m][0] if a in table1 and b in table1 else None
        )
        lo, hi = e["interval"]
        rows[h] = {
            "contrast": e["contrast"],
            "predicted_sign": e["sign"],
            "predicted_interval": [lo, hi],
            "observed": o,
            "paper": e["paper"],
            "held": None if o is None else bool(lo <= o <= hi),
            "rests_on": (e.get("map") or {}).get("rests_on", []),
        }
    return {
        "seed": record["confirmation_seed"],
        "record_sha256": record.get("sha256", ""),
        "hashes": {k: record[k] for k in ("protocol_sha256", "model_sha256", "source_sha256")},
        "hypotheses": rows,
    }


def confirmation_rows(conf: dict) -> list[str]:
    """The confirmation's table: predicted / observed / paper, and whether each held."""
    lines = [
        "| hypothesis | difference (shared reward) | predicted | observed | paper | held | "
        "rests on (robustness map) |",
        "|---|---|---|---|---|---|---|",
    ]
    for h, r in conf["hypotheses"].items():
        lo, hi = r["predicted_interval"]
        obs = "n/a" if r["observed"] is None else f"{r['observed']:+.1f}"
        held = "n/a" if r["held"] is None else ("yes" if r["held"] else "no")
        lines.append(
            f"| {h} | {r['contrast']} | {r['predicted_sign']} [{lo:+.1f}, {hi:+.1f}] | {obs} | "
            f"{'—' if r['paper'] is None else format(r['paper'], '+.1f')} | {held} | "
            f"{', '.join(r['rests_on']) or '—'} |"
        )
    return lines


def write_results(
    out: Path,
    protocol: Protocol,
    model_info: dict,
    study_info: dict,
    logs: list[Path],
    command: str = "commplan-study replicate",
    prediction: dict | None = None,
):
    doc = results_document(out, protocol, model_info, study_info, logs, command, prediction)
    text = render(doc, Path(FIGURE).name)
    write_all(
        out / "results",
        {
            "results.json": (json.dumps(doc, indent=2) + "\n").encode(),
            "results.md": text.encode(),
            **figures(out, doc),
        },
    )
    return [out / RESULTS_JSON, out / RESULTS_MD, *(out / "results" / n for n in doc["figures"])], {
        h: v["verdict"] for h, v in doc["hypotheses"].items()
    }


# --- the page -----------------------------------------------------------------------------------


def _measure_words(v: dict) -> str:
    """ "shared reward higher": an entry without a measure is the paper's (`hypotheses_judged`)."""
    from analysis.text import label

    m = v.get("measure", "shared_reward")
    return f"{label(m).lower()} {v.get('direction', 'higher')}"


def _p_is(p) -> str:
    """A p-value in a sentence, with its relation: "= 0.006", "< 0.001" (never "= < 0.001")."""
    shown = _p(p)
    return shown if shown.startswith("<") else f"= {shown}"


def _p(p) -> str:
    if p is None:
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _ms(pair) -> str:
    return f"{pair[0]:.1f} ± {pair[1]:.1f}"


def _study_copy(pr: dict) -> str:
    """', the study's copy' where the document says whose sha256 it is (older ones do not)."""
    return ", the study's copy" if "source_sha256" in pr else ""


def _despot(plan: dict, name: str, short: str):
    """A DESPOT setting of the protocol record's `planner` (its domain's robot settings as the
    logs record them): the kitchen's record names K and D `scenarios` and `depth`, Movers' (its
    DespotSettings' own names) `K` and `D`."""
    return plan[name] if name in plan else plan[short]


def render(doc: dict, figure_href: str) -> str:
    """The results page (Markdown) of a results document; the figure linked as `figure_href`."""
    pr = doc["protocol"]
    conds = list(doc["table1"])
    plan = pr["planner"]
    budget = ", ".join(f"{k} = {v}" for k, v in plan["budget"].items())
    # the paper's figures stand beside a study of its own task only (`Domain.paper_task`)
    what = (
        "Simulated replication of the paper's study"
        if doc["paper"]["table1"]
        else "A simulated study of another task than the paper's, with the paper's design,"
    )
    lines = [
        f"{what} by `{doc.get('command', 'commplan-study replicate')}`: protocol "
        f"`{pr['name']}` (sha256 `{pr['sha256'][:12]}`{_study_copy(pr)}), "
        f"{doc['n_participants']} simulated "
        f"participants ({pr['counterbalancing']} order, "
        f"{'a training trial, ' if pr['training'] else ''}{pr['repetitions']} repetition(s) of "
        f"each condition), DESPOT K = {_despot(plan, 'scenarios', 'K')}, "
        f"D = {_despot(plan, 'depth', 'D')}, budget {budget}, "
        f"package {doc['package_version']}. Every number below is computed by the pipeline.",
        "",
        "| condition | shared reward | (paper) | task time (s) | (paper) | robot comm. / trial "
        "| (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in conds:
        ours, paper = doc["table1"][c], doc["paper"]["table1"].get(c, {})
        cells = []
        for m in ("shared_reward", "task_time_s", "n_robot_comm"):
            cells += [_ms(ours[m]), _ms(paper[m]) if m in paper else "n/a"]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Table 1: mean ± SE over per-participant means, N = {doc['n_participants']}"
        + (
            " (paper: N = 15 people)."
            if doc["paper"]["table1"]
            else " (another task than the paper's: no published figures beside them)."
        ),
        "",
    ]
    cal = doc.get("calibration")
    if cal:
        lines += [
            f"Calibrated on the paper's Silent row only (`commplan-study calibrate`: the "
            f"conflict parameter's mean {cal['fitted']:.4f}, on {cal['participants']} pilot "
            f"people of seed {cal['pilot_seed']}; pilot Silent {cal['silent_task_time_s']:.1f}"
            f" s, reward {cal['silent_shared_reward']:.1f}). Hand-crafted's and CommPlan's "
            f"rows are predictions; 95 % t intervals over participants beside the paper's "
            f"means:",
            "",
            "| condition | shared reward (95 % CI) | paper | task time, s (95 % CI) | paper |",
            "|---|---|---|---|---|",
        ]
        from scipy import stats as _st

        t = float(_st.t.ppf(0.975, max(doc["n_participants"] - 1, 1)))
        for c in conds:
            ours, paper = doc["table1"][c], doc["paper"]["table1"].get(c, {})
            cells = []
            for m in ("shared_reward", "task_time_s"):
                mu, se = ours[m]
                cells += [
                    f"{mu:.1f} [{mu - t * se:.1f}, {mu + t * se:.1f}]",
                    f"{paper[m][0]:.1f}" if m in paper else "n/a",
                ]
            role = "calibrated" if c == "Silent" else "predicted"
            lines.append(f"| {c} ({role}) | " + " | ".join(cells) + " |")
        lines.append("")
    hr = doc.get("headroom")
    if hr and hr.get("pace_steps") is not None:
        lines += [
            f"Headroom: her own pace (the robot parked at home, each trial's person and "
            f"seed) {hr['pace_steps']:.1f} steps; each condition's steps above it (mean "
            f"[95 % t CI] over trials) and conflicts per trial:",
            "",
            *headroom_rows(hr["conditions"]),
        ]
        lines.append("")
    for m in MEASURES:
        res = doc["measures"][m]
        f = res["friedman"]
        chi2 = "n/a" if f["chi2"] is None else f"{f['chi2']:.2f}"
        lines.append(
            f"**{LABELS[m]}**: Friedman chi-squared({f['df']}) = {chi2}, "
            f"p {_p_is(f['p'])}, Kendall's W = "
            f"{'n/a' if f['kendall_w'] is None else format(f['kendall_w'], '.3f')} "
            f"(paper: {doc['paper']['tests'][m]})."
        )
        lines.append("")
        lines.append("| pair | V | p | p (Holm) | method |")
        lines.append("|---|---|---|---|---|")
        for r in res["pairwise"]:
            lines.append(
                f"| {r['a']} vs {r['b']} | {r['V']:g} | {_p(r['p'])} | "
                f"{_p(r['p_holm'])} | {r['method']} |"
            )
        lines.append("")
    lines.append(
        "Robot communications per trial"
        + (" (paper: Hand-crafted 4.4, CommPlan 5.4):" if doc["paper"]["table1"] else ":")
    )
    lines.append("")
    for c, counts in doc["messages"].items():
        total = sum(counts[k] for k in MESSAGE_KINDS)
        kinds = ", ".join(f"{k} {counts[k]}" for k in MESSAGE_KINDS)
        lines.append(
            f"- {c}: {doc['table1'][c]['n_robot_comm'][0]:.1f} per trial "
            f"({total} messages in {counts['trials']} trials: {kinds})"
        )
    lines.append("")
    parts = doc.get("reward_parts")
    if parts:
        lines.append(
            "Where the shared reward goes, per trial (task: -1 a step and collisions; "
            "communication: Eq. 1's costs, commitment bonus and penalty):"
        )
        lines.append("")
        for c, v in parts.items():
            lines.append(
                f"- {c}: task {v['task']:.1f} ({v['steps']:.1f} steps), communication "
                f"{v['comm']:.1f}"
            )
        base = parts.get("Silent")
        for c in ("CommPlan", "Hand-crafted"):
            if base and c in parts:
                v = parts[c]
                lines.append(
                    f"- {c} - Silent: task {v['task'] - base['task']:+.1f} "
                    f"({v['steps'] - base['steps']:+.1f} steps), communication "
                    f"{v['comm'] - base['comm']:+.1f}"
                )
        lines.append("")
    conf = doc.get("confirmation")
    if conf:
        hs = conf["hashes"]
        lines += [
            f"**Confirmation** (sealed population, seed {conf['seed']}, run once after its "
            f"predictions were frozen: protocol `{hs['protocol_sha256'][:12]}`, model "
            f"`{hs['model_sha256'][:12]}`, source `{hs['source_sha256'][:12]}`). Predicted: "
            "sign and 95 % prediction interval from the pilot people; held: the observed "
            "difference lies in it.",
            "",
            *confirmation_rows(conf),
            "",
        ]
    for h, v in doc["hypotheses"].items():
        lines.append(
            f"- **{h}** ({v['better']}'s {_measure_words(v)} than {v['than']}'s): "
            f"**{v['verdict']}** by these numbers; difference of means "
            f"{v['difference']:+.1f}; {v['why']}."
        )
    ho = (doc.get("model") or {}).get("heldout")
    if ho:
        ll, acc = ho["log_likelihood_per_step"], ho["next_subgoal_accuracy"]
        lines += [
            "",
            f"Interim model learned from {doc['model']['training']['sequences']} "
            f"demonstrations of separate simulated people; held out: action "
            f"log-likelihood per step {ll['model']:.3f} (uniform {ll['uniform']:.3f}), "
            f"next-subgoal accuracy "
            f"{'n/a' if acc['model'] is None else format(acc['model'], '.3f')}. "
            + (
                "The study's robot planned with this model (its sha256 is in the study's manifest)."
                if doc["model"].get("used_by_study")
                else "The study's robot planned with the model its protocol names, not this one."
            ),
        ]
    lines += ["", f"![Shared reward per participant and condition]({figure_href})"]
    # a page written before the task-time and messages figures links the one it has
    for name in doc.get("figures", [])[1:]:
        lines += ["", f"![{MORE_FIGURES[name]}]({PurePosixPath(figure_href).with_name(name)})"]
    lines.append("")
    return "\n".join(lines)


def messages_figure(doc: dict):
    """Robot messages per trial, per condition: stacked by kind (command, inform, ask; the
    counts over the study's non-training trials), with Table 1's mean ± SE over participants
    (black) and the paper's (grey) beside each bar."""
    from matplotlib.figure import Figure

    conditions = list(doc["table1"])
    fig = Figure(figsize=(1.8 + 1.3 * len(conditions), 3.8), layout="constrained")
    ax = fig.add_subplot()
    x = list(range(len(conditions)))
    bottom = [0.0] * len(conditions)
    for kind, colour in zip(MESSAGE_KINDS, ("tab:blue", "tab:orange", "tab:green")):
        per_trial = [
            doc["messages"][c][kind] / doc["messages"][c]["trials"]
            if c in doc["messages"] and doc["messages"][c]["trials"]
            else 0.0
            for c in conditions
        ]
        ax.bar(x, per_trial, 0.5, bottom=bottom, color=colour, alpha=0.8, label=kind)
        bottom = [b + v for b, v in zip(bottom, per_trial)]
    ours = [doc["table1"][c]["n_robot_comm"] for c in conditions]
    ax.errorbar(
        [i + 0.33 for i in x],
        [m for m, _ in ours],
        yerr=[e for _, e in ours],
        fmt="D",
        color="black",
        markersize=5,
        capsize=3,
        label="mean ± SE (Table 1)",
    )
    paper = [doc["paper"]["table1"].get(c, {}).get("n_robot_comm") for c in conditions]
    px = [i + 0.45 for i, v in zip(x, paper) if v is not None]
    ax.errorbar(
        px,
        [v[0] for v in paper if v is not None],
        yerr=[v[1] for v in paper if v is not None],
        fmt="s",
        color="0.55",
        markersize=5,
        capsize=3,
        label="paper (mean ± SE)",
    )
    ax.set_xticks(x, conditions)
    ax.set_xlim(-0.6, len(conditions) - 0.2)
    ax.set_ylabel("robot messages per trial")
    ax.set_title(f"Robot messages per trial, N = {doc['n_participants']}", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.legend(
        *ax.get_legend_handles_labels(),
        loc="outside lower center",
        fontsize=7,
        frameon=False,
        ncols=3,
    )
    return fig


def figures(out: Path, doc: dict) -> dict[str, bytes]:
    """The page's figures by name: the analysis's shared reward and task time, and the
    messages drawn from the document."""
    import io

    buf = io.BytesIO()
    messages_figure(doc).savefig(buf, format="png", dpi=150, metadata={"Software": None})
    return {
        Path(FIGURE).name: (analysis_dir(out) / "shared_reward.png").read_bytes(),
        "task_time_s.png": (analysis_dir(out) / "task_time_s.png").read_bytes(),
        "messages.png": buf.getvalue(),
    }


def page(out: Path):
    """A replication's published page: (render(figure href), the figure's name, the files for
    docs/: results.json, results.md and the figure)."""
    src = json.loads((out / RESULTS_JSON).read_text())
    figure = Path(FIGURE).name
    return (
        lambda href: render(src, href),
        figure,
        {
            "results.json": (json.dumps(src, indent=2) + "\n").encode(),
            "results.md": render(src, figure).encode(),
            **{
                name: (out / "results" / name).read_bytes() for name in src.get("figures", [figure])
            },
        },
    )


def publish(out: Path, readme: Path) -> list[Path]:
    """Copy a replication's results beside `readme` (docs/results.json, .md, figure) and replace
    the results block (in the README or the docs/ page that holds it) with the rendered page."""
    return publish_block(readme, BEGIN, END, *page(out), field="update_readme")


def readme_block(doc: dict) -> str:
    return marked_block(BEGIN, END, render(doc, "docs/" + Path(FIGURE).name))


def readme_results(readme_text: str) -> str:
    """The README's results block as it stands."""
    start, end = readme_text.index(BEGIN), readme_text.index(END) + len(END)
    return readme_text[start:end]
