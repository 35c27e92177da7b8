"""The learning commands: demos (record demonstrations) and learn (fit the interim model)."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

from commplan_study.arguments import add_count
from commplan_study.cli.args import (
    add_update_readme,
    fraction,
    int_at_least,
    nonneg,
    positive,
    protocol_help,
)
from commplan_study.cli.output import emit, readme_to_update
from commplan_study.errors import BadInput
from commplan_study.files import block_home, replace_block, write_text

# the protocol the commands read their domain from, unless told (its domain's options are what
# `--help` shows as the defaults)
DEFAULT_PROTOCOL = "hri2020"
# each command's options that its domain gives (`Domain.learning_options`): parsed as None,
# they take the domain's default; one the domain does not take is refused when given
DOMAIN_OPTIONS = {
    "demos": ("people", "trials", "seed", "label_fraction", "max_steps"),
    "learn": ("prior", "stickiness", "features", "method", "heldout"),
}


def add_parser(sub) -> None:
    from commplan_study.design.protocol import load_protocol

    default = load_protocol(DEFAULT_PROTOCOL).domain.learning_options()
    demos, fit, choices = default["demos"], default["learn"], default["choices"]

    def given(value) -> str:  # the default protocol's default, as `--help` says it
        return f"default: the protocol's domain's; {DEFAULT_PROTOCOL}: {value}"

    p = sub.add_parser(
        "demos", help="record no-communication demonstrations of simulated participants"
    )
    add_count(
        p,
        "--people",
        old="--participants",
        type=int_at_least(1),
        default=None,
        help=f"simulated demonstrators ({given(demos['people'])})",
    )
    p.add_argument(
        "--trials",
        type=int_at_least(1),
        default=None,
        help=f"trials per demonstrator ({given(demos['trials'])})",
    )
    p.add_argument(
        "--seed",
        type=int_at_least(0),
        default=None,
        help=f"draws the demonstrators and every trial ({given(demos['seed'])})",
    )
    p.add_argument(
        "--label-fraction",
        type=fraction,
        default=None,
        help="fraction of steps that keep their subgoal label; the rest are null "
        f"({given(format(demos['label_fraction'], 'g'))})",
    )
    p.add_argument("--max-steps", type=int_at_least(1), default=None, help="step limit per trial")
    p.add_argument("--out", required=True, help="directory to write DIR/P01/trial-01.mcap ... into")
    p.add_argument(
        "--protocol",
        default=DEFAULT_PROTOCOL,
        help=f"whose demonstrators: {protocol_help(DEFAULT_PROTOCOL)}",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(
        func=run_demos,
        flags={
            "participants": "--people",
            "demonstrations.people": "--people",
            "task.domain": "--protocol",  # the domain refusing: the protocol chose it
        },
    )

    p = sub.add_parser("learn", help="learn the interim human model (AMM) from demonstration logs")
    p.add_argument(
        "directory", help="directory of no-communication trial logs (searched recursively)"
    )
    p.add_argument("--out", required=True, help="the model file to write (.npz)")
    p.add_argument(
        "--prior",
        type=positive,
        default=None,
        help=f"Dirichlet concentration alpha on every row, > 0 ({given(fit['prior'])})",
    )
    p.add_argument(
        "--stickiness",
        type=nonneg,
        default=None,
        help=f"extra prior mass on keeping the subgoal in T_X, >= 0 ({given(fit['stickiness'])})",
    )
    p.add_argument(
        "--features",
        default=None,
        help=f"interim feature map s_F: the domain's, {DEFAULT_PROTOCOL}'s "
        f"{', '.join(choices['features'])} ({given(fit['features'])})",
    )
    p.add_argument(
        "--method",
        default=None,
        help="labelled: conjugate posterior (every step labelled); em: MAP-EM with "
        f"labelled steps clamped; auto: labelled if every step is ({given(fit['method'])})",
    )
    p.add_argument(
        "--heldout",
        type=int_at_least(0),
        default=None,
        help="last N trials of each participant held out for the figures "
        f"({given(fit['heldout'])})",
    )
    p.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="MODEL",
        help="a model file (or 'embedded', the shipped default) scored on the same "
        "held-out trials, with each untrained prior; repeatable",
    )
    add_update_readme(
        p,
        "also write the held-out figures into the block 'learn NAME' (NAME: the "
        "--out file's name without .npz) of README or of the docs/ page beside "
        "it that holds it",
    )
    p.add_argument(
        "--protocol",
        default=DEFAULT_PROTOCOL,
        help=f"whose model: {protocol_help(DEFAULT_PROTOCOL)}",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_learn, flags={"task.domain": "--protocol"})


def domain_options(args, command: str):
    """(domain, its options of `command`): each of DOMAIN_OPTIONS given or the domain's default,
    the ones it does not take left out; BadInput (one line) for an option it does not take or a
    value not among its choices."""
    from commplan_study.design.protocol import load_protocol

    domain = load_protocol(args.protocol).domain
    spec = domain.learning_options()
    takes, out = spec[command], {}
    for name in DOMAIN_OPTIONS[command]:
        value = getattr(args, name)
        if name not in takes:
            if value is not None:
                raise BadInput(f"the {domain.name} domain's {command} does not take it", field=name)
            continue
        value = takes[name] if value is None else value
        allowed = spec["choices"].get(name)
        if allowed is not None and value not in allowed:
            raise BadInput(
                f"expected one of {', '.join(allowed)} (the {domain.name} domain's), got {value!r}",
                field=name,
            )
        out[name] = value
    return domain, spec, out


def run_demos(args) -> int:
    from commplan_study.design.sealed import check_unsealed

    domain, spec, demos = domain_options(args, "demos")
    check_unsealed(None, demos["seed"], "seed")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput("exists and is not a directory", field="out", value=out)
    t0 = time.perf_counter()
    paths = domain.record_demonstrations(
        out, **demos, progress=lambda p: print(f"wrote {p}", file=sys.stderr)
    )
    payload = {
        "out": str(out),
        "logs": [str(p) for p in paths],
        "participants": demos["people"],
        "trials": demos.get("trials"),
        "seed": demos["seed"],
        "label_fraction": demos.get("label_fraction"),
        "condition": spec["condition"],
        "wall_s": time.perf_counter() - t0,
    }
    what = [f"{demos['people']} people"]
    if "trials" in demos:
        what.append(f" x {demos['trials']} trials")
    if "label_fraction" in demos:
        what.append(f", labels on {demos['label_fraction']:.0%} of steps")
    emit(args, payload, [f"{len(paths)} demonstration logs in {out}/ ({''.join(what)})"])
    return 0


def run_learn(args) -> int:
    domain, spec, options = domain_options(args, "learn")
    directory, out = Path(args.directory), Path(args.out)
    compare = [None if c == "embedded" else Path(c) for c in args.compare]
    for c in compare:  # checked before the fit, not after
        if c is not None and not c.is_file():
            raise BadInput("no such model file", field="compare", value=c)
    readme = readme_to_update(args, *page_markers(out.stem))  # checked before the fit, not after
    save, report = domain.learn_demonstrations(directory, compare=compare, **options)
    if readme is not None and report["heldout"] is None:
        raise BadInput(
            "no held-out trials (--heldout 0): no figures for the page",
            field="update_readme",
            value=readme,
        )
    save(out)
    if readme is not None:
        command = shlex.join(
            [
                "commplan-study",
                "learn",
                args.directory,
                "--out",
                args.out,
                "--features",
                options["features"],
                "--heldout",
                str(options["heldout"]),
                *(a for c in args.compare for a in ("--compare", c)),
            ]
        )
        home, text = block_home(readme, *page_markers(out.stem), field="update_readme")
        write_text(
            home,
            replace_block(
                text,
                *page_markers(out.stem),
                page_block(report, command),
                field="update_readme",
                value=home,
            ),
        )
    payload = {**report, "model": str(out)}
    tr, st = report["training"], report["settings"]
    lines = [
        f"interim model ({st['feature_map']} features, {tr['method']}, prior alpha "
        f"{st['prior_alpha']:g}, stickiness {st['prior_stickiness']:g}) written to {out}",
        f"trained on {tr['sequences']} sequences, {tr['steps']} steps, "
        f"{tr['labelled_fraction']:.0%} labelled, in {report['timing_s']['fit']:.2f} s"
        + (f" ({tr['em_iterations']} EM iterations)" if "em_iterations" in tr else ""),
    ]
    ho = report["heldout"]
    if ho is None:
        lines.append("no held-out trials (--heldout 0): no figures")
    else:
        lines.append(f"held out: {len(report['data']['test'])} sequences, {ho['steps']} steps")
        heads = {
            "model": "model",
            "model_landmark": "landmark",
            "uniform": "uniform",
            "prior": "prior",
            "marginal": "marginal",
        }
        lines.append(
            f"{'':<30}"
            + "".join(f"{heads.get(k, k):>9}" for k in spec["columns"])
            + (
                "   (landmark: the model, its untrained rows read with the landmark prior)"
                if "model_landmark" in spec["columns"]
                else ""
            )
        )
        for key, label in FIGURE_ROWS:
            lines.append(f"{label:<30}" + "".join(_cell(ho[key].get(k)) for k in spec["columns"]))
        for c in report.get("compared", []):
            lines.append(
                f"compared: {c['model']} ({c['feature_map']} features), same held-out trials"
            )
            lines.append(f"{'':<30}" + "".join(f"{k:>9}" for k in c["untrained_prior"]))
            for key, label in FIGURE_ROWS:
                lines.append(
                    f"{label:<30}" + "".join(_cell(v[key]) for v in c["untrained_prior"].values())
                )
    emit(args, payload, lines)
    return 0


FIGURE_ROWS = (
    ("log_likelihood_per_step", "action log-likelihood / step"),
    ("next_subgoal_accuracy", "next-subgoal accuracy"),
)


def _cell(v) -> str:
    return f"{'n/a' if v is None else format(v, '.3f'):>9}"


def page_markers(name: str) -> tuple[str, str]:
    """The lines between which `learn --out NAME.npz --update-readme` writes its figures."""
    return (
        f"<!-- learn {name}: begin (written by `commplan-study learn --update-readme`) -->",
        f"<!-- learn {name}: end -->",
    )


def page_block(report: dict, command: str) -> str:
    """The held-out figures of a `learn` report as Markdown: the model learned, read with each
    untrained prior, every compared model, and the baselines."""
    ho, st = report["heldout"], report["settings"]
    demo = report["demonstrators"]
    who = (
        f"simulated demonstrators {demo['participants']} of population seed "
        f"{demo['population_seed']}"
        if demo
        else "the logs' demonstrators"
    )
    lines = [
        f"Generated by `{command}`: {len(report['data']['test'])} held-out trials "
        f"({ho['steps']} steps; the last {st['heldout']} of each of {who}), the model "
        f"learned from the other {report['training']['sequences']}. Action log-likelihood "
        f"per step (higher is better) and next-subgoal accuracy.",
        "",
        "| model | features | untrained prior | action log-likelihood / step | next-subgoal accuracy |",
        "|---|---|---|---|---|",
    ]

    def row(model, features, prior, ll, acc):
        cells = ["n/a" if v is None else f"{v:.3f}" for v in (ll, acc)]
        lines.append(f"| {model} | {features} | {prior} | {cells[0]} | {cells[1]} |")

    for key, prior in (("model", "uniform"), ("model_landmark", "landmark")):
        row(
            "learned here",
            st["feature_map"],
            prior,
            ho["log_likelihood_per_step"][key],
            ho["next_subgoal_accuracy"][key],
        )
    for c in report.get("compared", []):
        for prior, v in c["untrained_prior"].items():
            row(
                c["model"],
                c["feature_map"],
                prior,
                v["log_likelihood_per_step"],
                v["next_subgoal_accuracy"],
            )
    for key in ("uniform", "marginal"):
        row(
            f"baseline: {key}",
            "",
            "",
            ho["log_likelihood_per_step"][key],
            ho["next_subgoal_accuracy"][key],
        )
    return "\n".join(lines) + "\n"
