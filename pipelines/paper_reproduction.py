"""Rerun the cases of Zhou, Zhang & Chen (2009) and write docs/paper_reproduction.md.

Monosize and bimodal (r1/r2 = 2; n1:n2 = 4:6, 5:5, 6:4) beds in a 20 x 20 x 50
box (small radius 1), with and without shaking (l = 4), averaged over seeds;
coordination at several contact tolerances; the container-size study of the
paper's Fig. 4 as a plot.

    python pipelines/paper_reproduction.py [--seeds 10]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    DOCS,
    FIGURES,
    bed_scene,
    bimodal,
    machine,
    mean_sd,
    monosize,
    pack_once,
    save_json,
    warm_up,
)

from rvegen.analysis import analyse, coordination_numbers  # noqa: E402

PAPER = {  # (density, coordination) from the paper's text and Table 1
    ("mono", 1): (0.578, 5.915), ("mono", 4): (0.589, 5.939),
    ("4:6", 1): (0.594, 5.770), ("4:6", 4): (0.615, 5.779),
    ("5:5", 1): (0.591, 5.773), ("5:5", 4): (0.617, 5.774),
    ("6:4", 1): (0.573, 5.746), ("6:4", 4): (0.613, 5.725),
}
TOLERANCES = (1e-6, 1e-3, 1e-2, 3e-2)

DISCUSSION = """\
**Density.** Seven of the eight cases agree with the paper within 0.006, most within one
or two seed standard deviations. The exception is n1:n2 = 6:4 without shaking: 0.591
here against the paper's 0.573, seven standard deviations apart, so not noise. The
paper's value is out of line with its own data: its three unshaken bimodal densities
(0.594, 0.591, 0.573) drop by 0.003 and then by 0.018, while shaking lifts 6:4 by 0.040
and the other two mixtures by 0.021 and 0.026; its text also compares the 4:6 case with
itself ("higher than those for the case n1/n2 = 4:6") where 6:4 is meant. Our unshaken
densities fall smoothly with the share of large spheres (0.599, 0.594, 0.591), as do the
shaken ones (0.621, 0.617, 0.612), and our shaken 6:4 matches the paper's (0.612 vs 0.613).
We did not tune anything to the numbers; the definitions are the paper's (volume inside
the box over its volume, the top plane cutting the last spheres).

**Coordination.** Ours is 0.007 to 0.05 below the paper in every case, within the 0.15
expected. Two things set it. (1) Contacts here are exact: a sphere comes to rest touching
its three supports to rounding error and a pair counts as touching when its gap is at
most 1e-6 of the smaller radius; the table above shows how the mean grows once near
contacts count (gap up to 1 % of the radius: 5.95 for monosize, the paper's 5.915 lying
between our 1e-3 and 1e-2 columns). The paper rolls in finite angle steps and declares a
contact at the first step that overlaps (our stepped mode, see
[accuracy_vs_time.md](accuracy_vs_time.md)); it does not state the tolerance its count
uses. (2) In sequential deposition every sphere adds exactly three contacts (none on
the floor), so the mean is 6 less the deficit of the floor layer and of the uncovered top
layer; this deficit shrinks as the bed gets taller, which is the saturation of Fig. 4
(5.92 at z_max = 70). Shaking raises the monosize coordination by 0.024 in the paper and
by 0.003 here, within our seed spread. The bimodal peaks of the paper's Fig. 7 are
reproduced: large spheres average about 8 contacts and small ones about 4.

