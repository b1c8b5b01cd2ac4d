"""How well `ehs-bench identify` recovers Coulomb friction as the log grows (issue 14).

The test's setting (tests/test_identify.py): simulated rig B with case 6's sensor noise, its
parameters drawn within +-30 % of the nominal (the same draw), the test's multisine under
blf_hgdob, the fit from the nominal rig. For each log length and noise seed it prints one JSON
line: the fit's relative errors [%] and the Coulomb friction's own standard error [%].
`--quiet` takes the sensor noise away (what is left is the model's and the fit's own error).

    python benchmarks/study_coulomb_log_length.py OUTDIR [--quiet] [--seeds 0,1] 20 80 300

The bound the figures are read against (README, "Calibrating the twin"): sigma_F/sqrt(N),
sigma_F = Ap sigma(PA - PB) = 9.8 N, i.e. 6.4 % of the drawn 1.085 N for 20 s at 1 kHz.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ehs_bench import cli  # noqa: E402
from ehs_bench.config import load_rig  # noqa: E402
from tests.test_identify import ESTIMATION, NAMES, NOMINAL, _log  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("durations", type=float, nargs="+", help="log lengths [s]")
    ap.add_argument("--seeds", default="0,1", help="noise seeds, comma-separated")
    ap.add_argument("--quiet", action="store_true", help="no sensor noise")
    args = ap.parse_args()
    tmp: Path = args.out
    tmp.mkdir(parents=True, exist_ok=True)
    draw = np.random.default_rng(14).uniform(0.7, 1.3, len(NAMES))  # the test's draw
    sim = load_rig(NOMINAL).simulation
    assert sim is not None
    scale = dict(sim.plant_scale)
    for n, f in zip(NAMES, draw, strict=True):
        scale[n] = scale.get(n, 1.0) * float(f)
    block: dict = {"plant_scale": scale}
    if args.quiet:
        block["noise"] = {"lvdt": 0.0, "pressure_a": 0.0, "pressure_b": 0.0}
    true_rig = tmp / "true_rig.yaml"
    true_rig.write_text(
        yaml.safe_dump({"extends": str(NOMINAL), "name": "rig_b_true", "simulation": block})
    )
    true = load_rig(true_rig).simulation.true_params()  # type: ignore[union-attr]
    for duration in args.durations:
        for seed in (int(s) for s in args.seeds.split(",")):
            est = _log(tmp, true_rig, f"est{duration:g}_{seed}", ESTIMATION, duration, seed)
            fitted = tmp / f"fit{duration:g}_{seed}.yaml"
            t0 = time.perf_counter()
            out, err = io.StringIO(), io.StringIO()
            argv = ["identify", est, "--rig", str(NOMINAL), "--out", str(fitted), "--json"]
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = cli.main(argv)
            if code != cli.EXIT_OK:
                raise SystemExit(err.getvalue())
            wall = time.perf_counter() - t0
            got = load_rig(fitted).simulation.true_params()  # type: ignore[union-attr]
            report = json.loads(out.getvalue())
            print(
                json.dumps(
                    {
                        "duration_s": duration,
                        "seed": seed,
                        "noise": not args.quiet,
                        "wall_s": round(wall, 1),
                        "coulomb_true_N": true.coulomb_N,
                        "error_pct": {
                            n: round(100 * (getattr(got, n) / getattr(true, n) - 1), 2)
                            for n in NAMES
                        },
                        "coulomb_std_pct": round(100 * report["params"]["coulomb_N"]["std_rel"], 2),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
