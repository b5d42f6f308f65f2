"""Pack a powder bed from Python, measure it, certify it and keep it.

Run from the project folder:  python examples/pack_powder_bed.py [OUT_DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import rvegen

HERE = Path(__file__).resolve().parent


def main(out: Path) -> dict:
    # a smaller bed than the shipped scene, with the first population set to 1.5
    scene = rvegen.load_scene(HERE / "powder_bed.toml",
                              ["container.size=[12.0, 12.0, 16.0]", "population.0.radius=1.5"])
    result = rvegen.pack(scene)
    packing = result.packing
    metrics = rvegen.measure(packing, scene)
    certificate = rvegen.certify(packing)
    print(f"{packing.n} spheres in {result.seconds:.2f} s, density {metrics['packing_density']:.3f}, "
          f"mean coordination {metrics['mean_coordination']:.2f}")
    print(certificate.summary())
    path = packing.save(out / "packing.npz")
    again = rvegen.load_packing(path)
    assert again.n == packing.n
    return metrics


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out-example"))
