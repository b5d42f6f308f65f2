"""What accuracy costs: exact rolling against the paper's stepped rolling.

For step angles from 0.1 to 1e-4 rad and for exact (closed-form) rolling, on
the paper's 20 x 20 x 50 box (monosize, and bimodal 5:5), over seeds: packing
density, mean coordination, the largest overlap (relative to the smaller
radius), overlapping pairs, spheres the certificate finds unstable, and time.
Writes docs/accuracy_vs_time.md, docs/figures/accuracy_vs_time.png and
docs/data/accuracy_vs_time.json.

    python pipelines/accuracy_vs_time.py [--seeds 3]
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

from rvegen.analysis import analyse  # noqa: E402
from rvegen.verify import certify  # noqa: E402

STEPS = (0.1, 0.03, 0.01, 3e-3, 1e-3, 3e-4, 1e-4)
CASES = {"monosize": monosize(), "bimodal 5:5": bimodal(5, 5)}

READING = """\
- **Overlap is linear in the step.** Stepping declares a contact at the first increment
  that overlaps, so the overlap is up to one increment of travel deep: 2·step for monosize
  (path radius 2r), up to 4·step for the 2:1 mixture (a large sphere rolling on a large
  one meets a small one). These are the bounds that `rvegen run` certifies a stepped bed
  against. Nearly every contact of a stepped bed overlaps. Exact rolling leaves overlaps
  below 1e-14 of the radius, which is rounding.
- **Stepping biases the structure upwards.** Spheres that overlap sit lower and touch
  more. At 0.1 rad the density is 0.05 too high and the coordination 0.3 too high. At 0.01
  rad the bias is still +0.005 in density and +0.035 in coordination for monosize, about a
  seed standard deviation in density and ten in coordination. It falls within the seed
  scatter at about 1e-3 rad.
- **Exact rolling is cheap.** Below about 3e-3 rad a stepped bed costs in proportion to
  1/step. Exact rolling costs about as much as stepping at 0.01 rad (0.08 s against
  0.07 s for the monosize bed), a step that still biases the coordination. Matching the
  exact structure within the seed scatter takes 1e-3 rad and 2.5 times the time. No
  finite step reaches exact rolling's overlaps. Coarse steps are a little faster than
  exact rolling, and that is all they offer.
- **No unstable spheres in either mode.** A stepped sphere comes to rest where the same
  stability judgement finds it balanced by its (overlapping) contacts, and the
  independent certificate agrees. Stepping's error is geometric (overlap, bias), not
  mechanical.
- The number of legs per drop (falls and rolls) hardly depends on the mode: about 4.2.
"""


def measure(populations, rolling: str, step: float | None, seeds: int) -> dict:
    runs = []
    for seed in range(1, seeds + 1):
        options = {"rolling": rolling, "seed": seed}
        if step is not None:
            options["step_angle"] = step
        packing, stats, seconds = pack_once(bed_scene((20, 20, 50), populations, **options))
        metrics = analyse(packing)
        certificate = certify(packing, overlap_tolerance=1e-9)
        runs.append({"seconds": seconds, "density": metrics["packing_density"],
                     "coordination": metrics["mean_coordination"],
                     "max_overlap": certificate.details["max_overlap"],
                     "overlapping_pairs": certificate.details["n_overlapping_pairs"],
                     "unstable": certificate.details["n_unstable"], "n": packing.n,
                     "events_per_drop": stats.events / max(1, stats.placed + stats.rejected)})
    summary = {key: mean_sd(r[key] for r in runs) for key in runs[0]}
    summary["worst_overlap"] = max(r["max_overlap"] for r in runs)
    return {"rolling": rolling, "step": step, "runs": runs, **summary}


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    panels = [("density", "packing density", False), ("coordination", "mean coordination", False),
              ("max_overlap", "largest overlap / smaller radius", True),
              ("seconds", "time per bed (s)", True)]
    for (key, label, log), ax in zip(panels, axes.flat):
        for (case, rows), colour in zip(results.items(), ("C0", "C1")):
            stepped = [r for r in rows if r["rolling"] == "step"]
            exact = next(r for r in rows if r["rolling"] == "exact")
            xs = [r["step"] for r in stepped]
            ys = [r[key][0] for r in stepped]
            ax.plot(xs, ys, "o-", color=colour, label=f"{case}, stepped")
            value = exact[key][0]
            if key == "max_overlap":
                value = max(value, 1e-17)
            ax.axhline(value, color=colour, ls="--", label=f"{case}, exact")
        ax.set_xscale("log")
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("step angle (rad)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Exact rolling against stepped rolling (20 × 20 × 50 bed)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def write_markdown(results: dict, seeds: int, info: dict) -> Path:
    lines = ["# What accuracy costs: exact against stepped rolling", "",
             f"Generated by `python pipelines/accuracy_vs_time.py --seeds {seeds}` (numbers in "
             "`docs/data/accuracy_vs_time.json`). Paper's box 20 × 20 × 50, no shaking, mean "
             f"over {seeds} seeds, one core, kernels compiled before timing. Overlap is the "
             "largest penetration depth over the smaller radius of the pair; unstable counts "
             "the spheres the independent certificate (`rvegen/verify.py`) finds not balanced "
             "by their earlier contacts.", "",
             "![accuracy against time](figures/accuracy_vs_time.png)", ""]
    for case, rows in results.items():
        lines += [f"## {case}", "",
                  "| rolling | step (rad) | time (s) | density | coordination | largest overlap "
                  "| overlapping pairs | unstable spheres | legs per drop |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            step = "—" if r["step"] is None else f"{r['step']:g}"
            lines.append(
                f"| {r['rolling']} | {step} | {r['seconds'][0]:.3f} | {r['density'][0]:.4f} | "
                f"{r['coordination'][0]:.3f} | {r['worst_overlap']:.2e} | "
                f"{r['overlapping_pairs'][0]:.0f} | {r['unstable'][0]:.1f} | "
                f"{r['events_per_drop'][0]:.2f} |")
        lines.append("")
    lines += ["## Reading it", "", READING, "", f"Machine: {info}", ""]
    path = DOCS / "accuracy_vs_time.md"
    path.write_text("\n".join(lines))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--from-json", action="store_true",
                        help="redraw the figure and rewrite the page from docs/data")
    args = parser.parse_args()
    if args.from_json:
        from common import load_json

        data = load_json("accuracy_vs_time")
        plot(data["results"], FIGURES / "accuracy_vs_time.png")
        print(write_markdown(data["results"], len(next(iter(data["results"].values()))[0]["runs"]),
                             data["machine"]))
        return
    warm_up()
    results = {}
    for case, populations in CASES.items():
        rows = [measure(populations, "exact", None, args.seeds)]
        for step in STEPS:
            rows.append(measure(populations, "step", step, args.seeds))
            print(case, step, rows[-1]["seconds"][0], rows[-1]["worst_overlap"],
                  rows[-1]["unstable"][0], flush=True)
        results[case] = rows
    FIGURES.mkdir(parents=True, exist_ok=True)
    plot(results, FIGURES / "accuracy_vs_time.png")
    info = machine()
    save_json("accuracy_vs_time", {"results": results, "machine": info})
    print(write_markdown(results, args.seeds, info))


if __name__ == "__main__":
    main()