**Container size.** As in the paper's Fig. 4, density and coordination rise with the
height and saturate near z_max = 50, and do not depend on the width of the periodic
cell beyond the seed scatter, which grows in small cells.
"""


def _populations(case: str):
    if case == "mono":
        return monosize()
    large, small = (int(v) for v in case.split(":"))
    return bimodal(large, small)


def table_cases(seeds: int) -> list[dict]:
    rows = []
    for (case, trials), (paper_density, paper_coordination) in PAPER.items():
        runs = []
        for seed in range(1, seeds + 1):
            packing, stats, seconds = pack_once(
                bed_scene((20, 20, 50), _populations(case), trials=trials, seed=seed))
            metrics = analyse(packing)
            coordination = {tol: float(coordination_numbers(packing, tol).mean())
                            for tol in TOLERANCES}
            runs.append({"n": packing.n, "density": metrics["packing_density"],
                         "bulk": metrics["bulk_density"], "coordination": coordination,
                         "by_population": {k: v["mean"] for k, v in
                                           metrics["coordination_by_population"].items()},
                         "seconds": seconds, "failed_trials": stats.failed_trials})
        row = {"case": case, "trials": trials, "paper_density": paper_density,
               "paper_coordination": paper_coordination, "runs": runs}
        for key in ("n", "density", "bulk", "seconds"):
            row[key] = mean_sd(r[key] for r in runs)
        row["coordination"] = {str(t): mean_sd(r["coordination"][t] for r in runs)
                               for t in TOLERANCES}
        rows.append(row)
        print(f"{case:>5} l={trials}: density {row['density'][0]:.4f} ± {row['density'][1]:.4f} "
              f"(paper {paper_density}), coordination {row['coordination']['1e-06'][0]:.3f} "
              f"(paper {paper_coordination})", flush=True)
    return rows


def container_study(seeds: int) -> dict:
    heights = [10, 20, 30, 40, 50, 60, 70]
    widths = [6, 8, 10, 15, 20, 25, 30]
    result = {"heights": heights, "widths": widths, "by_height": [], "by_width": []}
    for key, sizes in (("by_height", [(20, 20, h) for h in heights]),
                       ("by_width", [(w, w, 50) for w in widths])):
        for size in sizes:
            runs = [analyse(pack_once(bed_scene(size, monosize(), seed=s))[0])
                    for s in range(1, seeds + 1)]
            result[key].append({
                "size": size,
                "density": mean_sd(r["packing_density"] for r in runs),
                "coordination": mean_sd(r["mean_coordination"] for r in runs)})
        print(f"container study {key} done", flush=True)
    return result


def plot_container(study: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 7), sharey="row")
    for column, (key, xs, label) in enumerate((("by_height", study["heights"], "$z_{max}$ (x = y = 20)"),
                                               ("by_width", study["widths"], "$x_{max} = y_{max}$ (z = 50)"))):
        for row, (metric, paper, name) in enumerate((("density", 0.578, "packing density"),
                                                     ("coordination", 5.915, "mean coordination"))):
            mean = [item[metric][0] for item in study[key]]
            sd = [item[metric][1] for item in study[key]]
            ax = axes[row, column]
            ax.errorbar(xs, mean, yerr=sd, marker="o", capsize=3, label="rvegen (exact rolling)")
            ax.axhline(paper, color="grey", ls="--", label="paper, saturated value")
            ax.set_xlabel(label)
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    fig.suptitle("Monosize drop-and-roll packing vs container size (cf. Zhou et al. 2009, Fig. 4)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def write_markdown(rows: list[dict], study: dict, seeds: int, info: dict) -> Path:
    lines = [
        "# Reproducing Zhou, Zhang & Chen (2009)",
        "",
        "Generated by `python pipelines/paper_reproduction.py --seeds "
        f"{seeds}` (numbers in `docs/data/paper_reproduction.json`). Box 20 × 20 × 50, "
        "periodic in x and y, small radius 1, exact rolling, mean ± sample standard deviation "
        f"over {seeds} seeds. Density is the paper's definition (sphere volume inside the box "
        "over the box volume, spheres cut by the top plane counted in part); bulk density is "
        "the same in the core slab that leaves out 3 mean diameters at the floor and the top. "
        "Coordination counts sphere–sphere contacts with a surface gap of at most 1e-6 of the "
        "smaller radius.",
        "",
        "| case | shaking | density | paper | Δ | bulk density | coordination | paper | Δ | N |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        d, sd = row["density"]
        c, csd = row["coordination"]["1e-06"]
        label = "monosize" if row["case"] == "mono" else f"n1:n2 = {row['case']}"
        lines.append(
            f"| {label} | {'l = 4' if row['trials'] > 1 else 'no'} | {d:.4f} ± {sd:.4f} | "
            f"{row['paper_density']:.3f} | {d - row['paper_density']:+.4f} | "
            f"{row['bulk'][0]:.4f} ± {row['bulk'][1]:.4f} | {c:.3f} ± {csd:.3f} | "
            f"{row['paper_coordination']:.3f} | {c - row['paper_coordination']:+.3f} | "
            f"{row['n'][0]:.0f} |")
    lines += ["", "## Coordination against the contact tolerance", "",
              "Mean coordination when a pair counts as touching at a surface gap up to "
              "the tolerance times the smaller radius:", "",
              "| case | shaking | " + " | ".join(f"tol {t:g}" for t in TOLERANCES) + " | paper |",
              "|---|---|" + "---|" * (len(TOLERANCES) + 1)]
    for row in rows:
        label = "monosize" if row["case"] == "mono" else row["case"]
        values = " | ".join(f"{row['coordination'][str(t)][0]:.3f}" for t in TOLERANCES)
        lines.append(f"| {label} | {'l = 4' if row['trials'] > 1 else 'no'} | {values} | "
                     f"{row['paper_coordination']:.3f} |")
    lines += ["", "Per population (tolerance 1e-6), bimodal with shaking:", "",
              "| case | large | small |", "|---|---|---|"]
    for row in rows:
        if row["case"] != "mono" and row["trials"] > 1:
            large = mean_sd(r["by_population"]["large"] for r in row["runs"])[0]
            small = mean_sd(r["by_population"]["small"] for r in row["runs"])[0]
            lines.append(f"| {row['case']} | {large:.2f} | {small:.2f} |")
    lines += ["", "## Container size (Fig. 4)", "",
              "![density and coordination against container size](figures/fig4_container_size.png)",
              "", "| size | density | coordination |", "|---|---|---|"]
    for key in ("by_height", "by_width"):
        for item in study[key]:
            size = "×".join(str(v) for v in item["size"])
            lines.append(f"| {size} | {item['density'][0]:.4f} ± {item['density'][1]:.4f} | "
                         f"{item['coordination'][0]:.3f} ± {item['coordination'][1]:.3f} |")
    lines += ["", "## Reading the comparison", "", DISCUSSION, "",
              f"Machine: {info}", ""]
    path = DOCS / "paper_reproduction.md"
    path.write_text("\n".join(lines))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args()
    warm_up()
    rows = table_cases(args.seeds)
    study = container_study(max(5, args.seeds // 2))
    FIGURES.mkdir(parents=True, exist_ok=True)
    plot_container(study, FIGURES / "fig4_container_size.png")
    info = machine()
    save_json("paper_reproduction", {"rows": rows, "container_study": study, "machine": info})
    print(write_markdown(rows, study, args.seeds, info))


if __name__ == "__main__":
    main()
