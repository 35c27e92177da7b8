"""The study end to end: replicate, demo (the same pipeline, smaller), power."""

from __future__ import annotations

import io
import json
import shlex
from pathlib import Path

from commplan_study.cli.args import int_at_least, positive_int
from commplan_study.cli.output import emit
from commplan_study.design import BUILTIN
from commplan_study.errors import BadInput
from commplan_study.vocabulary import DEMO_PROTOCOL


def add_parser(sub) -> None:
    p = sub.add_parser("replicate", help="the paper's study end to end: demonstrations, model, "
                                         "study, analysis, replay, results page (resumable)")
    p.add_argument("--protocol", default="hri2020",
                   help=f"protocol TOML file or built-in name ({', '.join(BUILTIN)}; "
                        "default hri2020)")
    p.add_argument("--out", default="replication", help="output directory (default ./replication)")
    _common(p)
    p.add_argument("--update-readme", metavar="README", nargs="?", const="README.md", default=None,
                   help="copy the results into docs/ beside README (default ./README.md) and "
                        "replace its results block")
    p.set_defaults(func=run_replicate)

    p = sub.add_parser("demo", help="a small version of `replicate`: 6 simulated participants "
                                    "(a Williams block), the three conditions, analysis, a replay")
    p.add_argument("--out", default="demo-out", help="output directory (default ./demo-out)")
    _common(p)
    p.set_defaults(func=run_demo, protocol=DEMO_PROTOCOL, update_readme=None)

    p = sub.add_parser("power", help="power of the paper's tests at each N, by resampling the "
                                     "participants of a simulated study")
    p.add_argument("study", help="a study directory (its pool of participants; 60 or more is sensible)")
    p.add_argument("--n", default="6,9,12,15,20", help="participant numbers, comma-separated "
                                                       "(default 6,9,12,15,20)")
    p.add_argument("--resamples", type=int_at_least(10), default=2000,
                   help="resampled studies per N (default 2000)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seeds the resampling (default 0)")
    p.add_argument("--measure", default="shared_reward", help="the measure tested (default shared_reward)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="where to write power.json and power.png (default STUDY/results/)")
    p.add_argument("--update-readme", metavar="README", nargs="?", const="README.md", default=None,
                   help="also write the table and figure into docs/ and into README's block "
                        "'power'")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_power)


