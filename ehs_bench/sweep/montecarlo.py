"""`ehs-bench montecarlo`: a sample plan over uncertain parameters, run for one or more
controllers, and the study's statistics.

`--vary KEY=DIST` names what varies (a dotted key of the simulated rig or the reference, see
`ehs_bench.settings`; a gain; `seed`, the sensor-noise seed; `rate_hz`) and its distribution:
`uniform(a,b)`, `normal(mu,sigma)`, `choice(v1,v2,...)` or `randint(a,b)` (integers a..b, e.g.
seeds). The plan is N points of the unit hypercube, one dimension per key, from one study seed
(`--sampler lhs`: scipy.stats.qmc.LatinHypercube, the default; `sobol`: scrambled Sobol';
`random`: numpy's PCG64), mapped through each distribution's inverse CDF; the same seed gives
the same plan, so a study reruns exactly. Every controller runs every sample
(`--controller clf,blf,blf_hgdob`), so the comparison is paired.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any, Literal

import numpy as np

from ehs_bench.config import ExperimentConfig, Rig
from ehs_bench.core.loading import ConfigError
from ehs_bench.core.values import read_values, split_assignment, value_text
from ehs_bench.settings import apply_settings, is_config_key
from ehs_bench.sweep.grid import (
    SPECIAL,
    Point,
    check_length_and_seed,
    check_lengths,
    check_lockstep_rig,
    check_special,
    plan_point,
    plan_shared,
    refuse_failing,
    values_label,
)

MAX_SAMPLES = 100_000  # samples x controllers runs; more is a typo (or a week)
SAMPLERS = ("lhs", "sobol", "random")
Sampler = Literal["lhs", "sobol", "random"]
_DIST = re.compile(r"^\s*([a-z]+)\s*\((.*)\)\s*$", re.S)
_KINDS = {"uniform": 2, "normal": 2, "randint": 2, "choice": 0}  # arguments (0: one or more)


@dataclass(frozen=True)
class Dist:
    """One key's distribution: `kind(args)` as given on the command line."""

    kind: str
    args: tuple[Any, ...]

    def text(self) -> str:
        return f"{self.kind}({', '.join(value_text(a) for a in self.args)})"

    def value(self, u: float) -> Any:
        """The inverse CDF at u in (0, 1): this distribution's value for one sample."""
        a = self.args
        if self.kind == "uniform":
            return float(a[0] + (a[1] - a[0]) * u)
        if self.kind == "normal":  # Wichura's AS241 (stdlib): about 1e-16 relative
            return float(NormalDist(a[0], a[1]).inv_cdf(u))
        if self.kind == "randint":
            span = a[1] - a[0] + 1
            return int(a[0] + min(int(u * span), span - 1))
        return a[min(int(u * len(a)), len(a) - 1)]  # choice

    def values(self) -> tuple[Any, ...] | None:
        """Every value it can give, when there are few (choice): checked before planning."""
        if self.kind == "choice":
            return self.args
        if self.kind == "randint" and self.args[1] - self.args[0] < 16:
            return tuple(range(self.args[0], self.args[1] + 1))
        return None

    def bounds(self) -> tuple[Any, ...]:
        """Values at the edges it can reach (uniform, randint: both ends), for a check."""
        if self.kind in ("uniform", "randint"):
            return self.args
        return ()


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def parse_dist(key: str, text: str, flag: str = "--vary") -> Dist:
    """`uniform(0.6,1.4)` etc.; ConfigError naming the flag, the key and the form."""
    m = _DIST.match(text)
    forms = "uniform(a,b), normal(mu,sigma), choice(v1,v2,...) or randint(a,b)"
    if m is None or m.group(1) not in _KINDS:
        raise ConfigError(f"{flag} {key}={text}: expected {forms}")
    kind = m.group(1)
    args = tuple(read_values(m.group(2), flag, key)) if m.group(2).strip() else ()
    need = _KINDS[kind]
    if need and len(args) != need:
        raise ConfigError(f"{flag} {key}={text}: {kind} takes {need} numbers, got {len(args)}")
    if not args:
        raise ConfigError(f"{flag} {key}={text}: choice takes at least one value")
    if kind != "choice" and not all(_number(a) for a in args):
        raise ConfigError(f"{flag} {key}={text}: {kind} takes finite numbers")
    if kind == "uniform" and not args[0] < args[1]:
        raise ConfigError(f"{flag} {key}={text}: uniform(a,b) needs a < b")
    if kind == "normal" and not args[1] > 0:
        raise ConfigError(f"{flag} {key}={text}: normal(mu,sigma) needs sigma > 0")
    if kind == "randint":
        if not all(isinstance(a, int) for a in args) or args[0] > args[1]:
            raise ConfigError(f"{flag} {key}={text}: randint(a,b) needs integers a <= b")
    if kind in ("uniform", "normal"):
        args = tuple(float(a) for a in args)
    return Dist(kind, args)


