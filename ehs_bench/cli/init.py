"""`ehs-bench init DIR`: the preset rigs, experiments and the dissertation's cases written into
a folder for a user to edit (the files refer to each other relatively, so the copy runs as is)."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from ehs_bench.cli.common import EXIT_OK, check_out_dir
from ehs_bench.config import presets_dir
from ehs_bench.core.errors import ConfigError


def preset_files() -> list[Path]:
    """The presets' YAML files, relative to the presets folder."""
    root = presets_dir()
    return sorted(p.relative_to(root) for p in root.rglob("*.yaml"))


def main(args: argparse.Namespace) -> int:
    out: Path = args.dir
    if out.exists() and not out.is_dir():
        raise ConfigError(f"DIR: {out} is not a folder")
    files = preset_files()
    clashes = [f for f in files if (out / f).exists()]
    if clashes and not args.force:
        raise ConfigError(
            f"DIR: {out / clashes[0]} exists ({len(clashes)} of the {len(files)} preset files "
            "would be overwritten); choose another folder, or --force to overwrite them"
        )
    check_out_dir(out, "DIR")
    root = presets_dir()
    for f in files:
        (out / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(root / f, out / f)
    print(f"wrote {len(files)} preset files to {out}/ (rigs/, experiments/, cases/)")
    print(f"next: ehs-bench run {out / 'experiments' / 'quickstart.yaml'}")
    return EXIT_OK
