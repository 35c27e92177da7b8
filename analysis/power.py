"""How many people to recruit: the power of the paper's tests, by resampling a simulated pool.

Participants of a large simulated study (the pool) are drawn with replacement into studies of N
people; each resampled study is tested as the paper tested its 15 (Friedman over the conditions,
then pairwise Wilcoxon signed-rank with Holm's adjustment, on per-participant means), and the
power at N is the fraction of resamples with p < alpha, with its Monte-Carlo standard error
sqrt(P (1 - P) / R).

The tests are those of `analysis.stats` (R's conventions), computed here on arrays of resamples at
once: thousands of studies x several N x four tests take seconds. `tests/test_power.py` checks
every resample's statistics against `stats.friedman` and `stats.pairwise_wilcoxon` one by one,
including the ties and zero differences that drawing with replacement produces.
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
from scipy import stats as _sps

from analysis.errors import BadInput
from analysis.stats import EXACT_LIMIT, participant_means

ALPHA = 0.05


def pairs(conditions: list[str]) -> list[tuple[int, int]]:
    """(a, b) column pairs in `stats.pairwise_wilcoxon`'s order: later level minus earlier."""
    k = len(conditions)
    return [(j, i) for j in range(k - 1, 0, -1) for i in range(j)]


def _tie_term(x: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """sum over tie groups of t^3 - t along the last axis (only where `valid`)."""
    eq = x[..., :, None] == x[..., None, :]
    if valid is not None:
        eq &= valid[..., :, None] & valid[..., None, :]
    c = eq.sum(-1).astype(float)  # size of each element's tie group (0 where not valid)
    if valid is not None:
        c = np.where(valid, c, 1.0)
    return np.sum(c * c - 1.0, axis=-1)


def friedman_p(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R's tie-corrected Friedman test of each study in `x` (..., n subjects, k conditions):
    (chi2, p), as `stats.friedman`."""
    n, k = x.shape[-2], x.shape[-1]
    ranks = _sps.rankdata(x, axis=-1)
    tie_sum = _tie_term(x).sum(-1)
    rank_sums = ranks.sum(-2)
    denominator = n * k * (k + 1) - tie_sum / (k - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi2 = np.where(
            denominator > 0,
            12 * np.sum((rank_sums - n * (k + 1) / 2) ** 2, -1) / denominator,
            np.nan,
        )
    return chi2, _sps.chi2.sf(chi2, k - 1)


@functools.cache
def _signrank_cdf(n: int) -> np.ndarray:
    """P(V <= v) for v = 0..n(n+1)/2 under the null, no ties (R's psignrank), by counting."""
    counts = np.zeros(n * (n + 1) // 2 + 1)
    counts[0] = 1.0
    for i in range(1, n + 1):
        counts[i:] = counts[i:] + counts[:-i].copy()
    return np.cumsum(counts) / 2.0**n


def wilcoxon_p(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R's two-sided paired Wilcoxon signed-rank test of each row of differences `d` (..., n):
    (V, p), as `stats.wilcoxon`: zeros dropped, exact without ties or zeros below 50 pairs, else
    the normal approximation with continuity correction and tie-corrected variance."""
    a = np.abs(d)
    nz = d != 0
    m = nz.sum(-1)
    # average rank of |d_i| among the non-zero differences
    less = ((a[..., None, :] < a[..., :, None]) & nz[..., None, :]).sum(-1)
    equal = ((a[..., None, :] == a[..., :, None]) & nz[..., None, :]).sum(-1)
    ranks = np.where(nz, less + (equal + 1) / 2.0, 0.0)
    v = np.sum(np.where(d > 0, ranks, 0.0), -1)
    tie = _tie_term(a, nz)
    mean = m * (m + 1) / 4.0
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.sqrt(m * (m + 1) * (2 * m + 1) / 24.0 - tie / 48.0)
        z = (v - mean - np.sign(v - mean) * 0.5) / sigma
        p = np.where(sigma > 0, 2 * np.minimum(_sps.norm.cdf(z), _sps.norm.sf(z)), np.nan)
    exact = (m < EXACT_LIMIT) & (tie == 0) & (m == d.shape[-1]) & (m > 0)
    if exact.any():
        n = d.shape[-1]  # exact only without zeros: every such row has all n differences
        cdf = _signrank_cdf(n)
        vi = np.rint(v).astype(int)
        upper = vi > n * (n + 1) / 4.0
        # R: V above its mean -> P(V >= v) = 1 - P(V <= v - 1); else P(V <= v); doubled, at most 1
        tail = np.where(upper, 1.0 - cdf[np.clip(vi - 1, 0, None)], cdf[vi])
        p = np.where(exact, np.minimum(2.0 * tail, 1.0), p)
    p = np.where(m > 0, p, np.nan)
    return v, p


def holm_rows(p: np.ndarray) -> np.ndarray:
    """Holm's adjustment of each row of p-values (..., m), as `stats.holm`: NaN stays NaN and does
    not count towards the number of tests."""
    finite = np.isfinite(p)
    m = finite.sum(-1, keepdims=True)
    order = np.argsort(np.where(finite, p, np.inf), axis=-1, kind="stable")
    ps = np.take_along_axis(np.where(finite, p, np.inf), order, -1)
    step = np.arange(p.shape[-1])
    with np.errstate(invalid="ignore"):  # 0 * inf past the row's last test: NaN there anyway
        adj = np.minimum(np.maximum.accumulate((m - step) * ps, axis=-1), 1.0)
    out = np.empty_like(adj)
    np.put_along_axis(out, order, adj, -1)
    return np.where(finite, out, np.nan)


def resampled_tests(values: np.ndarray, idx: np.ndarray, conditions: list[str]) -> dict:
    """The tests of the studies `values[idx]` (values: pool x conditions; idx: resamples x n):
    {"friedman": {"chi2", "p"}, "pairwise": [{"a", "b", "V", "p", "p_holm"}]}, arrays over the
    resamples."""
    x = values[idx]
    chi2, fp = friedman_p(x)
    rows, ps = [], []
    for a, b in pairs(conditions):
        d = x[..., a] - x[..., b]
        v, p = wilcoxon_p(d)
        nz = (d != 0).sum(-1)
        # V (the sum of the positive differences' ranks) above its null mean: a came out higher
        rows.append(
            {
                "a": conditions[a],
                "b": conditions[b],
                "V": v,
                "p": p,
                "a_higher": v > nz * (nz + 1) / 4,
            }
        )
        ps.append(p)
    adj = holm_rows(np.stack(ps, -1))
    for j, row in enumerate(rows):
        row["p_holm"] = adj[..., j]
    return {"friedman": {"chi2": chi2, "p": fp}, "pairwise": rows}


def _power(p: np.ndarray, alpha: float) -> dict:
    hit = np.nan_to_num(p, nan=1.0) < alpha  # an undefined test (all differences zero) is no hit
    power = float(hit.mean())
    return {"power": power, "se": float(np.sqrt(power * (1 - power) / hit.size))}


def power_table(
    values: np.ndarray,
    conditions: list[str],
    ns: list[int],
    resamples: int,
    rng: np.random.Generator,
    alpha: float = ALPHA,
) -> list[dict]:
    """For each N: the power of the Friedman test and of each pairwise Wilcoxon (Holm-adjusted,
    as the paper's post-hoc tests, split by which condition came out higher), with Monte-Carlo
    SEs, over `resamples` studies of N people
    drawn with replacement from the rows of `values` (pool x conditions)."""
    out = []
    for n in ns:
        idx = rng.integers(0, values.shape[0], size=(resamples, n))
        t = resampled_tests(values, idx, conditions)
        tests = [{"test": "Friedman", **_power(t["friedman"]["p"], alpha)}]
        for r in t["pairwise"]:
            sig = np.nan_to_num(r["p_holm"], nan=1.0) < alpha
            tests.append(
                {
                    "test": f"{r['a']} vs {r['b']}",
                    **_power(r["p_holm"], alpha),
                    # which way the significant results went: H1 and H2 are one-sided
                    "first_higher": float((sig & r["a_higher"]).mean()),
                    "second_higher": float((sig & ~r["a_higher"]).mean()),
                }
            )
        out.append({"n": n, "tests": tests})
    return out


def _directional_se(p: float, resamples: int) -> float:
    return float(np.sqrt(p * (1 - p) / resamples))


def power_figure(table: list[dict], title: str, resamples: int):
    """Power against N with +-1.96 Monte-Carlo SE bars, as the table reads it: for each pairwise
    test the probability that it is significant (Holm) *and* its first condition came out higher
    (solid: H1 and H2 are one-sided, so only this is their power), and, dashed in the same colour,
    significant the other way; the Friedman test, which has no direction, in grey."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.2, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ns = np.array([row["n"] for row in table])
    tests = [t["test"] for t in table[0]["tests"]]
    for j, test in enumerate(tests):
        col = [row["tests"][j] for row in table]
        if "first_higher" not in col[0]:
            pw = np.array([t["power"] for t in col])
            ax.errorbar(
                ns,
                pw,
                yerr=1.96 * np.array([t["se"] for t in col]),
                color="0.55",
                marker="s",
                capsize=3,
                label=f"{test} (any direction)",
            )
            continue
        a, b = test.split(" vs ")
        up = np.array([t["first_higher"] for t in col])
        down = np.array([t["second_higher"] for t in col])
        line = ax.errorbar(
            ns,
            up,
            yerr=[1.96 * _directional_se(v, resamples) for v in up],
            marker="o",
            capsize=3,
            label=f"{a} higher than {b}",
        )
        ax.errorbar(
            ns + 0.15,
            down,
            yerr=[1.96 * _directional_se(v, resamples) for v in down],
            marker="v",
            capsize=3,
            linestyle="--",
            color=line[0].get_color(),
            alpha=0.8,
            label=f"{b} higher than {a}",
        )
    ax.axhline(0.8, color="0.5", linestyle=":", linewidth=0.8)
    ax.text(ns[0], 0.81, "0.8", fontsize=7, color="0.4", va="bottom")
    ax.set_xlabel("participants N")
    ax.set_ylabel(f"P(p < {ALPHA}, Holm, in that direction)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xticks(ns)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return fig


def power_png(doc: dict) -> bytes:
    """`power_figure` of a power document (what `power --json` prints) as PNG bytes."""
    import io

    fig = power_figure(
        doc["power"],
        f"{doc['measure']}: resampling {doc['pool']} simulated "
        f"participants ({doc['resamples']} studies per N)",
        doc["resamples"],
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, metadata={"Software": None})
    return buf.getvalue()


def pool_power(
    trials: pd.DataFrame,
    measure: str,
    conditions: list[str],
    ns: list[int],
    resamples: int,
    seed: int,
    *,
    name: str,
) -> dict:
    """The power of the paper's tests on `measure` at each N, resampling the participants of the
    trial table `trials` (a simulated study's pool; per-participant means over repetitions, as
    the paper's tests): the power document's numbers (pool, excluded, resamples, seed, alpha,
    adjustment, power). BadInput (naming the pool by `name`) if fewer than 2 participants have
    every condition."""
    long, excluded = participant_means(trials, measure, conditions)
    wide = long.pivot(index="participant", columns="condition", values=measure)[conditions]
    values = wide.to_numpy(dtype=float)
    if len(values) < 2:
        raise BadInput(
            f"{name}: {len(values)} participant(s) with every condition; the pool needs at least 2"
        )
    table = power_table(values, conditions, ns, resamples, np.random.default_rng(seed))
    return {
        "pool": len(values),
        "excluded": excluded,
        "resamples": resamples,
        "seed": seed,
        "alpha": ALPHA,
        "adjustment": "Holm over the pairwise Wilcoxon tests",
        "power": table,
    }


#: below this pool every resampled study repeats too few people to describe a population
SENSIBLE_POOL = 60


def summary_lines(doc: dict) -> list[str]:
    """The power document as lines for a terminal."""
    table = doc["power"]
    tests = [t["test"] for t in table[0]["tests"]]
    lines = [
        f"power of the tests on {doc['measure']}, P(p < {doc['alpha']}) ± Monte-Carlo SE; "
        f"pool of {doc['pool']} participants, {doc['resamples']} resampled studies per N "
        f"(Wilcoxon: Holm-adjusted)",
        f"{'N':>4}" + "".join(f"{t:>28}" for t in tests),
    ]
    for row in table:
        lines.append(
            f"{row['n']:>4}" + "".join(f"{t['power']:>20.3f} ± {t['se']:.3f}" for t in row["tests"])
        )
    lines.append("of which the first condition higher / the second higher:")
    for row in table:
        lines.append(
            f"{row['n']:>4}"
            + " " * 28
            + "".join(
                f"{t['first_higher']:>20.3f} / {t['second_higher']:.3f}" for t in row["tests"][1:]
            )
        )
    if doc["pool"] < SENSIBLE_POOL:
        lines.append(
            f"note: a pool of {doc['pool']}; every resampled study repeats these "
            f"{doc['pool']} people, so the table describes them more than a population "
            f"({SENSIBLE_POOL} or more is sensible: `run hri2020-pool`, or the protocol "
            f"with --participants {SENSIBLE_POOL})"
        )
    return lines


#: the README lines between which `power --update-readme` writes its table
README_MARKERS = (
    "<!-- power: begin (written by `commplan-study power --update-readme`) -->",
    "<!-- power: end -->",
)


def render(doc: dict, figure: str) -> str:
    """The power table of `doc` (what `power --json` prints) as Markdown, with its figure."""
    table = doc["power"]
    tests = [t["test"] for t in table[0]["tests"]]
    lines = [
        f"Power of the paper's tests on {doc['measure']}, by resampling the {doc['pool']} "
        f"participants of the simulated study `{doc['study_name']}` into studies of N "
        f"people ({doc['resamples']} per N, seed {doc['seed']}): P(p < {doc['alpha']}) ± "
        f"Monte-Carlo SE, the pairwise Wilcoxon tests Holm-adjusted, and for each pairwise "
        f"test (first condition higher / second higher). Written by `{doc['command']}`.",
        "",
        "| N | " + " | ".join(tests) + " |",
        "|---|" + "---|" * len(tests),
    ]
    for row in table:
        cells = []
        for t in row["tests"]:
            cell = f"{t['power']:.3f} ± {t['se']:.3f}"
            if "first_higher" in t:
                cell += f" ({t['first_higher']:.3f} / {t['second_higher']:.3f})"
            cells.append(cell)
        lines.append(f"| {row['n']} | " + " | ".join(cells) + " |")
    lines += ["", f"![Power against the number of participants]({figure})"]
    return "\n".join(lines) + "\n"