def parse_vary(texts: Sequence[str] | None) -> dict[str, Dist]:
    """`--vary KEY=DIST` flags into {key: distribution}, in the order given."""
    out: dict[str, Dist] = {}
    for text in texts or ():
        key, raw = split_assignment(
            text, "--vary", "KEY=DIST, e.g. plant_scale.h1=uniform(0.6,1.4)"
        )
        if key in out:
            raise ConfigError(f"--vary {key}: given twice")
        out[key] = parse_dist(key, raw)
    if not out:
        raise ConfigError(
            "--vary: expected at least one, e.g. --vary plant_scale.h1=uniform(0.6,1.4)"
        )
    return out


def unit_plan(n: int, d: int, sampler: Sampler, seed: int) -> np.ndarray:
    """n points of (0, 1)^d from one seed: the study's sample plan before the distributions."""
    if sampler == "random":
        u = np.random.default_rng(seed).random((n, d))
    else:
        from scipy.stats import qmc

        engine: Any = (
            qmc.LatinHypercube(d, seed=seed)
            if sampler == "lhs"
            else qmc.Sobol(d, scramble=True, seed=seed)
        )
        if sampler == "sobol":
            import warnings

            with warnings.catch_warnings():  # n not a power of 2: still a valid plan
                warnings.simplefilter("ignore", UserWarning)
                u = engine.random(n)
        else:
            u = engine.random(n)
    tiny = np.finfo(float).eps
    return np.clip(u, tiny, 1.0 - tiny)  # normal's inverse CDF is finite inside (0, 1)


def samples(vary: Mapping[str, Dist], n: int, sampler: Sampler, seed: int) -> list[dict[str, Any]]:
    """The study's n samples: {key: value} each, in plan order."""
    u = unit_plan(n, len(vary), sampler, seed)
    return [
        {key: dist.value(float(u[i, j])) for j, (key, dist) in enumerate(vary.items())}
        for i in range(n)
    ]


@dataclass(frozen=True)
class MonteCarlo:
    """A validated study, ready to run: every sample planned for every controller."""

    experiment_path: Path
    name: str
    controllers: tuple[str, ...]
    rig: str
    vary: dict[str, Dist]
    n_samples: int
    sampler: str
    study_seed: int
    points: tuple[Point, ...]  # sample-major: a stopped study has every controller's first ones
    out_dir: Path
    base_args: tuple[str, ...] = ()  # `ehs-bench run` flags every point shares
    kb_m: dict[str, float | None] | None = None  # per controller: the bound |z1| < kb judged


def _check_vary(
    vary: Mapping[str, Dist], rig: Rig, sets: Mapping[str, Any], flags: dict[str, bool]
) -> None:
    """What the study refuses before planning: a key both fixed and varied; a special key's
    values (the seeds, the rates) that cannot run."""
    for key, dist in vary.items():
        if key in sets:
            raise ConfigError(f"--vary {key}: also given with --set; a key is fixed or varied")
        if key in flags and flags[key]:
            flag = "--rate" if key == "rate_hz" else "--seed"
            raise ConfigError(f"--vary {key}: also given with {flag}; a key is fixed or varied")
        if key in SPECIAL:
            if key == "rate_hz" and dist.kind != "choice":
                raise ConfigError(
                    f"--vary rate_hz={dist.text()}: a rate is one of a few, e.g. "
                    "rate_hz=choice(1000,2000,5000)"
                )
            if key == "seed" and dist.kind not in ("choice", "randint"):
                raise ConfigError(
                    f"--vary seed={dist.text()}: seeds are integers: randint(a,b) or choice(...)"
                )
            check_special(key, dist.values() or dist.bounds(), rig, flag="--vary")


