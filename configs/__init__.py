"""The presets shipped with ehs-bench: rigs, experiments and the dissertation's cases.

In a checkout this folder is configs/; an installed wheel carries it as the package
`ehs_bench.presets` (pyproject's package-dir), found with importlib.resources
(`ehs_bench.config.presets_dir`). `ehs-bench init DIR` copies it for a user to edit.
"""
