"""The study end to end: replicate, demo (the same pipeline, smaller), power."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from commplan_study.arguments import add_count
from commplan_study.cli.args import (
    add_update_readme,
    add_workers,
    int_at_least,
    protocol_help,
)
from commplan_study.cli.output import emit
from commplan_study.errors import BadInput
from commplan_study.vocabulary import DEMO_PROTOCOL


def add_parser(sub) -> None:
    p = sub.add_parser(
        "replicate",
        help="the paper's study end to end: demonstrations, model, "
        "study, analysis, replay, results page (resumable)",
    )
    p.add_argument(
        "--protocol",
        default="hri2020",
        help=protocol_help("hri2020"),
    )
    p.add_argument("--out", default="replication", help="output directory (default ./replication)")
    p.add_argument(
        "--confirm",
        action="store_true",
        help="the confirmatory run: the study once on the protocol's sealed [confirmation] "
        "seed, after `prereg --predict --out OUT` froze its predictions in OUT/prediction.json "
        "(a rerun resumes it; a second confirmatory run on the seed is refused)",
    )
    _common(p)
    add_update_readme(
        p,
        "copy the results into docs/ beside README (default ./README.md) and "
        "replace the results block (in README or the docs/ page holding it)",
    )
    p.set_defaults(func=run_replicate)

    p = sub.add_parser(
        "demo",
        help="a small version of `replicate`: 6 simulated participants "
        "(a Williams block), the three conditions, analysis, a replay",
    )
    p.add_argument(
        "--protocol",
        default=DEMO_PROTOCOL,
        help=protocol_help(DEMO_PROTOCOL),
    )
    p.add_argument("--out", default="demo-out", help="output directory (default ./demo-out)")
    _common(p)
    p.set_defaults(func=run_demo, update_readme=None, confirm=False)

    p = sub.add_parser(
        "power",
        help="power of the paper's tests at each N, by resampling the "
        "participants of a simulated study",
    )
    p.add_argument(
        "study", help="a study directory (its pool of participants; 60 or more is sensible)"
    )
    add_count(
        p,
        "--participants",
        old="--n",
        default="6,9,12,15,20",
        help="the study's participants N to find the power at, comma-separated "
        "(default 6,9,12,15,20)",
    )
    p.add_argument(
        "--resamples",
        type=int_at_least(10),
        default=2000,
        help="resampled studies per N (default 2000)",
    )
    p.add_argument(
        "--seed", type=int_at_least(0), default=0, help="seeds the resampling (default 0)"
    )
    p.add_argument(
        "--measure", default="shared_reward", help="the measure tested (default shared_reward)"
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="where to write power.json and power.png (default STUDY/results/)",
    )
    add_update_readme(
        p,
        "also write the table and figure into docs/ and into the block 'power' "
        "(in README or the docs/ page holding it)",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_power)


def _common(p) -> None:
    add_workers(p)
    p.add_argument(
        "--dask", metavar="ADDRESS", default=None, help="run the trials on this Dask scheduler"
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def _found(doc: dict) -> list[str]:
    t1 = doc["table1"]
    lines = [
        f"{c:>13}: shared reward {v['shared_reward'][0]:.1f} ± {v['shared_reward'][1]:.1f}, "
        f"task time {v['task_time_s'][0]:.1f} ± {v['task_time_s'][1]:.1f} s, "
        f"{v['n_robot_comm'][0]:.1f} robot messages / trial"
        for c, v in t1.items()
    ]
    f = doc["measures"]["shared_reward"]["friedman"]
    lines.append(
        f"Friedman on shared reward: chi-squared({f['df']}) = "
        f"{f['chi2'] if f['chi2'] is None else round(f['chi2'], 2)}, p = "
        f"{f['p'] if f['p'] is None else round(f['p'], 4)} (N = {doc['n_participants']})"
    )
    for r in doc["measures"]["shared_reward"]["pairwise"]:
        lines.append(
            f"  Wilcoxon {r['a']} vs {r['b']}: V = {r['V']:g}, p = {r['p']:.4f}, "
            f"Holm {r['p_holm']:.4f}"
        )
    for h, v in doc["hypotheses"].items():
        lines.append(f"{h} ({v['better']} > {v['than']}): {v['verdict']} ({v['why']})")
    for h, r in ((doc.get("confirmation") or {}).get("hypotheses") or {}).items():
        lo, hi = r["predicted_interval"]
        lines.append(
            f"confirmation {h} ({r['contrast']}): predicted {r['predicted_sign']} "
            f"[{lo:+.1f}, {hi:+.1f}], observed "
            + ("n/a" if r["observed"] is None else f"{r['observed']:+.1f}")
            + f", paper {r['paper']:+.1f}: "
            + ("n/a" if r["held"] is None else "held" if r["held"] else "did not hold")
        )
    return lines


def run_replicate(args) -> int:
    from commplan_study.design.protocol import load_protocol
    from commplan_study.pipeline.replicate import replicate
    from commplan_study.cli.output import publish, readme_to_update
    from commplan_study.pipeline import results

    protocol = load_protocol(args.protocol)  # before anything is created
    readme = readme_to_update(args, results.BEGIN, results.END)
    r = replicate(
        protocol,
        args.out,
        workers=args.workers,
        dask=args.dask,
        progress=True,
        command=f"commplan-study {args.command}" + (" --confirm" if args.confirm else ""),
        confirm=args.confirm,
    )
    lines = _found(r["results"])
    ho = r["results"]["model"].get("heldout")
    if ho:
        lines.append(
            f"interim model, held out: action log-likelihood / step "
            f"{ho['log_likelihood_per_step']['model']:.3f} (uniform "
            f"{ho['log_likelihood_per_step']['uniform']:.3f}), next-subgoal accuracy "
            + (
                "n/a"
                if ho["next_subgoal_accuracy"]["model"] is None
                else f"{ho['next_subgoal_accuracy']['model']:.3f}"
            )
        )
    lines += [f"{k:>9}: {v}" for k, v in r["files"].items()]
    lines.append(
        "stages: "
        + ", ".join(f"{n} {s:.1f} s" for n, s in r["stage_wall_s"].items())
        + (f" (skipped: {', '.join(r['skipped'])})" if r["skipped"] else "")
    )
    if readme is not None:
        lines.append(publish(readme, r, results.BEGIN, results.END, *results.page(Path(args.out))))
    emit(args, r, lines)
    return 0


def run_demo(args) -> int:
    status = run_replicate(args)
    if status == 0 and not args.json:
        print(
            f"\nopen a replay with `rerun {Path(args.out) / 'replay' / 'P01'}/<trial>.rrd` (one "
            f"file per trial of P01); the page "
            f"is {Path(args.out) / 'results' / 'results.md'}"
        )
    return status


def _ns(text: str) -> list[int]:
    try:
        ns = [int(x) for x in text.split(",")]
    except ValueError:
        raise BadInput(
            "expected comma-separated integers >= 2, e.g. 6,9,12", field="participants", value=text
        ) from None
    if not ns or min(ns) < 2:
        raise BadInput(
            "expected comma-separated integers >= 2, e.g. 6,9,12", field="participants", value=text
        )
    return ns


def run_power(args) -> int:
    from analysis.power import README_MARKERS, pool_power, power_png, render, summary_lines
    from commplan_study.cli.output import publish, readme_to_update
    from commplan_study.files import write_all
    from commplan_study.runner.tables import load

    ns = _ns(args.participants)
    readme = readme_to_update(args, *README_MARKERS)
    trials = load(args.study)
    if args.measure not in trials.measures:
        raise BadInput(
            f"expected one of {', '.join(trials.measures)}", field="measure", value=args.measure
        )
    found = pool_power(
        trials.table,
        args.measure,
        trials.conditions,
        ns,
        args.resamples,
        args.seed,
        name=str(args.study),
    )
    study_name = Path(args.study).resolve().name
    doc = {
        "study": str(args.study),
        "study_name": study_name,
        "measure": args.measure,
        **{k: v for k, v in found.items() if k != "power"},
        "command": shlex.join(
            [
                "commplan-study",
                "power",
                study_name,
                "--n",
                ",".join(map(str, ns)),
                "--resamples",
                str(args.resamples),
                "--seed",
                str(args.seed),
                "--measure",
                args.measure,
            ]
        ),
        "power": found["power"],
    }
    out = Path(args.out) if args.out else Path(args.study) / "results"
    png = power_png(doc)
    write_all(out, {"power.json": (json.dumps(doc, indent=2) + "\n").encode(), "power.png": png})
    lines = summary_lines(doc) + [f"wrote {out / 'power.json'} and {out / 'power.png'}"]
    if readme is not None:
        # the copy names the study by its folder, not where this machine keeps it
        shared = {**doc, "study": study_name}
        lines.append(
            publish(
                readme,
                doc,
                *README_MARKERS,
                lambda href: render(shared, href),
                "power.png",
                {
                    "power.md": render(shared, "power.png").encode(),
                    "power.json": (json.dumps(shared, indent=2) + "\n").encode(),
                    "power.png": png,
                },
            )
        )
    emit(args, doc, lines)
    return 0