def plan_montecarlo(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    vary: Mapping[str, Dist],
    *,
    n_samples: int,
    controllers: Sequence[str | None],
    sampler: Sampler = "lhs",
    study_seed: int = 0,
    sets: Mapping[str, Any] | None = None,
    rate_flag: bool = False,
    duration_s: float | None = None,
    seed: int | None = None,
    out_dir: Path,
    force_gains: bool = False,
    base_args: Sequence[str] = (),
) -> MonteCarlo:
    """Every sample planned for every controller as `ehs-bench run` would plan it;
    ConfigError naming the flag, or the first point that cannot run, before anything starts.
    `experiment` and `rig` have `--rate` and `--set`'s dotted keys applied; `sets` are the
    gains every point shares."""
    sets = dict(sets or {})
    check_lockstep_rig(experiment, experiment_path, rig, "a Monte Carlo study")
    if not 1 <= n_samples * len(controllers) <= MAX_SAMPLES:
        raise ConfigError(
            f"--samples: {n_samples} samples x {len(controllers)} controllers; expected 1 to "
            f"{MAX_SAMPLES} runs"
        )
    if not 0 <= study_seed < 2**63:
        raise ConfigError(f"--study-seed: expected a non-negative integer, got {study_seed}")
    _check_vary(vary, rig, sets, {"rate_hz": rate_flag, "seed": seed is not None})
    duration = check_length_and_seed(experiment, duration_s, seed)
    experiment = experiment.model_copy(update={"mode": "lockstep"})
    for key, dist in vary.items():  # each key at its edges: the message names the key
        for v in dist.values() or dist.bounds():
            if is_config_key(key):
                apply_settings(experiment, experiment_path, rig, {key: v}, flag="--vary")
    plan = samples(vary, n_samples, sampler, study_seed)
    names: list[str] = []
    per_controller: list[list[Point]] = []
    kb: dict[str, float | None] = {}
    for c in controllers:
        if "rate_hz" in vary:
            first = vary["rate_hz"].args[0]
            experiment = experiment.model_copy(update={"rate_hz": float(first)})
        base, raw_gains = plan_shared(
            experiment,
            experiment_path,
            rig,
            controller=c,
            out_dir=out_dir,
            rate_flag=rate_flag,
            sets=sets,
        )
        cls = base.controller_cls
        if cls.name in names:
            raise ConfigError(f"--controller: {cls.name} given twice")
        names.append(cls.name)
        kb[cls.name] = getattr(base.gains, "kb", None)
        rates = {"rate_hz": vary["rate_hz"].args} if "rate_hz" in vary else {}
        check_lengths(
            base, rates, duration, rate_flag=rate_flag, duration_s=duration_s, flag="--vary"
        )
        pts = [
            plan_point(
                base,
                experiment,
                0,
                values,
                raw_gains,
                sets,
                controller=c,
                rate_flag=rate_flag,
                force_gains=force_gains,
                seed=seed,
                duration=duration,
                flag=f"--vary (sample {i}, {cls.name})",
                tag=f"s{i:05d}",
                sample=i,
            )
            for i, values in enumerate(plan)
        ]
        per_controller.append(pts)
    nc = len(names)
    points = tuple(
        _reindex(per_controller[c][i], i * nc + c) for i in range(n_samples) for c in range(nc)
    )
    refuse_failing(points, force_gains, flag="--vary", command="montecarlo")
    return MonteCarlo(
        experiment_path,
        _base_name(points[0]),
        tuple(names),
        rig.config.name,
        dict(vary),
        n_samples,
        sampler,
        study_seed,
        points,
        out_dir,
        tuple(base_args),
        kb,
    )


def _reindex(p: Point, index: int) -> Point:
    return dataclasses.replace(p, index=index)


def _base_name(p: Point) -> str:
    return p.plan.name.rsplit("-", 1)[0]


def judged_kb(study: MonteCarlo) -> float | None:
    """The output bound the study judges every controller by: the kb of its controllers that
    have one (chapter 5's BLF controllers), when they agree; a controller without kb (CLF) is
    judged by the same bound, as chapter 5 judges it. None if none has one, they differ, or
    the study varies kb (then each point is judged by its own: `point_kb`)."""
    if "kb" in study.vary:
        return None
    values = {v for v in (study.kb_m or {}).values() if v is not None}
    return values.pop() if len(values) == 1 else None


def point_kb(study: MonteCarlo, point: Point) -> float | None:
    """The bound one point is judged by: its controller's own kb (as the point ran it, a
    varied kb included), else the study's (`judged_kb`)."""
    own = getattr(point.plan.gains, "kb", None)
    return float(own) if own is not None else judged_kb(study)


def point_label(p: Point) -> str:
    return values_label(p.values)