def _common(p) -> None:
    p.add_argument("--workers", type=positive_int, default=None,
                   help="trials in parallel (default: the number of cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None, help="run the trials on this Dask scheduler")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def _found(doc: dict) -> list[str]:
    t1 = doc["table1"]
    lines = [f"{c:>13}: shared reward {v['shared_reward'][0]:.1f} ± {v['shared_reward'][1]:.1f}, "
             f"task time {v['task_time_s'][0]:.1f} ± {v['task_time_s'][1]:.1f} s, "
             f"{v['n_robot_comm'][0]:.1f} robot messages / trial" for c, v in t1.items()]
    f = doc["measures"]["shared_reward"]["friedman"]
    lines.append(f"Friedman on shared reward: chi-squared({f['df']}) = "
                 f"{f['chi2'] if f['chi2'] is None else round(f['chi2'], 2)}, p = "
                 f"{f['p'] if f['p'] is None else round(f['p'], 4)} (N = {doc['n_participants']})")
    for r in doc["measures"]["shared_reward"]["pairwise"]:
        lines.append(f"  Wilcoxon {r['a']} vs {r['b']}: V = {r['V']:g}, p = {r['p']:.4f}, "
                     f"Holm {r['p_holm']:.4f}")
    for h, v in doc["hypotheses"].items():
        lines.append(f"{h} ({v['better']} > {v['than']}): {v['verdict']} ({v['why']})")
    return lines


def run_replicate(args) -> int:
    from commplan_study.design.protocol import load_protocol
    from commplan_study.pipeline.replicate import replicate
    from commplan_study.pipeline.results import publish

    protocol = load_protocol(args.protocol)  # before anything is created
    readme = Path(args.update_readme) if args.update_readme else None
    if readme is not None and not readme.is_file():
        raise BadInput("no such file", field="update_readme", value=readme)
    r = replicate(protocol, args.out, workers=args.workers, dask=args.dask, progress=True,
                  command=f"commplan-study {args.command}")
    lines = _found(r["results"])
    ho = r["results"]["model"].get("heldout")
    if ho:
        lines.append(f"interim model, held out: action log-likelihood / step "
                     f"{ho['log_likelihood_per_step']['model']:.3f} (uniform "
                     f"{ho['log_likelihood_per_step']['uniform']:.3f}), next-subgoal accuracy "
                     + ("n/a" if ho['next_subgoal_accuracy']['model'] is None
                        else f"{ho['next_subgoal_accuracy']['model']:.3f}"))
    lines += [f"{k:>9}: {v}" for k, v in r["files"].items()]
    lines.append("stages: " + ", ".join(f"{n} {s:.1f} s" for n, s in r["stage_wall_s"].items())
                 + (f" (skipped: {', '.join(r['skipped'])})" if r["skipped"] else ""))
    if readme is not None:
        written = publish(Path(args.out), readme)
        r["published"] = [str(p) for p in written]
        lines.append("published: " + ", ".join(r["published"]))
    emit(args, r, lines)
    return 0


def run_demo(args) -> int:
    status = run_replicate(args)
    if status == 0 and not args.json:
        print(f"\nopen a replay with `rerun {Path(args.out) / 'replay' / 'P01'}/<trial>.rrd` (one "
              f"file per trial of P01); the page "
              f"is {Path(args.out) / 'results' / 'results.md'}")
    return status


def _ns(text: str) -> list[int]:
    try:
        ns = [int(x) for x in text.split(",")]
    except ValueError:
        raise BadInput("expected comma-separated integers >= 2, e.g. 6,9,12", field="n",
                       value=text) from None
    if not ns or min(ns) < 2:
        raise BadInput("expected comma-separated integers >= 2, e.g. 6,9,12", field="n", value=text)
    return ns


def run_power(args) -> int:
    import numpy as np

    from analysis.power import README_MARKERS, power_figure, power_table, render
    from analysis.stats import participant_means
    from commplan_study.runner.tables import load
    from commplan_study.files import publish_block, read_with_block, write_all

    ns = _ns(args.n)
    readme = Path(args.update_readme) if args.update_readme else None
    if readme is not None:
        if not readme.is_file():
            raise BadInput("no such file", field="update_readme", value=readme)
        read_with_block(readme, *README_MARKERS, field="update_readme")
    trials = load(args.study)
    if args.measure not in trials.measures:
        raise BadInput(f"expected one of {', '.join(trials.measures)}", field="measure",
                       value=args.measure)
    conditions = trials.conditions
    long, excluded = participant_means(trials.table, args.measure, conditions)
    wide = long.pivot(index="participant", columns="condition", values=args.measure)[conditions]
    values = wide.to_numpy(dtype=float)
    if len(values) < 2:
        raise BadInput(f"{args.study}: {len(values)} participant(s) with every condition; the "
                       f"pool needs at least 2")
    rng = np.random.default_rng(args.seed)
    table = power_table(values, conditions, ns, args.resamples, rng)
    study_name = Path(args.study).resolve().name
    doc = {"study": str(args.study), "study_name": study_name, "measure": args.measure,
           "pool": len(values), "excluded": excluded, "resamples": args.resamples,
           "seed": args.seed, "alpha": 0.05, "adjustment": "Holm over the pairwise Wilcoxon tests",
           "command": shlex.join(["commplan-study", "power", study_name, "--n",
                                  ",".join(map(str, ns)), "--resamples", str(args.resamples),
                                  "--seed", str(args.seed), "--measure", args.measure]),
           "power": table}
    out = Path(args.out) if args.out else Path(args.study) / "results"
    fig = power_figure(table, f"{args.measure}: resampling {len(values)} simulated participants "
                              f"({args.resamples} studies per N)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, metadata={"Software": None})
    write_all(out, {"power.json": (json.dumps(doc, indent=2) + "\n").encode(),
                    "power.png": buf.getvalue()})
    if readme is not None:
        # the copy names the study by its folder, not where this machine keeps it
        shared = {**doc, "study": study_name}
        doc["published"] = [str(p) for p in publish_block(
            readme, *README_MARKERS, render(shared, "docs/power.png"),
            {"power.md": render(shared, "power.png").encode(),
             "power.json": (json.dumps(shared, indent=2) + "\n").encode(),
             "power.png": buf.getvalue()}, field="update_readme")]
    tests = [t["test"] for t in table[0]["tests"]]
    lines = [f"power of the tests on {args.measure}, P(p < 0.05) ± Monte-Carlo SE; pool of "
             f"{len(values)} participants, {args.resamples} resampled studies per N (Wilcoxon: "
             f"Holm-adjusted)",
             f"{'N':>4}" + "".join(f"{t:>28}" for t in tests)]
    for row in table:
        lines.append(f"{row['n']:>4}" + "".join(
            f"{t['power']:>20.3f} ± {t['se']:.3f}" for t in row["tests"]))
    lines.append("of which the first condition higher / the second higher:")
    for row in table:
        lines.append(f"{row['n']:>4}" + " " * 28 + "".join(
            f"{t['first_higher']:>20.3f} / {t['second_higher']:.3f}" for t in row["tests"][1:]))
    if len(values) < 60:
        lines.append(f"note: a pool of {len(values)}; every resampled study repeats these "
                     f"{len(values)} people, so the table describes them more than a population "
                     f"(60 or more is sensible: `run hri2020-pool`, or the protocol with --participants 60)")
    lines.append(f"wrote {out / 'power.json'} and {out / 'power.png'}")
    if readme is not None:
        lines.append(f"updated {readme} and {readme.parent / 'docs'}/power.{{md,json,png}}")
    emit(args, doc, lines)
    return 0
